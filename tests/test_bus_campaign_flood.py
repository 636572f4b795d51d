"""The flood's burst sent in one call (``Injector(third_node_burst=...)``, ``send_burst``):
the same frames in the same order, the same counts and the same model state as sending each frame
as it is drawn (the per-frame path, the oracle), also when some frames do not go out."""

from __future__ import annotations

import can
import pytest

from codegen.protocol import Reject
from hil.faults import FaultModel, Injector, message, parse_fault
from hil.session import WireFormat


@pytest.fixture(scope="module")
def wire(golden_plan):
    fracs = golden_plan.fracs()
    return WireFormat.of_sizes(2, 1, fracs["endpoint"], fracs["torque"])


def _run(wire, *, burst: bool, refuse=lambda index: False):
    """A flood over 120 steps; ``refuse(index)``: the frame number ``index`` of the run does
    not go out."""
    sent: list[can.Message] = []
    results: list[bool] = []

    def one(m: can.Message) -> bool:
        ok = not refuse(len(results))
        results.append(ok)
        if ok:
            sent.append(m)
        return ok

    model = FaultModel(wire.protocol)
    spec = parse_fault({"kind": "flood", "rate": 0.4, "burst": 60, "in_block": 9}).with_seed(3)
    injector = Injector(spec, wire.protocol, 120, model,
                        **({"third_node_burst": lambda ms: [one(m) for m in ms]} if burst
                           else {"third_node": one}))
    protocol = wire.protocol
    returned = []
    for i in range(120):
        frames = [message(cid, data) for cid, data in protocol.encode_inputs(
            [11, -22], [33], [44, -55], step=i, alive=i & 0x0F)]
        returned.append([(m.arbitration_id, bytes(m.data)) for m in injector.tamper(i, frames)])
    frames = [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, bytes(m.data))
              for m in sent]
    return (frames, returned, dict(injector.counts), dict(injector.flood_sent),
            dict(model.rx.rejected), [(j.step, j.what, j.detail) for j in injector.injections])


@pytest.mark.parametrize("refuse", [lambda index: False, lambda index: index % 13 == 5],
                         ids=["all sent", "every 13th kept out"])
def test_a_burst_sent_at_once_is_the_flood_sent_frame_by_frame(wire, refuse):
    at_once, each = _run(wire, burst=True, refuse=refuse), _run(wire, burst=False, refuse=refuse)
    assert at_once == each
    frames, _, counts, flood_sent, rejected, _ = at_once
    assert counts["flooded"] > 30 and len(frames) == flood_sent["in_block"] \
        + flood_sent["outside"]
    assert rejected[Reject.UNKNOWN_ID] == flood_sent["in_block"] == counts["flood_in_block"]
    assert ("unsent" in flood_sent) == (refuse(5) is True)
