"""``run_offline``: a run of the firmware model under a fault without a bus (unit tests,
offline exploration)."""

from __future__ import annotations

import numpy as np

from codegen.protocol import (
    ID_HELLO,
    Protocol,
)

from .injector import Injector, message
from .model import FaultModel


def run_offline(source, protocol: Protocol, injector: Injector, model: FaultModel
                ) -> np.ndarray:
    """The session's lockstep loop with ``model`` in the firmware's place (no bus, no
    process): frames of each step through ``injector.tamper`` to the model, its answer
    applied, held when there is none.  Returns the applied torque words per step."""
    n = protocol.n
    held = [0] * n
    words = np.zeros((source.steps, n), dtype=np.int64)
    hello = message(ID_HELLO, protocol.encode_hello())
    model.receive(hello)  # the start-up exchange, as the session makes it
    run = model.run
    for i in range(source.steps):
        inputs = source.inputs(i)
        frames = [message(cid, data) for cid, data in protocol.encode_inputs(
            inputs.q, inputs.delta, inputs.p, step=i, alive=i & 0x0F)]
        expected = None
        frames = injector.tamper(i, frames)
        if model.run != run and not model.down:  # a new firmware process: HELLO again
            run = model.run
            model.receive(hello)
        for m in frames:
            expected = model.receive(m) or expected
        if expected is not None:
            held = list(expected.torque if expected.torque is not None else held)
        words[i] = held
        if source.apply(i, held) is not None:
            return words[: i + 1]
    return words
