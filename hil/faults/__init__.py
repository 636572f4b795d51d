"""Fault injection in HIL runs: each fault, what the firmware must do about it, and the check.

One run carries one fault, described declaratively by a :class:`FaultSpec` (kind, a rate or
the steps it hits, the window of steps, the frames it may hit, the kind's parameters and a
seed, so that a run is reproducible).  :class:`Injector` applies it through the session's
hooks (``tamper`` for the frames of each step, ``on_firmware`` for the firmware process, a
third node on the bus for the flood); :class:`FaultModel` is the session's firmware model
(``hil.session.FirmwareModel``) that also knows what the fault does to the firmware process
(halted, restarted, the learning state it retains across a restart) and predicts what the
plant's own receivers accept.  :func:`behaviour`
is the written-down expectation of each kind (:data:`FAULT_KINDS`): the outcome (ride through,
hold, safe state, recover), the rejection counters that may move and those whose count the
injections alone fix, and whether the torques must stay bit-identical to the in-process
fixed-point loop.  :func:`check` compares an observed run (its frame log read back, the status
frames, the torques, the firmware's output files) with both and returns a :class:`Verdict`:
the outcome, frames lost by the tester (must be 0), crashes of either process (must be 0) and
every check that did not hold, naming the step or frame.

Outcomes (:func:`classify`), from the plant's side of a lockstep run:
``ride-through`` every step answered in time and no safe state; ``hold`` some steps not
answered in time (the plant held the previous torque over them), no safe state;
``safe-state`` the firmware entered SAFE_STATE and was still in it at the end;
``recover`` the firmware entered SAFE_STATE and left it, or was restarted and answers again;
``down`` restarted and never answered again; ``silent`` the firmware did not answer the last
step although nothing was injected in the last :data:`DEFAULT_TAIL` steps (in lockstep time
stops while no step completes, so no missing period, no safe state: e.g. a receiver waiting
for a step index far ahead).  No fault's expectation allows ``down`` or ``silent``.

The package, one module a job (``from hil.faults import ...`` reaches every public name):

| module | its one job |
|---|---|
| ``spec`` | ``FaultSpec``, ``FAULT_KINDS``, ``parse_fault``: the declarative description |
| ``behaviour`` | ``behaviour``: the written-down expectation of each kind |
| ``model`` | ``FaultModel``: the firmware model under faults |
| ``injector`` | ``Injector`` (the session's hooks), ``ThirdNode`` (the flood), ``message`` |
| ``offline`` | ``run_offline``: a run without a bus |
| ``check`` | ``classify``, ``check``, ``Verdict``: observing and checking a run |
"""

from __future__ import annotations

from .behaviour import LOSS, Behaviour, behaviour
from .check import Verdict, check, classify, firmware_runs
from .injector import PRIMARY, Injection, Injector, ThirdNode, message
from .model import Answer, FaultModel
from .offline import run_offline
from .spec import (
    BLOCK,
    DEFAULT_START,
    DEFAULT_TAIL,
    FAULT_KINDS,
    FLOOD_RETRIES,
    OUTCOMES,
    RECOVER_LINE,
    SAFE_LINE,
    FaultError,
    FaultSpec,
    KindInfo,
    Param,
    parse_fault,
)

__all__ = [
    "BLOCK",
    "DEFAULT_START",
    "DEFAULT_TAIL",
    "FAULT_KINDS",
    "FLOOD_RETRIES",
    "OUTCOMES",
    "RECOVER_LINE",
    "SAFE_LINE",
    "FaultError",
    "FaultSpec",
    "KindInfo",
    "Param",
    "parse_fault",
    "LOSS",
    "Behaviour",
    "behaviour",
    "Answer",
    "FaultModel",
    "PRIMARY",
    "Injection",
    "Injector",
    "ThirdNode",
    "message",
    "run_offline",
    "Verdict",
    "check",
    "classify",
    "firmware_runs",
]
