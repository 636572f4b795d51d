"""The plant side of a HIL run: the Python plant exchanging CAN frames with the running firmware.

One run (:func:`run_session`): start the generated host firmware on the interface
(:mod:`hil.firmware`), open python-can ``interface="socketcan"`` on it (its socket then carries
each step's frames in batches, :mod:`hil.link`), and for every control step k send the sensor
and setpoint frames of step k, wait for the N torque frames of step k, decode them (every
rejected frame counted by reason), integrate the plant over one period with that torque,
repeat.  Every frame goes to ``frames.log`` and ``frames.blf`` (:mod:`hil.logs`).  Without a
``tamper`` hook the frames travel as ``struct can_frame`` records from the encoder to the
socket, the logs and the model and back (no python-can ``Message`` per frame; ``exchange``).

Modes
-----
``lockstep`` (default): the plant runs in simulated time; the firmware (``--lockstep``) counts
one control period per step index.  A step is done when its torque frames and the STATUS
pages due for it have arrived, so a run is deterministic, frame for frame.
``realtime``: steps are paced at T = 5 ms on the wall clock and the firmware ticks on its own
wall clock.  Per step: the lateness of the send against the schedule (jitter), the latency from
the first input frame sent to the last torque frame received (kernel receive timestamps), and
deadline misses (the torques arrived after the next sampling instant; they are still applied
and the schedule holds; only when the plant falls a whole period behind is the schedule
re-anchored, counted as a slip, so that simulated time never runs faster than the wall clock).
Reported, never asserted.

Timing convention and encoding are those of ``reference.loop`` and
``reference.fixed.controller.ProgramController``: at sample i the sensors are read, the torque
held over [t_i, t_{i+1}) is computed from that measurement and p_d(t_{i+1}); angles travel as
binary angles (``trig.rad_to_binary``), the setpoint in the plan's ``endpoint`` format.  So a
lockstep run against the firmware equals the in-process fixed-point closed loop word for word
(:func:`compare_torque_words` against :func:`fixed_point_reference`).

Start-up exchange: before the first step (and again after a restart of the firmware process,
and after the last lockstep step) the session sends HELLO with the plant's configuration
digest and receives STATUS page IDENTITY and every state word (DUMP); a firmware of another
configuration is refused (:class:`MismatchedPeer`), and every state word and, in lockstep,
every field of every STATUS page is compared with the model (``result.word_mismatches``,
:func:`status_differences`, naming each word that differs).

Expected answers: every frame the session sends also goes to :class:`FirmwareModel`, the Python
mirror of the firmware's receive path (the protocol's receiver and the safe-state rules of
``main.c``), so the session knows which answer each step gets.  A step whose inputs cannot
complete (frames dropped or damaged on purpose by a ``tamper`` hook) is not waited for: the
plant holds the previous torque (zero-order hold).  A step that should be answered but is not
within ``step_timeout_s`` stops the run with :class:`FirmwareSilent`, naming the step and the
missing frames; the logs still hold every frame.

The package, one module a job (``from hil.session import ...`` reaches every public name):

| module | its one job |
|---|---|
| ``wire`` | ``WireFormat``, ``in_id_block``, ``int32``: what a firmware's frames carry |
| ``sources`` | ``StepSource`` (Protocol), ``ClosedLoopPlant``, ``RecordedInputs``: the plant side |
| ``model`` | ``FirmwareModel``, ``HelloReply``, ``ExpectedAnswer``: the firmware's answers |
| ``result`` | ``SessionResult``: everything a run measured |
| ``exchange`` | ``Exchange``: sending, receiving, decoding, counting, logging |
| ``run`` | ``run_session``: one run, lockstep or real time |
| ``comparison`` | ``fixed_point_reference``, ``compare_torque_words``, ``word_differences``, |
| | ``status_differences``: what the firmware exposed against its oracles |
| ``bench`` | ``bench_hil``: ``flexarm hil --bench`` |
| ``errors`` | ``HilError``, ``MismatchedPeer``, ``FirmwareSilent`` |
"""

from __future__ import annotations

from .bench import WARM_UP_STEPS, bench_hil
from .comparison import (
    compare_torque_words,
    fixed_point_reference,
    status_differences,
    word_differences,
)
from .errors import FirmwareSilent, HilError, MismatchedPeer
from .exchange import Exchange
from .model import ExpectedAnswer, FirmwareModel, HelloReply
from .result import SessionResult, fault_name
from .run import (
    DRAIN_S,
    HELLO_TIMEOUT_S,
    MODES,
    SPIN_S,
    STEP_TIMEOUT_S,
    STOP_POLL_STEPS,
    Tamper,
    run_session,
)
from .sources import ClosedLoopPlant, RecordedInputs, StepInputs, StepSource
from .wire import CAN_FILTERS, ID_BLOCK, ID_BLOCK_MASK, WireFormat, in_id_block, int32

__all__ = [
    "CAN_FILTERS", "DRAIN_S", "HELLO_TIMEOUT_S", "ID_BLOCK", "ID_BLOCK_MASK", "MODES", "SPIN_S",
    "STEP_TIMEOUT_S", "STOP_POLL_STEPS", "WARM_UP_STEPS", "ClosedLoopPlant", "Exchange",
    "ExpectedAnswer", "FirmwareModel", "FirmwareSilent", "HelloReply", "HilError",
    "MismatchedPeer", "RecordedInputs", "SessionResult", "StepInputs", "StepSource", "Tamper",
    "WireFormat", "bench_hil", "compare_torque_words", "fault_name", "fixed_point_reference",
    "in_id_block", "int32", "run_session", "status_differences", "word_differences",
]
