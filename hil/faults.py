"""Fault injection in HIL runs: each fault, what the firmware must do about it, and the check.

One run carries one fault, described declaratively by a :class:`FaultSpec` (kind, a rate or
the steps it hits, the window of steps, the frames it may hit, the kind's parameters and a
seed, so that a run is reproducible).  :class:`Injector` applies it through the session's
hooks (``tamper`` for the frames of each step, ``on_firmware`` for the firmware process, a
third node on the bus for the flood); :class:`FaultModel` is the session's firmware model
(``hil.session.FirmwareModel``) that also knows what the fault does to the firmware process
(halted, restarted) and predicts what the plant's own receivers accept.  :func:`behaviour`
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
"""

from __future__ import annotations

import math
import re
import time
import zlib
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import can
import numpy as np

from codegen.protocol import (
    ID_HELLO,
    ID_STATUS,
    TURN,
    AliveTracker,
    Assembler,
    Protocol,
    ProtocolError,
    Reject,
    e2e_crc,
)
from reference.errors import BadInputError

from .firmware import DEFAULT_RECOVER_AFTER, FirmwareProcess
from .logs import read_frames
from .session import ExpectedAnswer, FirmwareModel, in_id_block

OUTCOMES = ("ride-through", "hold", "safe-state", "recover", "down", "silent")
#: the identifier block both sides accept (data frames, 11-bit identifiers)
BLOCK = range(0x100, 0x140)
DEFAULT_START = 10   # steps before the first fault may hit (both sides synchronised)
DEFAULT_TAIL = 30    # steps after the last: the recovery and every status page refreshed
FLOOD_RETRIES = 200
SAFE_LINE = "SAFE_STATE after"
RECOVER_LINE = "recovered after"


class FaultError(BadInputError):
    """A fault description that cannot be used; the message names the field."""


# ---------------------------------------------------------------------------------------------
# The declarative description


@dataclass(frozen=True)
class Param:
    """One parameter of a fault kind: type, default, allowed range or choices."""

    name: str
    kind: type
    default: object
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    doc: str = ""


@dataclass(frozen=True)
class KindInfo:
    """A fault kind: what the injector does, per frame or per step, and its parameters."""

    name: str
    unit: str                        # "frame": rate per frame; "step": rate per step
    targets: str                     # which frames it may hit: "inputs" or "sensors" ("" none)
    does: str
    params: tuple[Param, ...] = ()


FAULT_KINDS: dict[str, KindInfo] = {k.name: k for k in (
    KindInfo("drop", "frame", "inputs", "the frame is not sent"),
    KindInfo("delay", "frame", "inputs",
             "the frame is sent `steps` steps late, before that step's own frames",
             (Param("steps", int, 1, 1, 15, doc="how late, in steps"),)),
    KindInfo("duplicate", "frame", "inputs", "the frame is sent twice in a row"),
    KindInfo("reorder", "step", "", "the step's input frames are sent in a shuffled order"),
    KindInfo("corrupt_crc", "frame", "inputs", "the CRC byte is xored with `mask`",
             (Param("mask", int, 0, 0, 255, doc="xor mask, 0: drawn (1..255) per frame"),)),
    KindInfo("corrupt_payload", "frame", "inputs",
             "`bits` bits of bytes 1-7 (counter, index, step, value) flip; the CRC is kept",
             (Param("bits", int, 1, 1, 56, doc="bits flipped per frame"),)),
    KindInfo("step_index", "frame", "inputs",
             "the frame's step index is replaced by one drawn from 0..65535 (not its own) and "
             "the CRC recomputed: the worst an undetected corruption can do"),
    KindInfo("stale", "frame", "inputs",
             "the frame of that identifier sent `age` steps earlier (its old alive counter "
             "and step) is replayed `position` the genuine one",
             (Param("age", int, 16, 1, 4096, doc="steps back"),
              Param("position", str, "after", choices=("after", "before")))),
    KindInfo("flood", "step", "",
             "a third node sends `burst` unrelated frames before the step's frames: "
             "`in_block` of them with unknown identifiers inside 0x100-0x13F, the others "
             "outside the block, extended or remote",
             (Param("burst", int, 100, 1, 2000), Param("in_block", int, 10, 0, 2000))),
    KindInfo("restart", "step", "",
             "the firmware process is stopped (`signal`: kill = SIGKILL as a crash, term = "
             "SIGTERM) and started again `down` steps later (frames sent meanwhile reach "
             "nobody)",
             (Param("signal", str, "kill", choices=("kill", "term")),
              Param("down", int, 0, 0, 1000, doc="steps without firmware"))),
    KindInfo("spike", "frame", "sensors",
             "a valid frame whose angle is off by +-`amplitude` rad (sign drawn)",
             (Param("amplitude", float, 0.01, 0.0, math.pi, doc="rad"),)),
    KindInfo("stuck", "step", "sensors",
             "one sensor frame keeps the value it had at the onset for `duration` steps "
             "(valid frames, counters and steps still advance)",
             (Param("duration", int, 40, 1, 100000, doc="steps"),)),
)}

_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
_FRAME = re.compile(r"^(SENSOR_Q|SENSOR_D|SETPOINT_P)[0-7]$")
_SPEC_KEYS = {"kind", "name", "rate", "at", "start", "stop", "frames", "seed"}


@dataclass(frozen=True)
class FaultSpec:
    """One fault of a run.  ``rate``: probability per frame (frame kinds) or per step (step
    kinds) in ``[start, stop)``; or ``at``: the steps it hits (a frame kind then hits every
    frame of ``frames`` there, or one frame drawn from its candidates).  ``stop`` None: the
    run's steps minus :data:`DEFAULT_TAIL`.  ``frames``: the frames it may hit (None: every
    input frame, or every sensor frame for spike and stuck)."""

    kind: str
    name: str
    rate: float | None = None
    at: tuple[int, ...] | None = None
    start: int = DEFAULT_START
    stop: int | None = None
    frames: tuple[str, ...] | None = None
    params: dict = field(default_factory=dict)
    seed: int = 0

    @property
    def info(self) -> KindInfo:
        return FAULT_KINDS[self.kind]

    def param(self, name: str):
        return self.params[name]

    def window(self, steps: int) -> tuple[int, int]:
        """The steps it may hit, ``[start, stop)``, for a run of ``steps``."""
        return self.start, steps - DEFAULT_TAIL if self.stop is None else self.stop

    def with_seed(self, seed: int) -> FaultSpec:
        return replace(self, seed=int(seed))

    def describe(self) -> str:
        """``drop, rate 0.005 per frame, steps 10-370 of 401, frames SENSOR_Q0``."""
        when = (f"rate {self.rate:g} per {self.info.unit}" if self.rate is not None
                else f"at step{'s' if len(self.at) > 1 else ''} "
                     + ", ".join(map(str, self.at)))
        window = f"from step {self.start}" + (f" to {self.stop - 1}" if self.stop else "")
        parts = [self.kind, when, window]
        if self.frames:
            parts.append("frames " + " ".join(self.frames))
        parts += [f"{k} {v}" for k, v in self.params.items()]
        return ", ".join(parts)

    def as_json(self) -> dict:
        return {"kind": self.kind, "name": self.name, "rate": self.rate,
                "at": list(self.at) if self.at is not None else None, "start": self.start,
                "stop": self.stop, "frames": list(self.frames) if self.frames else None,
                "params": dict(self.params), "seed": self.seed}


def parse_fault(table, where: str = "fault") -> FaultSpec:
    """A :class:`FaultSpec` from a TOML table; errors name the field (``where.rate: ...``).

    Keys: ``kind``, optional ``name`` (default: the kind), ``rate`` or ``at``, ``start``,
    ``stop``, ``frames``, ``seed``, and the kind's parameters (:data:`FAULT_KINDS`)."""
    if not isinstance(table, dict):
        raise FaultError(f"{where}: expected a table with a kind")
    kind = table.get("kind")
    if kind not in FAULT_KINDS:
        raise FaultError(f"{where}.kind: {'missing' if kind is None else repr(kind)} (one of "
                         f"{', '.join(FAULT_KINDS)})")
    info = FAULT_KINDS[kind]
    allowed = _SPEC_KEYS | {p.name for p in info.params}
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise FaultError(f"{where}.{unknown[0]}: unknown key for a {kind} fault (allowed: "
                         f"{', '.join(sorted(allowed))})")
    name = table.get("name", kind)
    if not isinstance(name, str) or not _NAME.match(name):
        raise FaultError(f"{where}.name: expected letters, digits, '_', '-' or '.', got "
                         f"{name!r}")
    rate, at = table.get("rate"), table.get("at")
    if (rate is None) == (at is None):
        raise FaultError(f"{where}: give exactly one of rate (per {info.unit}) and at (steps)")
    if rate is not None:
        rate = _number(rate, f"{where}.rate")
        if not 0.0 < rate <= 1.0:
            raise FaultError(f"{where}.rate: must be in (0, 1], got {rate:g}")
    if at is not None:
        if not isinstance(at, list) or not at:
            raise FaultError(f"{where}.at: expected a non-empty list of steps")
        for i, step in enumerate(at):
            _integer(step, f"{where}.at[{i}]", 1)
        if sorted(set(at)) != at:
            raise FaultError(f"{where}.at: steps must be increasing, got {at}")
        at = tuple(at)
    start = _integer(table.get("start", DEFAULT_START), f"{where}.start", 1)
    stop = table.get("stop")
    if stop is not None:
        stop = _integer(stop, f"{where}.stop", start + 1)
    if at is not None and (at[0] < start or (stop is not None and at[-1] >= stop)):
        raise FaultError(f"{where}.at: steps must lie in [start, stop) = [{start}, "
                         f"{stop if stop is not None else 'end - ' + str(DEFAULT_TAIL)})")
    frames = table.get("frames")
    if frames is not None:
        if not info.targets:
            raise FaultError(f"{where}.frames: a {kind} fault hits no single frame")
        if not isinstance(frames, list) or not frames:
            raise FaultError(f"{where}.frames: expected a non-empty list of frame names")
        for i, frame in enumerate(frames):
            if not isinstance(frame, str) or not _FRAME.match(frame) or (
                    info.targets == "sensors" and frame.startswith("SETPOINT")):
                what = "a sensor frame (SENSOR_Qi, SENSOR_Dj)" if info.targets == "sensors" \
                    else "an input frame (SENSOR_Qi, SENSOR_Dj, SETPOINT_Pi)"
                raise FaultError(f"{where}.frames[{i}]: {frame!r} is not {what}")
        frames = tuple(frames)
    seed = _integer(table.get("seed", 0), f"{where}.seed", 0)
    params = {}
    for p in info.params:
        value = table.get(p.name, p.default)
        key = f"{where}.{p.name}"
        if p.choices:
            if value not in p.choices:
                raise FaultError(f"{key}: {value!r} is not one of {', '.join(p.choices)}")
        elif p.kind is int:
            value = _integer(value, key, int(p.low))
            if value > p.high:
                raise FaultError(f"{key}: must be <= {p.high:g}, got {value}")
        else:
            value = _number(value, key)
            if not p.low < value <= p.high:
                raise FaultError(f"{key}: must be in ({p.low:g}, {p.high:g}], got {value:g}")
        params[p.name] = value
    if kind == "flood" and params["in_block"] > params["burst"]:
        raise FaultError(f"{where}.in_block: must be <= burst ({params['burst']}), got "
                         f"{params['in_block']}")
    return FaultSpec(kind, name, rate, at, start, stop, frames, params, seed)


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise FaultError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _integer(value, where: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise FaultError(f"{where}: expected an integer >= {minimum}, got {value!r}")
    return value


# ---------------------------------------------------------------------------------------------
# The written-down expectation


@dataclass(frozen=True)
class Behaviour:
    """What the firmware must do under a fault (see :func:`behaviour`)."""

    expected: str                      # in words (the README's table)
    outcomes: tuple[str, ...]          # allowed once at least one fault was injected
    may_reject: frozenset[str]         # firmware rejection reasons allowed to move
    bit_identical: bool                # torques equal the fixed-point loop at every step
    exact: Callable[[Counter], dict[str, int]] = lambda counts: {}  # counters fixed by counts


LOSS = "the step it belonged to cannot complete (not answered: the plant holds); the next " \
       "frame of that identifier is an alive-counter gap (ALIVE_SKIPPED, resynchronised), so " \
       "the next step is lost too; each step index skipped is a missing period (DEGRADED), " \
       "which the controller bridges (gap guard: the lost samples interpolated, the held " \
       "torque as the torque history, no RLSE update until three consecutive samples); " \
       "3 in a row: SAFE_STATE, zero torque, then recovery after `recover_after` healthy " \
       "steps with the controller resuming from the measured state (ctrl_resume)"


def behaviour(spec: FaultSpec | None, recover_after: int = DEFAULT_RECOVER_AFTER) -> Behaviour:
    """The expectation for ``spec`` (None: a run without fault) and the firmware's
    ``--recover-after``: what the firmware must do, in words and as checkable rules."""
    lost = ("hold", "recover") if recover_after else ("hold", "safe-state")
    if spec is None:
        return Behaviour("every step answered, nothing rejected, torques bit-identical to "
                         "the fixed-point loop", ("ride-through",), frozenset(), True)
    kind, p = spec.kind, spec.params
    if kind == "drop":
        return Behaviour(f"a lost frame: {LOSS}", lost,
                         frozenset({"ALIVE_SKIPPED", "ALIVE_STALE"}), False)
    if kind == "delay":
        if p["steps"] == 1:
            return Behaviour(
                "the late frame still completes its step (the firmware answers it late, "
                "nothing is rejected, no missing period); the plant, which has moved on, "
                "holds the previous torque and ignores the late answer", ("hold",),
                frozenset(), False)
        return Behaviour(
            "the step is abandoned and the late frame is an alive-counter gap when it comes "
            "(resynchronised to the old counter, so the next genuine frame is a gap too): up "
            "to `steps` + 1 steps lost, DEGRADED, SAFE_STATE after 3 in a row, recovery",
            lost, frozenset({"ALIVE_SKIPPED", "ALIVE_STALE", "WRONG_STEP"}), False)
    if kind == "duplicate":
        return Behaviour("the copy repeats the alive counter: rejected as ALIVE_STALE, nothing "
                         "else changes", ("ride-through",), frozenset({"ALIVE_STALE"}), True,
                         lambda c: {"ALIVE_STALE": c["copied"]})
    if kind == "reorder":
        return Behaviour("the step is assembled by identifier: nothing changes",
                         ("ride-through",), frozenset(), True)
    if kind in ("corrupt_crc", "corrupt_payload"):
        return Behaviour(
            "rejected as BAD_CRC (every 1- and 2-bit error is detected; some 3-bit and wider "
            "ones pass the CRC-8 and are then taken as valid, counted as undetected); then "
            f"as a lost frame: {LOSS}", lost,
            frozenset({"BAD_CRC", "ALIVE_SKIPPED", "ALIVE_STALE"}) if kind == "corrupt_crc"
            else frozenset(r.name for r in Reject), False,
            lambda c: {"BAD_CRC": c["corrupted"]})
    if kind == "step_index":
        return Behaviour(
            "a valid frame of another step: outside the step window (1..16 after the last "
            "completed step) it is rejected (WRONG_STEP); inside it, it may start that step "
            "or abandon the pending one (steps_dropped), and the genuine frames that follow "
            "abandon it in turn (after one step's worth of them at most); its alive counter "
            "is in sequence, so nothing else is rejected; its own step cannot complete (not "
            "answered: the plant holds), at most the next with it; each step index skipped "
            "is a missing period (DEGRADED), 3 in a row SAFE_STATE and recovery; never silent",
            lost, frozenset({"WRONG_STEP"}), False)
    if kind == "stale":
        age, position = p["age"] % 16, p["position"]
        if (position, age) in (("after", 0), ("before", 1)):
            return Behaviour("the replay repeats the last accepted alive counter: rejected as "
                             "ALIVE_STALE, nothing else changes", ("ride-through",),
                             frozenset({"ALIVE_STALE"}), True,
                             lambda c: {"ALIVE_STALE": c["replayed"]})
        if (position, age) == ("before", 0):
            return Behaviour(
                "the replay's counter is the next in sequence (it wrapped), so the step check "
                "rejects it (WRONG_STEP: older than the last completed step); the genuine "
                "frame then repeats the counter (ALIVE_STALE): the step is lost (hold)",
                ("hold",), frozenset({"WRONG_STEP", "ALIVE_STALE"}), False,
                lambda c: {"WRONG_STEP": c["replayed"], "ALIVE_STALE": c["replayed"]})
        return Behaviour("the replay's counter is a gap: ALIVE_SKIPPED, resynchronised to the "
                         "old counter, so the genuine frame that follows is rejected too and "
                         "a step is lost (hold; SAFE_STATE and recovery when 3 in a row)", lost,
                         frozenset({"ALIVE_SKIPPED", "ALIVE_STALE", "WRONG_STEP"}), False)
    if kind == "flood":
        return Behaviour("frames outside the block never reach the firmware (acceptance "
                         "filter); each unknown identifier inside it is rejected as "
                         "UNKNOWN_ID; every step completes, torques unchanged",
                         ("ride-through",), frozenset({"UNKNOWN_ID"}), True,
                         lambda c: {"UNKNOWN_ID": c["flood_in_block"]})
    if kind == "restart":
        return Behaviour(
            "steps sent while it is down are not answered (hold); the new process starts "
            "WAITING and unpaired; the plant greets it (HELLO: IDENTITY and every state word "
            "back, the plant's receivers start afresh), it synchronises on the next frames "
            "and answers from ctrl_init (the initial estimate, the histories seeded from its "
            "first measurement: its first step index is not 0), its counters from 0",
            ("recover",), frozenset(), False)
    if kind in ("spike", "stuck"):
        return Behaviour("valid frames: the firmware cannot tell, nothing is rejected, every "
                         "step answered; the controller computes on the wrong angle (torques "
                         "as the model predicts from what was sent)", ("ride-through",),
                         frozenset(), False)
    raise FaultError(f"kind: {kind!r} has no written-down behaviour")


# ---------------------------------------------------------------------------------------------
# The firmware model under faults


@dataclass(frozen=True)
class Answer:
    """One answer the firmware sends, as :class:`FaultModel` predicts it."""

    run: int                           # which firmware process (0, then 1 after a restart ...)
    plant_step: int                    # the plant's step when it was sent
    expected: ExpectedAnswer
    torque_accepted: bool              # the plant's receiver completes the torque set
    status_accepted: tuple[bool, ...]  # per status page of ``expected.status``
    frames: int                        # frames the firmware sends for it


class FaultModel(FirmwareModel):
    """:class:`~hil.session.FirmwareModel` that also follows the firmware process (halted:
    frames reach nobody; started: a fresh receiver and controller, counters from 0) and the
    plant's receivers (their alive counters and step check), so that it tells the session
    which answers the plant will use, and records every answer the firmware sends."""

    def __init__(self, protocol: Protocol, recover_after: int = DEFAULT_RECOVER_AFTER,
                 program=None):
        super().__init__(protocol, recover_after, program)
        self.plant_step = 0
        self.down = False
        self.unheard = 0          # input frames sent while no firmware listened
        self.run = 0
        self.runs: list[dict] = []  # per firmware process: steps, safe_entries, recoveries
        self.started_at: list[int] = [0]
        self.answers: list[Answer] = []
        self.awaited: dict[int, Answer] = {}  # plant step -> the answer the session waits for
        self.plant_rx = Assembler(protocol, protocol.torque_frames)
        self.plant_status_alive = AliveTracker()
        self.plant_rejected: Counter = Counter()
        self._torque_alive = 0
        self._status_alive = 0

    def _run_record(self) -> dict:
        return {"steps": self.steps, "safe_entries": self.safe_entries,
                "recoveries": self.recoveries}

    def halt(self) -> None:
        """The firmware process ends: nothing it has not sent yet will come."""
        self.runs.append(self._run_record())
        self.down = True

    def start(self) -> None:
        """A new firmware process: as at power-on."""
        if not self.down:
            raise RuntimeError("start: the firmware model is running")
        self.rx = Assembler(self.protocol, require_hello=True)
        if self.program is not None:
            self.state = self.program.initial_state()
            self.program.b.sat.reset()
        self.steps = self.status_page = self.healthy_run = 0
        self.safe_entries = self.recoveries = 0
        self._torque_alive = self._status_alive = 0
        self.down = False
        self.run += 1
        self.started_at.append(self.plant_step)

    def run_records(self) -> list[dict]:
        """Every firmware process so far, the running one last."""
        return [*self.runs, *([] if self.down else [self._run_record()])]

    def receive(self, message: can.Message) -> ExpectedAnswer | None:
        if self.down:
            self.unheard += in_id_block(message)
            return None
        if message.arbitration_id == ID_HELLO:  # the plant's receivers start afresh; the
            self.plant_status_alive = AliveTracker()  # IDENTITY answer takes a status count
            self.plant_rx.alive = AliveTracker()
            replies = len(self.hello_replies)
            super().receive(message)
            if len(self.hello_replies) > replies:
                self.plant_status_alive.check(ID_STATUS, self._status_alive)
                self._status_alive = (self._status_alive + 1) & 0x0F
            return None
        previous = self.rx.last_done
        expected = super().receive(message)
        if expected is None:
            return None
        gap = previous is not None and (expected.step - previous) & 0xFFFF > 1
        words = expected.torque if expected.torque is not None else (0,) * self.protocol.n
        status_ok = []
        torque_done = None
        # the firmware's order: [STATE page after a gap], the torque set, [the periodic page]
        order = ["status"] * gap + ["torque"] + ["status"] * (len(expected.status) - gap)
        for item in order:
            if item == "torque":
                for can_id, data in self.protocol.encode_torque(words, step=expected.step,
                                                                alive=self._torque_alive):
                    torque_done = self.plant_rx.feed(can_id, data)
                    if self.plant_rx.last_error is not None:
                        self.plant_rejected[self.plant_rx.last_error.reason.name] += 1
                self._torque_alive = (self._torque_alive + 1) & 0x0F
            else:
                try:
                    self.plant_status_alive.check(ID_STATUS, self._status_alive)
                    status_ok.append(True)
                except ProtocolError as error:
                    self.plant_rejected[error.reason.name] += 1
                    status_ok.append(False)
                self._status_alive = (self._status_alive + 1) & 0x0F
        answer = Answer(self.run, self.plant_step, expected, torque_done is not None,
                        tuple(status_ok), self.protocol.n + len(expected.status))
        self.answers.append(answer)
        if torque_done is None or expected.step != self.plant_step & 0xFFFF:
            return None  # the plant will not use it: nothing to wait for
        self.awaited[self.plant_step] = answer
        return replace(expected, status=tuple(
            page for page, ok in zip(expected.status, status_ok, strict=True) if ok))


# ---------------------------------------------------------------------------------------------
# The injector


@dataclass(frozen=True)
class Injection:
    """One thing the injector did: ``what`` (dropped, delayed, released, copied, shuffled,
    corrupted, undetected, renumbered, replayed, flooded, halted, started, spiked, stuck) at
    ``step``."""

    step: int
    what: str
    frame: str = ""
    detail: str = ""
    frames_in_block: int = 0   # flood: its frames that reached both receivers


#: what counts as an injected fault (the others are consequences: released, started)
PRIMARY = {"dropped", "delayed", "copied", "shuffled", "corrupted", "undetected", "replayed",
           "flooded", "halted", "spiked", "stuck", "renumbered"}


def message(can_id: int, data: bytes, *, extended: bool = False, remote: bool = False
            ) -> can.Message:
    if remote:
        return can.Message(arbitration_id=can_id, is_remote_frame=True, dlc=8,
                           is_extended_id=extended)
    return can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=extended)


class Injector:
    """Applies one :class:`FaultSpec` to a run of ``steps`` steps.

    Pass :meth:`tamper` and :meth:`on_firmware` to ``hil.session.run_session`` with ``model``
    (the :class:`FaultModel` of the run, which the injector keeps informed: frames a third
    node sends, the firmware halted and started).  ``third_node``: sends one frame of the
    flood on the bus, returns whether it went out (:class:`ThirdNode`); without one the flood
    only reaches the model (runs without a bus).  ``spec`` None: nothing is injected, the
    frames are only counted.  ``injections`` lists what was done, ``counts`` counts it.
    """

    def __init__(self, spec: FaultSpec | None, protocol: Protocol, steps: int,
                 model: FaultModel | None = None,
                 third_node: Callable[[can.Message], bool] | None = None):
        self.spec = spec
        self.protocol = protocol
        self.steps = steps
        self.model = model
        self.third_node = third_node
        self.firmware: FirmwareProcess | None = None
        self.injections: list[Injection] = []
        self.counts: Counter = Counter()
        self.encoded = 0       # frames the session made
        self.returned = 0      # frames the session was given to send
        self.first_step: int | None = None
        self.flood_sent: Counter = Counter()  # by "in_block", "outside", "unsent"
        self._names = {f.can_id: f.name for f in protocol.all_frames}
        self._delayed: dict[int, list[can.Message]] = {}
        self._history: deque[dict[int, can.Message]] = deque()
        self._restart_at: int | None = None
        self._stuck_on: tuple[int, int, int] | None = None  # can_id, value, last step
        if spec is None:
            return
        self.rng = np.random.default_rng([spec.seed, zlib.crc32(spec.name.encode())])
        self.window = spec.window(steps)
        if not 0 < self.window[0] < self.window[1] <= steps:
            raise FaultError(f"{spec.name}: window [{self.window[0]}, {self.window[1]}) does "
                             f"not fit a run of {steps} steps (stop defaults to the end - "
                             f"{DEFAULT_TAIL})")
        self.targets = self._targets(spec)
        if spec.kind == "flood":
            block = [i for i in BLOCK if protocol.by_id(i) is None]
            self._unknown_ids = np.array(block)

    def _targets(self, spec: FaultSpec) -> tuple[int, ...]:
        kinds = {"inputs": ("sensor_q", "sensor_delta", "setpoint"),
                 "sensors": ("sensor_q", "sensor_delta"), "": ()}[spec.info.targets]
        candidates = {f.name: f.can_id for f in self.protocol.input_frames if f.kind in kinds}
        if spec.frames is None:
            return tuple(candidates.values())
        for i, name in enumerate(spec.frames):
            if name not in candidates:
                raise FaultError(f"{spec.name}.frames[{i}]: {name} is not a frame of this "
                                 f"firmware (n = {self.protocol.n}, m = {self.protocol.m})")
        return tuple(candidates[name] for name in spec.frames)

    # --- hooks -------------------------------------------------------------------------------

    def on_firmware(self, firmware: FirmwareProcess) -> None:
        self.firmware = firmware

    def tamper(self, step: int, frames: list[can.Message]) -> list[can.Message]:
        """What is sent for ``step`` instead of ``frames``."""
        if self.model is not None:
            self.model.plant_step = step
        self.encoded += len(frames)
        if self.spec is not None:
            if self.spec.kind == "stale":  # what was sent at each step, for the replays
                self._history.append({m.arbitration_id: m for m in frames})
                if len(self._history) > self.spec.params["age"] + 1:
                    self._history.popleft()
            frames = getattr(self, f"_{self.spec.kind}")(step, list(frames))
        self.returned += len(frames)
        return frames

    @property
    def injected(self) -> int:
        return sum(c for what, c in self.counts.items() if what in PRIMARY)

    def _note(self, step: int, what: str, can_id: int | None = None, detail: str = "",
              frames_in_block: int = 0) -> None:
        self.injections.append(Injection(step, what, self._names.get(can_id, ""), detail,
                                         frames_in_block))
        self.counts[what] += 1
        if what in PRIMARY and self.first_step is None:
            self.first_step = step

    # --- deciding where the fault hits -------------------------------------------------------

    def _step_hit(self, step: int) -> bool:
        start, stop = self.window
        if not start <= step < stop:
            return False
        if self.spec.at is not None:
            return step in self.spec.at
        return bool(self.rng.random() < self.spec.rate)

    def _frame_hits(self, step: int, frames: list[can.Message]) -> list[bool]:
        """Per frame of ``frames``: whether the fault hits it."""
        start, stop = self.window
        hits = [False] * len(frames)
        if not start <= step < stop:
            return hits
        index = [i for i, m in enumerate(frames) if m.arbitration_id in self.targets]
        if self.spec.at is not None:
            if step in self.spec.at and index:
                if self.spec.frames is None:
                    index = [index[int(self.rng.integers(len(index)))]]
                for i in index:
                    hits[i] = True
            return hits
        for i in index:
            hits[i] = bool(self.rng.random() < self.spec.rate)
        return hits

    # --- the kinds ---------------------------------------------------------------------------

    def _drop(self, step, frames):
        kept = []
        for m, hit in zip(frames, self._frame_hits(step, frames), strict=True):
            if hit:
                self._note(step, "dropped", m.arbitration_id)
            else:
                kept.append(m)
        return kept

    def _delay(self, step, frames):
        late = self.spec.params["steps"]
        out = self._delayed.pop(step, [])
        for m in out:
            self._note(step, "released", m.arbitration_id)
        for m, hit in zip(frames, self._frame_hits(step, frames), strict=True):
            if hit:
                self._delayed.setdefault(step + late, []).append(m)
                self._note(step, "delayed", m.arbitration_id, f"to step {step + late}")
            else:
                out.append(m)
        return out

    def _duplicate(self, step, frames):
        out = []
        for m, hit in zip(frames, self._frame_hits(step, frames), strict=True):
            out.append(m)
            if hit:
                out.append(message(m.arbitration_id, m.data))
                self._note(step, "copied", m.arbitration_id)
        return out

    def _reorder(self, step, frames):
        if not self._step_hit(step) or len(frames) < 2:
            return frames
        order = self.rng.permutation(len(frames))
        if np.array_equal(order, np.arange(len(frames))):
            order = np.roll(order, 1)
        self._note(step, "shuffled", detail=" ".join(map(str, order)))
        return [frames[i] for i in order]

    def _corrupt_crc(self, step, frames):
        out = []
        for m, hit in zip(frames, self._frame_hits(step, frames), strict=True):
            if hit:
                mask = self.spec.params["mask"] or int(self.rng.integers(1, 256))
                data = bytearray(m.data)
                data[0] ^= mask
                m = message(m.arbitration_id, data)
                self._note(step, "corrupted", m.arbitration_id, f"crc ^ {mask:#04x}")
            out.append(m)
        return out

    def _corrupt_payload(self, step, frames):
        out = []
        for m, hit in zip(frames, self._frame_hits(step, frames), strict=True):
            if hit:
                bits = self.rng.choice(np.arange(8, 64), self.spec.params["bits"],
                                       replace=False)
                data = bytearray(m.data)
                for bit in bits:
                    data[bit // 8] ^= 1 << (bit % 8)
                m = message(m.arbitration_id, data)
                frame = self.protocol.by_id(m.arbitration_id)
                detected = e2e_crc(frame.data_id, bytes(data[1:])) != data[0]
                self._note(step, "corrupted" if detected else "undetected", m.arbitration_id,
                           "bits " + " ".join(map(str, sorted(int(b) for b in bits))))
            out.append(m)
        return out

    def _step_index(self, step, frames):
        out = []
        for m, hit in zip(frames, self._frame_hits(step, frames), strict=True):
            if hit:
                shown = (step + int(self.rng.integers(1, 1 << 16))) & 0xFFFF  # never its own
                value = int.from_bytes(m.data[4:], "little", signed=True)
                m = self._value_frame(m, shown, value)
                self._note(step, "renumbered", m.arbitration_id, f"step {shown}")
            out.append(m)
        return out

    def _stale(self, step, frames):
        age, before = self.spec.params["age"], self.spec.params["position"] == "before"
        old = self._history[0] if len(self._history) == age + 1 else None
        out = []
        for m, hit in zip(frames, self._frame_hits(step, frames), strict=True):
            replay = old.get(m.arbitration_id) if hit and old is not None else None
            if replay is not None:
                copy = message(replay.arbitration_id, replay.data)
                out += [copy, m] if before else [m, copy]
                self._note(step, "replayed", m.arbitration_id, f"from step {step - age}")
            else:
                out.append(m)
        return out

    def _flood(self, step, frames):
        if not self._step_hit(step):
            return frames
        p = self.spec.params
        inside = set(self.rng.choice(p["burst"], p["in_block"], replace=False).tolist())
        reached = 0
        for k in range(p["burst"]):
            if k in inside:
                m = message(int(self.rng.choice(self._unknown_ids)), self.rng.bytes(8))
            else:
                style = int(self.rng.integers(8))
                if style < 3:  # extended identifier (not 0x1FFFFFFF: ThirdNode.NOTHING)
                    m = message(int(self.rng.integers((1 << 29) - 1)), self.rng.bytes(8),
                                extended=True)
                elif style == 3:  # remote frame, identifier inside the block
                    m = message(int(self.rng.choice(BLOCK)), b"", remote=True)
                else:  # another node's standard identifier outside the block
                    can_id = int(self.rng.integers(0x7FF - len(BLOCK)))
                    m = message(can_id if can_id < BLOCK.start else can_id + len(BLOCK),
                                self.rng.bytes(8))
            sent = self.third_node(m) if self.third_node is not None else True
            where = "in_block" if in_id_block(m) else "outside"
            self.flood_sent[where if sent else "unsent"] += 1
            if sent and where == "in_block":
                self.counts["flood_in_block"] += 1
                reached += 1
                if self.model is not None:
                    self.model.receive(m)
        self._note(step, "flooded", detail=f"{p['burst']} frames", frames_in_block=reached)
        return frames

    def _restart(self, step, frames):
        if self._restart_at == step:
            self._start(step)
        if self._restart_at is None and self._step_hit(step):
            how = self.spec.params["signal"]
            if self.firmware is not None:
                self.firmware.halt(how)
            if self.model is not None:
                self.model.halt()
            self._note(step, "halted", detail=f"SIG{how.upper()}")
            self._restart_at = step + self.spec.params["down"]
            if self._restart_at == step:
                self._start(step)
        return frames

    def _start(self, step: int) -> None:
        if self.firmware is not None:
            self.firmware.start()
        if self.model is not None:
            self.model.start()
        self._note(step, "started")
        self._restart_at = None

    def _value_frame(self, m: can.Message, step: int, value: int) -> can.Message:
        frame = self.protocol.by_id(m.arbitration_id)
        alive = m.data[1] & 0x0F
        value = (value + (1 << 31)) % TURN - (1 << 31)
        return message(m.arbitration_id, self.protocol.encode(frame.name, value, step=step,
                                                              alive=alive))

    def _spike(self, step, frames):
        out = []
        amplitude = self.spec.params["amplitude"]
        for m, hit in zip(frames, self._frame_hits(step, frames), strict=True):
            if hit:
                sign = 1 if self.rng.random() < 0.5 else -1
                offset = sign * int(round(amplitude * TURN / (2 * math.pi)))
                value = int.from_bytes(m.data[4:], "little", signed=True)
                m = self._value_frame(m, step, value + offset)
                self._note(step, "spiked", m.arbitration_id, f"{sign * amplitude:+g} rad")
            out.append(m)
        return out

    def _stuck(self, step, frames):
        if self._stuck_on is None and self._step_hit(step):
            candidates = [m for m in frames if m.arbitration_id in self.targets]
            chosen = candidates[int(self.rng.integers(len(candidates)))]
            value = int.from_bytes(chosen.data[4:], "little", signed=True)
            self._stuck_on = (chosen.arbitration_id, value,
                           step + self.spec.params["duration"] - 1)
            self._note(step, "stuck", chosen.arbitration_id,
                       f"{self.spec.params['duration']} steps")
        if self._stuck_on is None:
            return frames
        can_id, value, last = self._stuck_on
        if step >= last:
            self._stuck_on = None
        return [self._value_frame(m, step, value) if m.arbitration_id == can_id else m
                for m in frames]


class ThirdNode:
    """Another node on the bus (the flood's sender): a python-can socket of its own."""

    #: it sends only; a filter nobody matches keeps its receive queue empty
    NOTHING = [{"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF, "extended": True}]

    def __init__(self, channel: str):
        self.bus = can.Bus(interface="socketcan", channel=channel, receive_own_messages=False,
                           can_filters=self.NOTHING)

    def send(self, m: can.Message) -> bool:
        """Sends ``m``; a full transmit queue (ENOBUFS) is waited out, up to a limit."""
        for _ in range(FLOOD_RETRIES):
            try:
                self.bus.send(m)
                return True
            except can.CanOperationError:
                time.sleep(0.0005)
        return False

    def close(self) -> None:
        self.bus.shutdown()

    def __enter__(self) -> ThirdNode:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# A run without a bus (unit tests, offline exploration)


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


# ---------------------------------------------------------------------------------------------
# Observing and checking a run


def classify(answered: Sequence[bool], safe_entries: int, recoveries: int, restarts: int,
             answered_after_restart: bool) -> str:
    """The outcome of a run (see the module docstring): each safe-state entry is left by at
    most one recovery, so as many recoveries as entries means the last one was left."""
    if restarts:
        return "recover" if answered_after_restart else "down"
    if answered and not answered[-1]:
        return "silent"
    if safe_entries:
        return "recover" if recoveries >= safe_entries else "safe-state"
    return "ride-through" if all(answered) else "hold"


def firmware_runs(result) -> list[dict]:
    """Every firmware process of a session (``hil.session.SessionResult``), oldest first,
    with the safe-state entries and recoveries its stderr reported."""
    final = {k: v for k, v in result.firmware.items() if k != "previous"}
    runs = [*result.firmware.get("previous", []), final]
    for run in runs:
        path = Path(result.out_dir) / run.get("stderr", "")
        text = path.read_text(errors="replace") if path.is_file() else ""
        run["stderr_safe_entries"] = text.count(SAFE_LINE)
        run["stderr_recoveries"] = text.count(RECOVER_LINE)
    if final.get("returncode") is None and not final.get("ready"):
        runs.pop()  # halted at the end: no process was running
    return runs


@dataclass
class Verdict:
    """What :func:`check` found: the outcome, the two must-be-zero figures, the failures."""

    outcome: str
    predicted: str
    allowed: tuple[str, ...]
    expected: str
    injected: int
    frames_lost: int
    lost_detail: dict
    crashes: int
    failures: list[str]
    checks: int
    complete: bool

    @property
    def matches(self) -> bool:
        return not self.failures

    def as_json(self) -> dict:
        return {"outcome": self.outcome, "predicted_outcome": self.predicted,
                "allowed_outcomes": list(self.allowed), "expected_behaviour": self.expected,
                "injected": self.injected,
                "frames_lost": self.frames_lost, "frames_lost_detail": self.lost_detail,
                "crashes": self.crashes, "matches": self.matches,
                "failures": self.failures[:20], "checks": self.checks,
                "complete": self.complete}


class _Checks:
    def __init__(self):
        self.failures: list[str] = []
        self.count = 0

    def expect(self, ok: bool, failure: str) -> bool:
        self.count += 1
        if not ok:
            self.failures.append(failure)
        return ok


def check(spec: FaultSpec | None, injector: Injector, model: FaultModel, result,
          reference_words: np.ndarray | None = None,
          recover_after: int = DEFAULT_RECOVER_AFTER) -> Verdict:
    """Compares a finished session (``hil.session.SessionResult``, its frame logs and the
    firmware's output files) with the written-down :func:`behaviour` of ``spec`` and with
    ``model``'s prediction; ``reference_words``: the torque words of the in-process
    fixed-point loop on the same plant."""
    rule = behaviour(spec, recover_after)
    c = _Checks()
    protocol = model.protocol
    steps = result.steps_done
    complete = result.error is None and steps == result.steps_planned
    c.expect(result.error is None or result.error_kind == "diverged",
             f"the run stopped at step {steps}: {result.error_kind}: {result.error}")

    # crashes: every firmware process ended as it was told to; the tester raised nothing
    runs = firmware_runs(result)
    crashes = int(result.error_kind == "error")
    for index, run in enumerate(runs):
        told = run.get("halted", "term")
        wanted = -9 if told == "kill" else 0
        clean = run.get("returncode") == wanted and not run.get("killed") and (
            told == "kill" or bool(run.get("stopped")))
        crashes += not clean
        c.expect(clean, f"firmware process {index} ended with status {run.get('returncode')} "
                        f"(killed after the stop timeout: {run.get('killed')}, STOPPED line: "
                        f"{bool(run.get('stopped'))}); expected {wanted} "
                        f"({'the injected SIGKILL' if told == 'kill' else 'SIGTERM'})")

    # frames lost: what each side sent against what the logs hold
    logged = {path.suffix: read_frames(path) for path in result.logs}
    text = logged.get(".log", [])
    hellos = sum(not m.is_rx and m.arbitration_id == ID_HELLO for m in text)
    sent_logged = sum(not m.is_rx for m in text) - hellos  # the start-up exchanges apart
    kinds = Counter(("firmware" if m.arbitration_id in _firmware_ids(protocol) else "other")
                    for m in text if m.is_rx)
    predicted_fw = sum(a.frames for a in model.answers) + sum(  # IDENTITY, CONSTANTS, DUMP
        2 + len(h["words"]) for h in result.hellos)  # (the words: checked by the session)
    send_errors = sum(int(run.get("stopped", {}).get("send_errors", 0)) for run in runs)
    lost = {"plant": abs(injector.returned - sent_logged)
            + abs(injector.returned - sum(v for k, v in result.frames_sent.items()
                                          if k != "hello")),
            "firmware": abs(predicted_fw - kinds["firmware"]) + send_errors,
            "third_node": abs(injector.counts["flood_in_block"] - kinds["other"]),
            "binary_log": sum(abs(len(frames) - len(text)) for frames in logged.values())}
    frames_lost = sum(lost.values())
    c.expect(frames_lost == 0,
             f"frames lost: {lost} (plant sent {injector.returned}, logged "
             f"{sent_logged}; firmware predicted {predicted_fw}, logged {kinds['firmware']}; "
             f"third node {injector.counts['flood_in_block']} in the block, logged "
             f"{kinds['other']})")

    # the torque sets in the log, replayed through the plant's receiver, against the model
    replay = Assembler(protocol, protocol.torque_frames)
    got = []
    for m in text:
        if not m.is_rx and m.arbitration_id == ID_HELLO:
            replay.alive = AliveTracker()  # as the plant's receiver starts afresh
        if m.is_rx and protocol.by_id(m.arbitration_id) in protocol.torque_frames:
            done = replay.feed(m.arbitration_id, bytes(m.data))
            if done is not None:
                got.append((done.step, done.values))
    want = [(a.expected.step, a.expected.torque) for a in model.answers if a.torque_accepted]
    if model.program is None:
        got, want = [s for s, _ in got], [s for s, _ in want]
    c.expect(got == want, "torque sets in the log differ from the model's: "
                          + _first_difference(got, want, "set"))

    # every status frame the plant accepted, field for field
    status = result.status_history
    unknown = () if model.program is not None else ("saturations", "rlse_resets")
    pages = [(a.expected.step, page, fields) for a in model.answers
             for (page, fields), ok in zip(a.expected.status, a.status_accepted, strict=True)
             if ok]
    c.expect(len(status) == len(pages), f"{len(status)} status frames received, the model "
                                        f"predicts {len(pages)}")
    for entry, (step, page, fields) in zip(status, pages, strict=False):
        differ = sorted(k for k in entry if k in fields and k not in unknown
                        and fields[k] is not None and entry[k] != fields[k])
        if not c.expect((entry["step"], entry["page"]) == (step & 0xFFFF, page) and not differ,
                        f"status frame at plant step {entry['plant_step']} (step "
                        f"{entry['step']}, page {entry['page']}) differs from the model's "
                        f"(step {step}, page {page}): "
                        + ", ".join(f"{k} {entry[k]} != {fields[k]}" for k in differ)):
            break

    # which steps the plant waited for and got; what the plant's receivers rejected
    answered = [bool(v) for v in result.answered[:steps]]
    predicted_answered = [i in model.awaited for i in range(steps)]
    c.expect(answered == predicted_answered,
             "steps answered differ from the model's: "
             + _first_difference(answered, predicted_answered, "step"))
    plant_want = Counter(model.plant_rejected)
    plant_want["UNKNOWN_ID"] += injector.counts["flood_in_block"]
    plant_got = Counter({k: v for k, v in result.plant_rejected.items() if v})
    c.expect(plant_got == +plant_want, f"plant rejections {dict(plant_got)}, the model "
                                       f"predicts {dict(+plant_want)}")

    # each firmware process: steps, safe-state entries and recoveries
    model_runs = model.run_records()
    c.expect(len(runs) == len(model_runs),
             f"{len(runs)} firmware processes, the model has {len(model_runs)}")
    for index, (run, want_run) in enumerate(zip(runs, model_runs, strict=False)):
        stopped = run.get("stopped") or {}
        seen = {"steps": int(stopped["steps"]) if "steps" in stopped else None,
                "safe_entries": run["stderr_safe_entries"],
                "recoveries": run["stderr_recoveries"]}
        if stopped:
            c.expect(int(stopped["safe_entries"]) == seen["safe_entries"] and
                     int(stopped["recoveries"]) == seen["recoveries"],
                     f"firmware process {index}: STOPPED {stopped} disagrees with its stderr")
        else:
            seen["steps"] = want_run["steps"]  # killed: no STOPPED line (the log has them)
        c.expect(seen == want_run, f"firmware process {index}: {seen}, the model predicts "
                                   f"{want_run}")

    # the outcome, observed and predicted, against the written-down one
    restarts = len(runs) - 1 if runs else 0
    last_start = model.started_at[-1]
    outcome = classify(answered, sum(r["stderr_safe_entries"] for r in runs),
                       sum(r["stderr_recoveries"] for r in runs), restarts,
                       any(answered[last_start:]))
    predicted = classify(predicted_answered, sum(r["safe_entries"] for r in model_runs),
                         sum(r["recoveries"] for r in model_runs), model.run,
                         any(predicted_answered[last_start:]))
    injected = injector.injected
    allowed = rule.outcomes if injected else ("ride-through",)
    c.expect(outcome == predicted, f"outcome {outcome}, the model predicts {predicted}")
    if complete:
        c.expect(outcome in allowed, f"outcome {outcome}, expected "
                                     f"{' or '.join(allowed)}: {rule.expected}")
    if spec is not None:
        c.expect(injected > 0, f"{spec.name}: no fault was injected in steps "
                               f"{injector.window[0]}-{injector.window[1] - 1}")

    # the firmware's rejection counters (its last status pages): which moved, how many
    counters = {r.name: result.status.get(f"rej_{r.name.lower()}", 0) for r in Reject}
    moved = sorted(k for k, v in counters.items() if v and k not in rule.may_reject)
    if injector.counts["undetected"] == 0:
        c.expect(not moved, f"rejection counters that must not move did: "
                            f"{ {k: counters[k] for k in moved} } (allowed: "
                            f"{', '.join(sorted(rule.may_reject)) or 'none'})")
    for name, (page_step, counted, count) in _exact_counts(rule, injector, status).items():
        c.expect(counted == count, f"{name}: the firmware counted {counted} by step "
                                   f"{page_step}, the injections before it make {count}")

    # torques against the in-process fixed-point loop on the same plant
    if reference_words is not None:
        words = np.asarray(result.torque_words[:steps], dtype=np.int64)
        ref = np.asarray(reference_words, dtype=np.int64)
        upto = steps if rule.bit_identical or injector.first_step is None \
            else min(injector.first_step, steps)
        upto = min(upto, len(ref))  # the fixed-point loop stops where its arm diverges
        same = np.array_equal(words[:upto], ref[:upto])
        c.expect(same, f"torques differ from the fixed-point loop before step {upto}: "
                       + _first_difference(words[:upto].tolist(), ref[:upto].tolist(), "step"))
    return Verdict(outcome, predicted, allowed, rule.expected, injected, frames_lost, lost,
                   crashes, c.failures, c.count, complete)


def _exact_counts(rule: Behaviour, injector: Injector, status: list[dict]) -> dict:
    """name -> (step, counted, injected): each counter the rule fixes, from the last status
    page that carries it at a step without injections (everything sent at earlier steps has
    been received by then), against the injections of the steps before it."""
    fixed = rule.exact(Counter())
    hit = {i.step for i in injector.injections}
    out = {}
    for name in fixed:
        key = f"rej_{name.lower()}"
        entry = next((e for e in reversed(status) if key in e and e["plant_step"] not in hit
                      and e["step"] == e["plant_step"] & 0xFFFF), None)
        if entry is None:
            continue
        earlier = [i for i in injector.injections if i.step < entry["step"]]
        before = Counter(i.what for i in earlier)
        before["flood_in_block"] = sum(i.frames_in_block for i in earlier)
        out[name] = (entry["step"], entry[key], rule.exact(before)[name])
    return out


def _firmware_ids(protocol: Protocol) -> set[int]:
    return {f.can_id for f in protocol.all_frames if f.sender == "FIRMWARE"}


def _first_difference(got: list, want: list, what: str) -> str:
    for i, (a, b) in enumerate(zip(got, want, strict=False)):
        if a != b:
            return f"first at {what} {i}: {a} != {b}"
    return f"{len(got)} against {len(want)}"
