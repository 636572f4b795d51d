"""The plant side of a HIL run: the Python plant exchanging CAN frames with the running firmware.

One run (:func:`run_session`): start the generated host firmware on the interface
(:mod:`hil.firmware`), open python-can ``interface="socketcan"`` on it (its socket then carries
each step's frames in batches, :mod:`hil.link`), and for every control step k send the sensor
and setpoint frames of step k, wait for the N torque frames of step k, decode them (every
rejected frame counted by reason), integrate the plant over one period with that torque,
repeat.  Every frame goes to ``frames.log`` and ``frames.blf`` (:mod:`hil.logs`).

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
"""

from __future__ import annotations

import copy
import gc
import json
import signal
import time
import typing
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
from can.interfaces.socketcan.constants import CAN_RTR_FLAG

from codegen.protocol import (
    CONSTANTS_PAGE,
    ID_DUMP,
    ID_HELLO,
    ID_STATUS,
    IDENTITY_PAGE,
    PERIOD_S,
    AliveTracker,
    Assembler,
    Fault,
    PeerMismatch,
    Protocol,
    ProtocolError,
    Reject,
    bus_load,
    check_config_digest,
    check_peer_digest,
    describe_protocol,
)
from reference.cases import Scenario
from reference.errors import RunFailedError
from reference.fixed import trig
from reference.fixed.qformat import QFormat
from reference.loop import Record, check_divergence, initial_state
from reference.plant import Plant

from .board.nodes import open_link
from .firmware import DEFAULT_RECOVER_AFTER, FirmwareError, FirmwareProcess, batch_scheduling
from .firmware_program import fault_count
from .logs import FrameLog, Interrupted, SignalGuard

MODES = ("lockstep", "realtime")
#: the protocol's identifier block, the acceptance filter of both sides: 0x100..0x13F, data
#: frames with 11-bit identifiers only (the kernel filter's mask also covers the RTR flag)
ID_BLOCK, ID_BLOCK_MASK = 0x100, 0x7C0
CAN_FILTERS = [{"can_id": ID_BLOCK, "can_mask": ID_BLOCK_MASK | CAN_RTR_FLAG, "extended": False}]
STEP_TIMEOUT_S = 1.0
HELLO_TIMEOUT_S = 2.0  # the start-up exchange: IDENTITY and every state word
DRAIN_S = 0.02
STOP_POLL_STEPS = 64  # steps between polls of stop_requested and flushes of the text log
WARM_UP_STEPS = 100  # bench: steps of the throwaway run before the measured ones
SPIN_S = 0.0003  # real-time mode: sleep until this close to a send instant, then spin

#: ``tamper(step, frames) -> frames``: what is actually sent for a step (drop, add, change)
Tamper = Callable[[int, list[can.Message]], list[can.Message]]


class HilError(RunFailedError):
    """A HIL run could not go on; the message names the step and frames at fault."""


class MismatchedPeer(HilError):
    """The firmware's configuration digest is not the plant's: they refuse each other."""


class FirmwareSilent(HilError):
    """The firmware did not answer a step whose inputs it received complete."""

    def __init__(self, message: str, step: int):
        super().__init__(message)
        self.step = step


# ---------------------------------------------------------------------------------------------
# The firmware's configuration as the plant needs it


@dataclass(frozen=True)
class WireFormat:
    """What a firmware folder's frames carry: the protocol and the two Q formats of its values."""

    protocol: Protocol
    endpoint: QFormat
    torque: QFormat
    #: ``intermediate.json`` "state_layout": (field, shape) of every state word, for names
    state_layout: tuple = ()

    @classmethod
    def of_firmware(cls, folder: str | Path) -> WireFormat:
        """From ``folder/intermediate.json`` (sizes and the plan's formats the C was built with)."""
        path = Path(folder) / "intermediate.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not a generated firmware folder")
        data = json.loads(path.read_text())
        formats = data["formats"]
        wire = cls.of_sizes(data["n"], data["m"], formats["endpoint"], formats["torque"], data)
        layout = tuple((name, tuple(shape)) for name, shape in data.get("state_layout", ()))
        return cls(wire.protocol, wire.endpoint, wire.torque, layout)

    def word_names(self) -> list[str]:
        """``theta_e[0][1]``, ... : the name of every state word, in DUMP order."""
        names = []
        for name, shape in self.state_layout:
            for index in np.ndindex(*shape) if shape else [()]:
                names.append(name + "".join(f"[{i}]" for i in index))
        return names

    @classmethod
    def of_sizes(cls, n: int, m: int, endpoint_frac: int, torque_frac: int,
                 identity: dict | None = None) -> WireFormat:
        """``identity``: the intermediate description (its digest is the firmware's)."""
        protocol = describe_protocol(n, m, endpoint_frac=endpoint_frac, torque_frac=torque_frac,
                                     identity=identity)
        return cls(protocol, QFormat(endpoint_frac, 32), QFormat(torque_frac, 32))


def in_id_block(message: can.Message) -> bool:
    """Whether the acceptance filters of both sides let ``message`` through."""
    return (not message.is_extended_id and not message.is_remote_frame
            and message.arbitration_id & ID_BLOCK_MASK == ID_BLOCK)


def int32(word: int) -> int:
    """A 32-bit pattern (binary angles come as 0 .. 2^32 - 1) as int32 two's complement."""
    word &= 0xFFFFFFFF
    return word - (1 << 32) if word & 0x80000000 else word


# ---------------------------------------------------------------------------------------------
# What the plant side is: the closed-loop plant, or recorded inputs (exchange benchmark)


@dataclass
class StepInputs:
    """The integer words of one step's input frames."""

    q: list[int]
    delta: list[int]
    p: list[int]


class StepSource(typing.Protocol):
    """What a run needs from its plant side, step by step: :class:`ClosedLoopPlant` (the
    closed loop) or :class:`RecordedInputs` (recorded inputs, the exchange benchmark)."""

    steps: int

    def warm_up(self) -> None:
        """Before the first step (e.g. compile the plant's kernels)."""

    def inputs(self, i: int) -> StepInputs:
        """The integer words of step ``i``'s input frames."""

    def apply(self, i: int, torque_words: Sequence[int]) -> str | None:
        """Step ``i``'s answer applied; a reason to stop (the plant diverged), else None."""

    def arrays(self) -> dict[str, np.ndarray]:
        """What the run recorded (``flexarm simulate``'s keys), empty without a plant."""


class ClosedLoopPlant:
    """``reference.plant.Plant`` of a scenario in the timing and encoding of ``reference.loop``.

    :meth:`inputs` reads the sensors at sample i (encoded as the frames carry them) and
    :meth:`apply` holds the torque over [t_i, t_{i+1}) and integrates; ``record`` is what
    ``flexarm simulate`` records.  Also used offline by ``flexarm replay``.
    """

    def __init__(self, scenario: Scenario, wire: WireFormat, steps: int | None = None):
        o = scenario.options
        self.scenario = scenario
        self.wire = wire
        self.period = o.period
        self.steps = steps if steps is not None else int(round(o.duration / o.period)) + 1
        x0, self.holding = initial_state(scenario.plant_dyn, scenario.path(0.0),
                                         scenario.arm.path.elbow)
        self.plant = Plant(scenario.plant_dyn, x0, o.period, o.step, o.sensors)
        self.record = Record()
        self.meas = self.plant.measure()
        self.pd_now = scenario.path(0.0)
        self._next_path: tuple[float, np.ndarray] | None = None  # (t, path(t)) of the last step

    def warm_up(self) -> None:
        """Two throwaway steps on a copy, so that the first real steps pay no first-call
        costs (milliseconds in the guest: missed periods for a firmware on the wall clock)."""
        dry_run = copy.deepcopy(self)
        for i in range(2):
            dry_run.inputs(i)
            dry_run.apply(i, [self.wire.torque.to_fixed(float(v)) for v in self.holding])

    def inputs(self, i: int) -> StepInputs:
        t = i * self.period
        if i:
            self.meas = self.plant.measure()
        cached = self._next_path
        self.pd_now = cached[1] if cached is not None and cached[0] == t else self.scenario.path(t)
        t_next = t + self.period
        setpoint_next = self.scenario.path(t_next)
        self._next_path = (t_next, setpoint_next)
        return StepInputs([int32(trig.rad_to_binary(float(v))) for v in self.meas.q],
                          [int32(trig.rad_to_binary(float(v))) for v in self.meas.delta],
                          [self.wire.endpoint.to_fixed(float(v)) for v in setpoint_next])

    def apply(self, i: int, torque_words: Sequence[int]) -> str | None:
        """Records sample i with its torque and integrates one period; a divergence message."""
        tau = np.array([self.wire.torque.to_float(int(w)) for w in torque_words])
        r = self.record
        r.t.append(i * self.period)
        r.p.append(self.meas.p)
        r.pd.append(self.pd_now)
        r.q.append(self.meas.q)
        r.eps.append(self.meas.delta)
        r.tau.append(tau)
        r.error = check_divergence(i * self.period, self.meas, self.pd_now, tau)
        if r.error is not None:
            return str(r.error)
        if i + 1 < self.steps:
            self.plant.advance(tau)
        return None

    def arrays(self) -> dict[str, np.ndarray]:
        return self.record.arrays() if self.record.t else {}


class RecordedInputs:
    """Inputs recorded from a closed loop (``ProgramController.io``), replayed; no plant."""

    def __init__(self, q: np.ndarray, delta: np.ndarray, p: np.ndarray):
        self.q, self.delta, self.p = (np.asarray(a, dtype=np.int64) for a in (q, delta, p))
        self.steps = len(self.q)

    def inputs(self, i: int) -> StepInputs:
        return StepInputs([int32(v) for v in self.q[i]], [int32(v) for v in self.delta[i]],
                          [int(v) for v in self.p[i]])

    def warm_up(self) -> None:
        pass

    def apply(self, i: int, torque_words: Sequence[int]) -> str | None:
        return None

    def arrays(self) -> dict[str, np.ndarray]:
        return {}


# ---------------------------------------------------------------------------------------------
# What the firmware will do with the frames it receives (the written-down expected behaviour)


@dataclass(frozen=True)
class HelloReply:
    """What the firmware answers a HELLO with: STATUS pages IDENTITY (every field, as
    ``FirmwareModel.status_fields``) and CONSTANTS, then a DUMP frame per state word (None: no
    controller model)."""

    fields: dict
    words: tuple[int, ...] | None

    @property
    def frames(self) -> int:
        """IDENTITY, CONSTANTS and the DUMP frames."""
        return 2 + (len(self.words) if self.words is not None else 0)


@dataclass(frozen=True)
class ExpectedAnswer:
    """The firmware's answer to a completed step, as :class:`FirmwareModel` predicts it."""

    step: int                        # the 16-bit step field of the answer
    zero_torque: bool                # answered in SAFE_STATE
    status: tuple[tuple[int, dict[str, int]], ...]  # (page, every field) sent, in order
    fault: Fault                     # fault state once the step is done
    missing_periods: int
    recovered: bool                  # the step ended the safe state
    torque: tuple[int, ...] | None   # the torque words, when the model runs the controller


class FirmwareModel:
    """Python mirror of the host firmware's receive path: ``protocol_rx`` (the
    :class:`~codegen.protocol.Assembler`) plus ``main.c``'s lockstep policy.

    In lockstep the model predicts every answer exactly: which steps complete, the missing
    periods counted for skipped step indices, SAFE_STATE after ``safe_after_missing`` of them
    (zero torque), recovery after ``recover_after`` healthy steps (the controller resumes: its
    next step re-seeds the histories from its measurement, the estimate kept), the STATUS
    pages sent and their fields; with ``program`` (an ``AdaptiveProgram``, each step given its
    step index: the gap guard) also the torque words.  On the wall clock (real-time mode) only
    *whether* a step completes is predictable.
    """

    def __init__(self, protocol: Protocol, recover_after: int = DEFAULT_RECOVER_AFTER,
                 program=None):
        self.protocol = protocol
        self.rx = Assembler(protocol, require_hello=True)
        self.recover_after = recover_after
        self.hello_replies: list[HelloReply] = []
        self.program = program
        self.state = program.initial_state() if program is not None else None
        self.steps = 0  # completed steps (the firmware's fw.steps)
        self.status_page = 0
        self.healthy_run = 0
        self.safe_entries = 0
        self.recoveries = 0

    @classmethod
    def with_controller(cls, protocol: Protocol, scenario: Scenario, plan,
                        recover_after: int = DEFAULT_RECOVER_AFTER) -> FirmwareModel:
        """A model that also runs the integer program of ``plan`` (the firmware's ctrl_step:
        the plan's adaptive law, ``hil.firmware_program``)."""
        from .firmware_program import firmware_program

        return cls(protocol, recover_after, firmware_program(scenario, plan))

    def _tick(self) -> None:
        before = self.rx.fault
        self.rx.tick()
        if self.rx.fault == Fault.SAFE_STATE and before != Fault.SAFE_STATE:
            self.safe_entries += 1
            self.healthy_run = 0

    def status_fields(self) -> dict[str, int]:
        """Every STATUS field now (saturations, RLSE resets and the state digest known only
        with ``program``: without, those three are None)."""
        if self.program is None:
            fields = self.rx.status_fields()
            fields.update(saturations=None, rlse_resets=None, state_digest=None)
            return fields
        return self.rx.status_fields(min(self.program.b.sat.total(), 0xFFFF),
                                     min(fault_count(self.state), 0xFFFF), self.state.flat())

    def state_words(self) -> tuple[int, ...] | None:
        return tuple(int(w) for w in self.state.flat()) if self.state is not None else None

    def receive(self, message: can.Message) -> ExpectedAnswer | None:
        """The firmware receives ``message`` (only frames its acceptance filter passes)."""
        if not in_id_block(message):
            return None
        if message.arbitration_id == ID_HELLO:  # answered with IDENTITY and the DUMP
            self.rx.feed(ID_HELLO, bytes(message.data[: message.dlc]))
            if self.rx.hello_reply:
                self.rx.hello_reply = False
                self.hello_replies.append(HelloReply(self.status_fields(), self.state_words()))
            return None
        previous = self.rx.last_done
        done = self.rx.feed(message.arbitration_id, bytes(message.data[: message.dlc]))
        if done is None:
            return None
        advance = (done.step - previous) & 0xFFFF if previous is not None else 0
        pages: list[tuple[int, dict[str, int]]] = []
        if advance > 1:  # skipped step indices: missing periods, then STATUS page STATE
            self.rx.completed_since_tick = False
            for _ in range(min(advance - 1, 255)):
                self._tick()
            self.rx.completed_since_tick = True
            pages.append((0, self.status_fields()))
        zero = self.rx.fault == Fault.SAFE_STATE
        recover = False
        torque = None
        if zero:
            self.healthy_run = self.healthy_run + 1 if advance == 1 else 0
            recover = 0 < self.recover_after <= self.healthy_run
            torque = (0,) * self.protocol.n
        elif self.program is not None:
            n, m = self.protocol.n, self.protocol.m
            values = done.values
            torque = tuple(self.program.step(self.state, list(values[:n]),
                                             list(values[n:n + m]), list(values[n + m:]),
                                             done.step))
        self.steps += 1
        if self.steps % self.protocol.status_period_steps == 0:
            pages.append((self.status_page, self.status_fields()))
            self.status_page = (self.status_page + 1) % len(self.protocol.status_frame.pages)
        if recover:
            if self.program is not None:  # ctrl_resume(): re-seeded at the next step
                self.program.resume(self.state)
            self.rx.fault, self.rx.missing_periods = Fault.OK, 0
            self.healthy_run = 0
            self.recoveries += 1
        self._tick()
        return ExpectedAnswer(done.step, zero, tuple(pages), self.rx.fault,
                              self.rx.missing_periods, recover, torque)


def word_differences(got: Sequence[int], want: Sequence[int], names: Sequence[str],
                     when: str) -> list[str]:
    """One line per state word of the firmware that differs from the model's, naming it."""
    lines = []
    if len(got) != len(want):
        lines.append(f"{when}: the firmware sent {len(got)} state words, the model has "
                     f"{len(want)}")
    for index, (a, b) in enumerate(zip(got, want, strict=False)):
        if int(a) != int(b):
            name = names[index] if index < len(names) else f"word {index}"
            lines.append(f"{when}: state word {name} (DUMP index {index}): firmware {a}, "
                         f"model {b}")
    return lines


def status_differences(result: SessionResult) -> list[str]:
    """Every STATUS page received for a step against the model's prediction, field for field
    (``result.expected``, lockstep); one line per page that differs, naming the fields.
    Fields the model does not know (None: no controller model) are not compared."""
    received: dict[int, list[dict]] = {}
    for entry in result.status_history:
        received.setdefault(entry["step"], []).append(entry)
    pages = result.protocol.status_frame.pages
    lines = []
    for plant_step, expected in enumerate(result.expected):
        if expected is None:
            continue
        got = received.pop(expected.step & 0xFFFF, [])
        want_pages = [page for page, _ in expected.status]
        if [g["page"] for g in got] != want_pages:
            lines.append(f"step {plant_step}: STATUS pages {[g['page'] for g in got]} "
                         f"received, the model predicts {want_pages}")
            continue
        for (page, fields), entry in zip(expected.status, got, strict=True):
            differ = [f.name for f in pages[page].fields
                      if fields.get(f.name) is not None and entry[f.name] != fields[f.name]]
            if differ:
                lines.append(f"step {plant_step}: STATUS page {pages[page].name}: " + ", ".join(
                    f"{name} firmware {entry[name]}, model {fields[name]}" for name in differ))
    return lines


# ---------------------------------------------------------------------------------------------
# The result of a run


@dataclass
class SessionResult:
    """Everything a run measured; :meth:`summary` is the JSON-ready part."""

    mode: str
    channel: str
    steps_planned: int
    protocol: Protocol
    out_dir: Path
    steps_done: int = 0
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    torque_words: np.ndarray | None = None  # steps_done x n, the words applied
    answered: np.ndarray | None = None      # steps_done, bool: the firmware answered the step
    input_words: dict[str, np.ndarray] = field(default_factory=dict)  # q, delta, p words sent
    frames_sent: Counter = field(default_factory=Counter)      # by kind
    frames_received: Counter = field(default_factory=Counter)  # by kind
    plant_rejected: Counter = field(default_factory=Counter)   # by Reject name
    model: FirmwareModel | None = None  # the firmware's expected state at the end
    expected: list[ExpectedAnswer | None] = field(default_factory=list)  # per step sent
    unexpected_answers: int = 0  # torque sets for another step than the one waited for
    #: the start-up (and end) exchanges: per HELLO, the IDENTITY page and the state words
    hellos: list[dict] = field(default_factory=list)
    #: every word the firmware exposed that differs from the model's: state words (named),
    #: status fields (named, with their page and step); empty when all agree
    word_mismatches: list[str] = field(default_factory=list)
    status: dict[str, int] = field(default_factory=dict)  # latest value of every status field
    status_history: list[dict] = field(default_factory=list)
    latency_s: np.ndarray | None = None    # per step: first input sent -> last torque received
    lateness_s: np.ndarray | None = None   # real time: send instant minus its schedule
    deadline_misses: int = 0
    schedule_slips: int = 0  # real time: the plant fell a whole period behind; re-anchored
    elapsed_s: float = 0.0
    io_calls: int = 0  # system calls of the plant side's frame I/O (hil.link.FrameLink)
    error: str | None = None
    error_kind: str | None = None  # "diverged", "firmware-silent", "interrupted", "error"
    firmware: dict = field(default_factory=dict)
    logs: tuple[Path, ...] = ()

    @property
    def steps_per_s(self) -> float:
        return self.steps_done / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def firmware_rejected(self) -> dict[str, int]:
        """The firmware's rejection counters from its last status pages (REJ_*)."""
        return {reason.name: self.status[f"rej_{reason.name.lower()}"] for reason in Reject
                if f"rej_{reason.name.lower()}" in self.status}

    def latency_figures(self) -> dict[str, float] | None:
        return _figures(self.latency_s)

    def io_calls_per_step(self) -> dict[str, float | None]:
        """System calls per step for frame I/O: the plant side's and the firmware's (from
        its STOPPED line; None when it did not stop cleanly)."""
        steps = max(self.steps_done, 1)
        firmware = self.firmware.get("stopped", {}).get("io_calls")
        return {"plant": round(self.io_calls / steps, 2),
                "firmware": round(int(firmware) / steps, 2) if firmware is not None else None}

    def lateness_figures(self) -> dict[str, float] | None:
        return _figures(self.lateness_s)

    def summary(self) -> dict:
        load = bus_load(self.protocol)
        fault = self.status.get("fault")
        summary = {
            "mode": self.mode, "channel": self.channel,
            "steps": self.steps_done, "steps_planned": self.steps_planned,
            "steps_answered": int(self.answered.sum()) if self.answered is not None else 0,
            "elapsed_s": round(self.elapsed_s, 3),
            "steps_per_s": round(self.steps_per_s, 1),
            "frames_sent": {"total": sum(self.frames_sent.values()), **self.frames_sent},
            "frames_received": {"total": sum(self.frames_received.values()),
                                **self.frames_received},
            "rejected_frames": {
                "firmware": self.firmware_rejected(),
                "firmware_expected": ({r.name: c for r, c in self.model.rx.rejected.items()}
                                      if self.model is not None else None),
                "plant": {reason.name: self.plant_rejected.get(reason.name, 0)
                          for reason in Reject},
            },
            "steps_dropped": {"firmware": self.status.get("steps_dropped"),
                              "firmware_expected": (self.model.rx.steps_dropped
                                                    if self.model is not None else None)},
            "unexpected_answers": self.unexpected_answers,
            "start_up_exchanges": [{"when": h["when"],
                                    "config_digest": f"0x{h['identity']['config_digest']:08X}",
                                    "constants_digest": (
                                        f"0x{h['constants']['constants_digest']:08X}"
                                        if h.get("constants") else None),
                                    "state_words": len(h["words"]),
                                    "words_not_compared": h.get("words_not_compared")}
                                   for h in self.hellos],
            "word_mismatches": self.word_mismatches,
            "firmware_status": {**self.status,
                                "fault_name": Fault(fault).name if fault is not None else None},
            "bus_load": {"description": load.describe(), "worst_fraction": round(load.worst, 4),
                         "average_fraction": round(load.average, 4),
                         "bits_per_frame": load.frame_bits, "worst_bits": load.worst_bits,
                         "bitrate": load.bitrate, "period_s": load.period_s,
                         "exchange_frames": load.exchange_frames,
                         "exchange_bits": load.exchange_bits},
            "latency_s": self.latency_figures(),
            "io_calls_per_step": self.io_calls_per_step(),
            "deadline_misses": self.deadline_misses if self.mode == "realtime" else None,
            "schedule_slips": self.schedule_slips if self.mode == "realtime" else None,
            "error": self.error, "error_kind": self.error_kind,
            "firmware": self.firmware,
            "logs": [p.name for p in self.logs],
        }
        if self.mode == "realtime":
            summary["send_jitter_s"] = self.lateness_figures()
        return summary


def _figures(values: np.ndarray | None) -> dict[str, float] | None:
    if values is None:
        return None
    data = np.asarray(values, dtype=float)
    data = data[np.isfinite(data)]
    if not data.size:
        return None
    return {"min": float(data.min()), "median": float(np.median(data)),
            "p99": float(np.percentile(data, 99)), "max": float(data.max()),
            "mean": float(data.mean()), "count": int(data.size)}


# ---------------------------------------------------------------------------------------------
# The exchange


class _Exchange:
    """The bus side of one run: sending, receiving, decoding, counting, logging."""

    def __init__(self, bus: can.BusABC, log: FrameLog, protocol: Protocol, channel: str,
                 result: SessionResult, model: FirmwareModel):
        self.link = open_link(bus, channel)
        self.log = log
        self.protocol = protocol
        self.channel = channel
        self.result = result
        self.model = model  # what the firmware will do with what we send
        self.names: list[str] = []  # state word names (WireFormat.word_names)
        self.torque_rx = Assembler(protocol, protocol.torque_frames)
        self.status_alive = AliveTracker()
        self.kind_of = {f.can_id: f.kind for f in protocol.all_frames}
        self.torque_ids = {f.can_id for f in protocol.torque_frames}
        self.answer: tuple[int, tuple[int, ...], float] | None = None  # step, words, timestamp
        self.status_for_step = 0  # STATUS frames received carrying the step awaited
        self.awaited_step: int | None = None
        self.plant_step = 0
        self.dump_alive = AliveTracker()
        self.dump: dict[int, int] = {}          # word index -> word, since the last HELLO
        self.identity: dict | None = None       # the IDENTITY page answering the last HELLO
        self.constants: dict | None = None      # the CONSTANTS page answering it
        self.in_hello = False

    def message(self, can_id: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=can_id, data=data, is_extended_id=False,
                           channel=self.channel)

    def send(self, messages: Sequence[can.Message],
             step: int) -> tuple[float, ExpectedAnswer | None]:
        """Sends the frames in order; returns the wall time of the first and the firmware's
        answer to them as the model predicts it (None: they complete no step)."""
        self.awaited_step, self.status_for_step = step & 0xFFFF, 0
        first = time.time()  # one clock read for the batch: under UML each costs ~40 us
        for message in messages:
            message.timestamp = first
            message.channel = self.channel
        self.link.send(messages)
        self.log.sent_all(messages)
        expected = None
        for message in messages:
            self.result.frames_sent[self.kind_of.get(message.arbitration_id, "other")] += 1
            expected = self.model.receive(message) or expected
        return first, expected

    def receive(self, timeout: float, *, precise: bool = False) -> int:
        """Handles every frame queued, waiting up to ``timeout`` for the first; how many.
        ``precise``: the wait paces a schedule (see :meth:`FrameLink.receive`)."""
        messages = self.link.receive(timeout, precise=precise)
        if messages:
            self.log.received_all(messages)
        for message in messages:
            self.handle(message)
        return len(messages)

    def handle(self, message: can.Message) -> None:
        """One received frame (already in the log): counted, decoded, acted on."""
        can_id = message.arbitration_id
        kind = self.kind_of.get(can_id, "other") if in_id_block(message) else "other"
        self.result.frames_received[kind] += 1
        data = bytes(message.data[: message.dlc])
        if can_id in self.torque_ids and kind == "torque":
            done = self.torque_rx.feed(can_id, data)
            if self.torque_rx.last_error is not None:
                self.result.plant_rejected[self.torque_rx.last_error.reason.name] += 1
            if done is not None:
                self.answer = (done.step, done.values, message.timestamp)
            return
        if kind == "dump" and can_id == ID_DUMP:
            try:
                decoded = self.protocol.decode(can_id, data)
                self.dump_alive.check(can_id, decoded.alive)
            except ProtocolError as error:
                self.result.plant_rejected[error.reason.name] += 1
                return
            self.dump[decoded.fields["word_index"]] = decoded.value
            return
        if kind == "status" and can_id == ID_STATUS:
            try:
                decoded = self.protocol.decode(can_id, data)
                self.status_alive.check(can_id, decoded.alive)
            except ProtocolError as error:
                self.result.plant_rejected[error.reason.name] += 1
                return
            fields = {k: v for k, v in decoded.fields.items() if k not in ("crc", "alive")}
            if self.in_hello and self.identity is None and fields["page"] == IDENTITY_PAGE:
                self.identity = fields  # the answer to our HELLO (not a periodic page)
                return
            if self.in_hello and self.identity is not None and self.constants is None \
                    and fields["page"] == CONSTANTS_PAGE:
                self.constants = fields  # sent right after IDENTITY in that answer
                return
            self.result.status.update({k: v for k, v in fields.items()
                                       if k not in ("page", "step")})
            self.result.status_history.append({"plant_step": self.plant_step, **fields})
            if decoded.step == self.awaited_step:
                self.status_for_step += 1
            return
        # another node's frame inside our block (our own frames never come back)
        self.result.plant_rejected[Reject.UNKNOWN_ID.name] += 1

    def hello(self, timeout_s: float, words: int, when: str,
              not_compared: str | None = None) -> dict:
        """The start-up exchange (also after a firmware restart, and at the end): sends HELLO
        with the plant's digest, then receives STATUS page IDENTITY and ``words`` DUMP frames
        (the firmware's state words); the plant's receivers of those start afresh.  Raises
        :class:`MismatchedPeer` when the firmware's digest is not the plant's; records the
        exchange in ``result.hellos`` and any state word that differs from the model's
        (``not_compared``: why the words are not compared, recorded instead)."""
        self.status_alive = AliveTracker()
        self.torque_rx.alive = AliveTracker()
        self.dump_alive = AliveTracker()
        self.dump, self.identity, self.constants, self.in_hello = {}, None, None, True
        self.awaited_step = None
        message = self.message(ID_HELLO, self.protocol.encode_hello())
        message.timestamp = time.time()
        self.link.send([message])
        self.log.sent(message)
        self.result.frames_sent["hello"] += 1
        self.model.receive(message)
        give_up = time.monotonic() + timeout_s
        try:
            while self.identity is None or len(self.dump) < words or (
                    self.protocol.constants_digest and self.constants is None):
                remaining = give_up - time.monotonic()
                if remaining <= 0:
                    got = "no IDENTITY page" if self.identity is None else (
                        f"{len(self.dump)} of {words} DUMP frames" if len(self.dump) < words
                        else "no CONSTANTS page")
                    raise HilError(f"{when}: {got} from the firmware within {timeout_s:g} s "
                                   f"of the HELLO (a firmware without the start-up exchange, "
                                   f"or none on {self.channel}); every frame is in "
                                   f"{self.log.text_path}")
                self.receive(remaining)
        finally:
            self.in_hello = False
        try:  # the other arm, plan or protocol? (then the words mean nothing here)
            check_config_digest(self.protocol, self.identity)
        except PeerMismatch as error:
            raise MismatchedPeer(f"{when}: {error}") from None
        dump = [self.dump[i] for i in sorted(self.dump)]
        self.result.hellos.append({"when": when, "identity": self.identity,
                                   "constants": self.constants, "words": dump,
                                   "words_not_compared": not_compared})
        reply = self.model.hello_replies[-1] if self.model.hello_replies else None
        differ = []
        if reply is not None and reply.words is not None and not_compared is None:
            differ = word_differences(dump, reply.words, self.names, when)
            self.result.word_mismatches += differ
        try:  # the same description: are the binary's constants its constants?
            check_peer_digest(self.protocol, self.identity, constants=self.constants)
        except PeerMismatch as error:
            words_too = f"; {'; '.join(differ[:3])}" if differ else ""
            raise MismatchedPeer(f"{when}: {error}{words_too}") from None
        return self.identity

    def drain(self, seconds: float) -> None:
        """Reads whatever arrives within ``seconds`` (trailing status frames)."""
        give_up = time.perf_counter() + seconds
        while True:
            remaining = give_up - time.perf_counter()
            if remaining <= 0 or not self.receive(remaining, precise=True):
                return


def run_session(
    source: StepSource,
    wire: WireFormat,
    firmware_executable: Path,
    out_dir: Path,
    *,
    mode: str = "lockstep",
    channel: str = "vcan0",
    step_timeout_s: float = STEP_TIMEOUT_S,
    recover_after: int = DEFAULT_RECOVER_AFTER,
    binary_log: str = "blf",
    log_stem: str = "frames",
    tamper: Tamper | None = None,
    progress: Callable[[int], None] | None = None,
    stop_requested: Callable[[], bool] | None = None,
    on_firmware: Callable[[FirmwareProcess], None] | None = None,
    model: FirmwareModel | None = None,
    batch: bool = True,
    node: Callable[..., FirmwareProcess] = FirmwareProcess,
    interface: str = "socketcan",
    bitrate: int | None = None,
    first_step_timeout_s: float | None = None,
) -> SessionResult:
    """One HIL run on ``channel`` (which must exist here); never raises for a failed run.

    The returned result has ``error`` and ``error_kind`` set when the run stopped early:
    ``"diverged"``, ``"firmware-silent"`` (:class:`FirmwareSilent`), ``"interrupted"``
    (Ctrl-C, SIGTERM or ``stop_requested()``), ``"error"`` (anything else, e.g. the firmware
    did not start).  ``on_firmware`` is called with the started firmware (tests use it to stop
    or kill it).  ``model`` replaces the default :class:`FirmwareModel` (e.g. one
    ``with_controller``, whose predicted torques then land in ``result.expected``).  ``batch``:
    in lockstep, both processes under SCHED_BATCH (:func:`hil.firmware.batch_scheduling`).
    ``node``: what runs the firmware (default the host process; ``hil.board.nodes``: the
    emulated board, or an external node); ``interface`` and ``bitrate``: the python-can bus;
    ``first_step_timeout_s``: the wait for step 0's answer (a node started elsewhere).
    The logs are complete and closed in every case.
    """
    if mode not in MODES:
        raise ValueError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    protocol = wire.protocol
    n, m = protocol.n, protocol.m
    steps = source.steps
    result = SessionResult(mode, channel, steps, protocol, out_dir)
    words = np.zeros((steps, n), dtype=np.int64)
    answered = np.zeros(steps, dtype=bool)
    sent = {"q": np.zeros((steps, n), np.int64), "delta": np.zeros((steps, m), np.int64),
            "p": np.zeros((steps, n), np.int64)}
    latency = np.full(steps, np.nan)
    lateness = np.full(steps, np.nan) if mode == "realtime" else None
    lockstep = mode == "lockstep"
    firmware = node(Path(firmware_executable), channel, out_dir, lockstep=lockstep,
                    period_us=int(round(PERIOD_S * 1e6)), recover_after=recover_after,
                    batch=lockstep and batch)
    bus_options = {"bitrate": bitrate} if bitrate else {}
    held = [0] * n
    source.warm_up()
    _warm_up_frames(protocol, source.inputs(0) if isinstance(source, RecordedInputs) else None)
    started = time.perf_counter()
    done_steps = 0
    gc_was_enabled = gc.isenabled()
    try:
        with SignalGuard() as guard, batch_scheduling(lockstep and batch), \
                FrameLog(out_dir, log_stem, binary_log, channel, guard) as log:
            result.logs = log.paths
            try:
                with firmware, can.Bus(interface=interface, channel=channel,
                                       can_filters=CAN_FILTERS, receive_own_messages=False,
                                       ignore_rx_error_frames=True, **bus_options) as bus:
                    if on_firmware is not None:
                        on_firmware(firmware)
                    model = model or FirmwareModel(protocol, recover_after)
                    exchange = _Exchange(bus, log, protocol, channel, result, model)
                    exchange.names = wire.word_names()
                    state_words = len(exchange.names)
                    exchange.hello(max(step_timeout_s, HELLO_TIMEOUT_S), state_words,
                                   "start-up")
                    restarts = len(firmware.previous)
                    gc.disable()
                    started = time.perf_counter()
                    schedule = started + 0.01
                    for i in range(steps):
                        exchange.plant_step = i
                        if i % STOP_POLL_STEPS == 0:
                            log.flush()  # a hard kill loses at most the last few steps
                            if stop_requested is not None and stop_requested():
                                raise Interrupted(signal.SIGINT)
                        inputs = source.inputs(i)
                        sent["q"][i], sent["delta"][i], sent["p"][i] = (
                            inputs.q, inputs.delta, inputs.p)
                        messages = [exchange.message(cid, data) for cid, data in
                                    protocol.encode_inputs(inputs.q, inputs.delta, inputs.p,
                                                           step=i, alive=i & 0x0F)]
                        if tamper is not None:
                            messages = tamper(i, messages)
                        if len(firmware.previous) != restarts and firmware.process is not None:
                            restarts = len(firmware.previous)  # a new firmware process
                            exchange.hello(max(step_timeout_s, HELLO_TIMEOUT_S), state_words,
                                           f"restart before step {i}")
                        if mode == "realtime":
                            target = schedule + i * PERIOD_S
                            if time.perf_counter() > target + PERIOD_S:  # a period behind
                                schedule = time.perf_counter() - i * PERIOD_S
                                target = schedule + i * PERIOD_S
                                result.schedule_slips += 1
                            _wait_until(exchange, target)
                            lateness[i] = time.perf_counter() - target
                        exchange.answer = None
                        first_sent, expected = exchange.send(messages, i)
                        result.expected.append(expected)
                        if expected is not None:
                            status_due = len(expected.status) if mode == "lockstep" else 0
                            exchange.awaited_step = expected.step  # the answer's step field
                            answer = _await_answer(
                                exchange, expected.step, status_due,
                                first_step_timeout_s if i == 0 and first_step_timeout_s
                                else step_timeout_s, firmware, first_sent)
                            held = list(answer[1])
                            answered[i] = True
                            latency[i] = answer[2] - first_sent
                            if mode == "realtime" and \
                                    time.perf_counter() > schedule + (i + 1) * PERIOD_S:
                                result.deadline_misses += 1
                        words[i] = held
                        done_steps = i + 1
                        problem = source.apply(i, held)
                        if mode == "realtime" and i == 0:  # step 0 synchronises both sides:
                            schedule = time.perf_counter() - PERIOD_S  # the clock starts now
                        if progress is not None:
                            progress(i)
                        if problem is not None:
                            result.error, result.error_kind = problem, "diverged"
                            break
                    # trailing frames; on the wall clock less than a period, or the firmware
                    # would already count the end of the run as missing periods
                    exchange.drain(DRAIN_S if mode == "lockstep" else 0.4 * PERIOD_S)
                    if result.error is None and firmware.alive():
                        # the end exchange in both modes; on the wall clock the firmware's
                        # own clock may have put it into SAFE_STATE where the model (which
                        # counts skipped step indices only) did not: its words are then
                        # recorded but compared only if every answer was the model's
                        exchange.hello(max(step_timeout_s, HELLO_TIMEOUT_S), state_words,
                                       f"end (after step {done_steps - 1})",
                                       None if lockstep else _left_the_model(
                                           result.expected, words[:done_steps],
                                           answered[:done_steps]))
                    result.word_mismatches += status_differences(result) \
                        if mode == "lockstep" else []
                    result.elapsed_s = time.perf_counter() - started
                    result.model = exchange.model
                    result.io_calls = exchange.link.system_calls
            except FirmwareSilent as error:
                result.error, result.error_kind = str(error), "firmware-silent"
            except MismatchedPeer as error:
                result.error, result.error_kind = str(error), "mismatched-peer"
            except Interrupted as error:
                result.error, result.error_kind = str(error), "interrupted"
            except (OSError, can.CanError, HilError, FirmwareError) as error:
                result.error, result.error_kind = f"{type(error).__name__}: {error}", "error"
            finally:
                if gc_was_enabled:
                    gc.enable()
                if not result.elapsed_s:
                    result.elapsed_s = time.perf_counter() - started
    except Interrupted as error:  # arrived while closing: the logs are closed regardless
        result.error, result.error_kind = str(error), "interrupted"
    result.steps_done = done_steps
    result.firmware = firmware.describe()
    result.torque_words = words[:done_steps]
    result.answered = answered[:done_steps]
    result.input_words = {k: v[:done_steps] for k, v in sent.items()}
    result.latency_s = latency[:done_steps]
    result.lateness_s = lateness[:done_steps] if lateness is not None else None
    result.arrays = source.arrays()
    if result.arrays:
        result.arrays["torque_words"] = result.torque_words[: len(result.arrays["t"])]
    return result


def _left_the_model(expected: Sequence[ExpectedAnswer | None], torque_words: np.ndarray,
                    answered: np.ndarray) -> str | None:
    """None when every answered step's torque is the one the model predicted (so the
    firmware's state must be the model's); else why its words cannot be compared."""
    for i, answer in enumerate(expected[: len(torque_words)]):
        if answer is None or not answered[i]:
            continue
        if answer.torque is None:
            return "no controller model to compare with"
        if tuple(int(w) for w in torque_words[i]) != tuple(answer.torque):
            return (f"the firmware's answer to step {i} was not the model's (its wall clock "
                    f"counted periods the plant did not: a stall or a late tick)")
    return None


def _warm_up_frames(protocol: Protocol, inputs: StepInputs | None) -> None:
    """Encodes, wraps and decodes one step's frames once, before the clock starts."""
    n, m = protocol.n, protocol.m
    inputs = inputs or StepInputs([0] * n, [0] * m, [0] * n)
    model = FirmwareModel(protocol)
    model.receive(can.Message(arbitration_id=ID_HELLO, data=protocol.encode_hello(),
                              is_extended_id=False))
    for cid, data in protocol.encode_inputs(inputs.q, inputs.delta, inputs.p, step=0, alive=0):
        model.receive(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
    torque_rx = Assembler(protocol, protocol.torque_frames)
    for cid, data in protocol.encode_torque([0] * n, step=0, alive=0):
        torque_rx.feed(cid, data)


def _wait_until(exchange: _Exchange, target: float) -> None:
    """Real time: reads frames until shortly before ``target``, then spins to it."""
    while True:
        remaining = target - time.perf_counter()
        if remaining <= SPIN_S:
            break
        exchange.receive(remaining - SPIN_S, precise=True)
    while time.perf_counter() < target:
        pass


def _await_answer(exchange: _Exchange, step: int, status_due: int, timeout_s: float,
                  firmware: FirmwareProcess, sent_at: float) -> tuple[int, tuple[int, ...], float]:
    """Receives until the torque set of ``step`` and ``status_due`` STATUS frames are in,
    giving up ``timeout_s`` after ``sent_at`` (``time.time()`` when the inputs went out: the
    clock is read again only when a wake-up did not complete the answer)."""
    wanted = step & 0xFFFF
    give_up = sent_at + timeout_s
    remaining = None
    answer = None
    while True:
        if exchange.answer is not None:
            if exchange.answer[0] == wanted:
                answer = exchange.answer
            else:
                exchange.result.unexpected_answers += 1
            exchange.answer = None
        if answer is not None and exchange.status_for_step >= status_due:
            break
        remaining = timeout_s if remaining is None else give_up - time.time()
        if remaining <= 0:
            raise _silence(exchange, step, answer is None, timeout_s, firmware)
        exchange.receive(remaining)
    return answer


def _silence(exchange: _Exchange, step: int, torque_missing: bool, timeout_s: float,
             firmware: FirmwareProcess) -> FirmwareSilent:
    if torque_missing:
        have = exchange.torque_rx.arrived if exchange.torque_rx.step == step & 0xFFFF else 0
        missing = [f.name for i, f in enumerate(exchange.torque_rx.frames) if not have >> i & 1]
        what = f"no {', '.join(missing)}"
    else:
        what = "the torques but not every STATUS page due"
    if getattr(firmware, "ready", {}).get("node") == "external":
        state = "the node is external (nothing the tester started)"
    elif firmware.process is not None and firmware.process.poll() is not None:
        state = (f"the firmware ended with status {firmware.process.returncode}"
                 f" ({firmware.stderr_tail() or 'no output'})")
    else:
        state = "the firmware process is still running"
    last = exchange.torque_rx.last_done
    return FirmwareSilent(
        f"step {step}: {what} from the firmware within {timeout_s:g} s of sending its "
        f"inputs (last answered step {last if last is not None else 'none'}); {state}; "
        f"every frame is in {exchange.log.text_path}", step)


# ---------------------------------------------------------------------------------------------
# Comparison with the in-process fixed-point closed loop


def fixed_point_reference(scenario: Scenario, plan, steps: int | None = None):
    """The in-process closed loop of the plan's integer program: (record, io)."""
    from dataclasses import replace

    from .firmware_program import reference_controller

    if steps is not None:
        scenario = Scenario(scenario.arm, replace(scenario.options,
                                                  duration=(steps - 1) * scenario.options.period))
    controller = reference_controller(scenario, plan)
    record = scenario.run(controller)
    return record, controller.io


def compare_torque_words(hil_words: np.ndarray, fixed_words: np.ndarray,
                         torque: QFormat | None = None) -> dict:
    """``torque_identical_to_fixed_point`` and the first mismatch (step, joint, both words)."""
    hil_words = np.asarray(hil_words, dtype=np.int64)
    fixed_words = np.asarray(fixed_words, dtype=np.int64)
    common = min(len(hil_words), len(fixed_words))
    mismatch = None
    if common:
        differ = np.argwhere(hil_words[:common] != fixed_words[:common])
        if differ.size:
            step, joint = (int(v) for v in differ[0])
            mismatch = {"step": step, "joint": joint, "hil_word": int(hil_words[step, joint]),
                        "fixed_point_word": int(fixed_words[step, joint])}
            if torque is not None:
                mismatch["hil_nm"] = torque.to_float(mismatch["hil_word"])
                mismatch["fixed_point_nm"] = torque.to_float(mismatch["fixed_point_word"])
            mismatch["steps_differing"] = int(np.any(
                hil_words[:common] != fixed_words[:common], axis=1).sum())
    if mismatch is None and len(hil_words) != len(fixed_words):
        mismatch = {"step": common, "reason": f"HIL has {len(hil_words)} steps, fixed point "
                                              f"{len(fixed_words)}"}
    return {"torque_identical_to_fixed_point": mismatch is None and common > 0,
            "steps_compared": common, "first_mismatch": mismatch}


# ---------------------------------------------------------------------------------------------
# Benchmark


def bench_hil(firmware_folder: Path, out_dir: Path, *, channel: str = "vcan0",
              steps: int | None = None, realtime_steps: int = 400,
              scenario: Scenario | None = None, plan=None,
              echo: Callable[[str], None] = print) -> dict:
    """Lockstep steps per second over the bus and real-time latency; prints and returns them.

    Needs ``channel`` here (run it inside the UML guest where the kernel has no CAN:
    ``hil.cli.hil.bench`` does).  After a throwaway run of ``WARM_UP_STEPS``, three runs
    against the firmware in ``firmware_folder``:
    (1) the 1,201 recorded inputs of the fixed-point closed loop replayed in lockstep (the bus,
    the firmware and the tester's framing, decoding and logging; goal >= 1,000 steps/s);
    (2) the lockstep closed loop with the Python plant; (3) ``realtime_steps`` of the real-time
    mode (latency, send jitter, deadline misses).  ``steps`` shortens (1) and (2).  Figures are
    never asserted.
    """
    from reference.fixed.plan import ScalingPlan

    wire = WireFormat.of_firmware(firmware_folder)
    scenario = scenario or Scenario.load()
    plan = plan or ScalingPlan.load(Path(firmware_folder) / "plan.json")
    executable = Path(firmware_folder) / "build" / "firmware"
    _, io = fixed_point_reference(scenario, plan, steps)
    arrays = io.arrays()
    figures: dict = {}
    # a short throwaway run first: the first processes started in a fresh guest are slower
    _bench_check(run_session(RecordedInputs(arrays["q_sensor"][:WARM_UP_STEPS],
                                            arrays["delta_sensor"][:WARM_UP_STEPS],
                                            arrays["setpoint"][:WARM_UP_STEPS]),
                             wire, executable, Path(out_dir) / "warm-up", channel=channel))
    replay = run_session(RecordedInputs(arrays["q_sensor"], arrays["delta_sensor"],
                                        arrays["setpoint"]),
                         wire, executable, Path(out_dir) / "exchange", channel=channel)
    _bench_check(replay)
    same = compare_torque_words(replay.torque_words, arrays["torque"])
    figures["exchange"] = {"steps": replay.steps_done, "seconds": replay.elapsed_s,
                           "steps_per_s": replay.steps_per_s,
                           "latency_s": replay.latency_figures(),
                           "io_calls_per_step": replay.io_calls_per_step(),
                           "identical": same["torque_identical_to_fixed_point"]}
    echo(f"lockstep exchange over {channel} (recorded inputs, no plant): {replay.steps_done} "
         f"steps in {replay.elapsed_s:.3f} s = {replay.steps_per_s:,.0f} steps/s "
         f"(goal >= 1,000); round trip median "
         f"{1e6 * figures['exchange']['latency_s']['median']:.0f} us; system calls per step "
         f"{_io_calls(replay)}; torques identical: {figures['exchange']['identical']}")
    closed = run_session(ClosedLoopPlant(scenario, wire, steps), wire, executable,
                         Path(out_dir) / "closed-loop", channel=channel)
    _bench_check(closed)
    plant_share = _plant_seconds(scenario, wire, closed.torque_words)
    figures["closed_loop"] = {"steps": closed.steps_done, "seconds": closed.elapsed_s,
                              "steps_per_s": closed.steps_per_s,
                              "plant_seconds": plant_share,
                              "io_calls_per_step": closed.io_calls_per_step()}
    echo(f"lockstep closed loop with the Python plant: {closed.steps_done} steps in "
         f"{closed.elapsed_s:.3f} s = {closed.steps_per_s:,.0f} steps/s "
         f"(the plant alone: {plant_share:.3f} s, {closed.steps_done / plant_share:,.0f} "
         f"steps/s)")
    realtime = run_session(ClosedLoopPlant(scenario, wire, steps=realtime_steps), wire,
                           executable, Path(out_dir) / "realtime", mode="realtime",
                           channel=channel)
    if realtime.error_kind not in (None, "diverged"):
        _bench_check(realtime)
    lat, jit = realtime.latency_figures(), realtime.lateness_figures()
    stopped = realtime.firmware.get("stopped", {})
    figures["realtime"] = {"steps": realtime.steps_done, "latency_s": lat,
                           "send_jitter_s": jit, "deadline_misses": realtime.deadline_misses,
                           "schedule_slips": realtime.schedule_slips,
                           "safe_entries": int(stopped.get("safe_entries", 0)),
                           "firmware_overruns": int(stopped.get("overruns", 0)),
                           "outcome": realtime.error or "ran to the end"}
    echo(f"real time, T = {1e3 * PERIOD_S:g} ms, {realtime.steps_done} of {realtime_steps} "
         f"steps: latency min/median/p99/max {_us(lat)} us; send jitter {_us(jit)} us; "
         f"deadline misses {realtime.deadline_misses}, plant slips "
         f"{realtime.schedule_slips}, firmware overruns {stopped.get('overruns', '-')}, "
         f"safe-state entries {stopped.get('safe_entries', '-')}; "
         f"{figures['realtime']['outcome']}")
    return figures


def _io_calls(result: SessionResult) -> str:
    calls = result.io_calls_per_step()
    return f"{calls['plant']:g} (plant side), {calls['firmware']} (firmware)"


def _us(figures: dict | None) -> str:
    if not figures:
        return "-"
    return "/".join(f"{1e6 * figures[k]:.0f}" for k in ("min", "median", "p99", "max"))


def _bench_check(result: SessionResult) -> None:
    if result.error is not None:
        raise HilError(f"benchmark run in {result.out_dir} failed: {result.error}")


def _plant_seconds(scenario: Scenario, wire: WireFormat, torque_words: np.ndarray) -> float:
    """The plant's own time for the same torque sequence, without the bus."""
    plant = ClosedLoopPlant(scenario, wire, steps=len(torque_words))
    started = time.perf_counter()
    for i, row in enumerate(torque_words):
        plant.inputs(i)
        plant.apply(i, row)
    return time.perf_counter() - started


def fault_name(value: int | None) -> str | None:
    return Fault(value).name if value is not None else None
