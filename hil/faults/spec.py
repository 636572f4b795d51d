"""The fault description: ``FaultSpec`` (kind, rate or steps, window, frames, parameters,
seed) and the kinds' parameters (``FAULT_KINDS``), validated by ``parse_fault`` (errors name
the field)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace

from can.interfaces.socketcan.constants import MAX_11_BIT_ID

from reference.errors import BadInputError

from ..session import ID_BLOCK, ID_BLOCK_MASK
from ..values import check_integer, check_number

OUTCOMES = ("ride-through", "hold", "safe-state", "recover", "down", "silent")
#: the identifier block both sides accept (data frames, 11-bit identifiers): 0x100..0x13F
BLOCK = range(ID_BLOCK, ID_BLOCK + (MAX_11_BIT_ID & ~ID_BLOCK_MASK) + 1)
DEFAULT_START = 10   # steps before the first fault may hit (both sides synchronised)
DEFAULT_TAIL = 30    # steps after the last: the recovery and every status page refreshed
FLOOD_RETRIES = 200
SAFE_LINE = "SAFE_STATE after"
RECOVER_LINE = "recovered after"


class FaultError(BadInputError):
    """A fault description that cannot be used; the message names the field."""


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
    return check_number(value, where, FaultError)


def _integer(value, where: str, minimum: int) -> int:
    return check_integer(value, where, minimum, FaultError)
