"""``Injector``: applies a fault through the session's hooks (``tamper`` for the frames of each
step, ``on_firmware`` for the firmware process) and ``ThirdNode``, the third node on the bus
that floods it."""

from __future__ import annotations

import math
import time
import zlib
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import can
import numpy as np
from can.interfaces.socketcan.constants import MAX_11_BIT_ID, MAX_29_BIT_ID

from codegen.protocol import (
    TURN,
    Protocol,
    e2e_crc,
)

from ..firmware import FirmwareProcess
from ..session import in_id_block
from .model import FaultModel
from .spec import BLOCK, DEFAULT_TAIL, FLOOD_RETRIES, FaultError, FaultSpec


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
                 third_node: Callable[[can.Message], bool] | None = None,
                 third_node_burst: Callable[[list[can.Message]], list[bool]] | None = None):
        self.spec = spec
        self.protocol = protocol
        self.steps = steps
        self.model = model
        self.third_node = third_node
        #: sends a whole burst in order, per frame whether it went out (ThirdNode.send_burst:
        #: a few system calls instead of a few per frame); preferred to ``third_node``
        self.third_node_burst = third_node_burst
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
        self._hooked = False  # tamper has run (untampered then counts nothing)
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
        self._hooked = True
        if self.model is not None:
            self.model.plant_step = step
        self.encoded += len(frames)
        if self.spec is not None:
            if self.spec.kind == "stale":  # what was sent at each step, for the replays
                self._history.append({m.arbitration_id: m for m in frames})
                if len(self._history) > self.spec.params["age"] + 1:
                    self._history.popleft()
            frames = self.KINDS[self.spec.kind](self, step, list(frames))
        self.returned += len(frames)
        return frames

    @property
    def hook(self) -> Callable[[int, list[can.Message]], list[can.Message]] | None:
        """What the session takes as ``tamper``: :meth:`tamper`, or None when nothing is
        injected (``spec`` None: the session then sends the encoded frames as records, its
        fast path, and :meth:`untampered` counts them)."""
        return self.tamper if self.spec is not None else None

    def untampered(self, steps_sent: int) -> None:
        """After a session run without :attr:`hook`: the input frames of the ``steps_sent``
        steps whose frames went out counted as :meth:`tamper` counts them (every one sent
        as encoded); nothing once :meth:`tamper` has run."""
        if self.spec is None and not self._hooked:
            frames = steps_sent * len(self.protocol.input_frames)
            self.encoded += frames
            self.returned += frames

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
        burst = []
        for k in range(p["burst"]):
            if k in inside:
                m = message(int(self.rng.choice(self._unknown_ids)), self.rng.bytes(8))
            else:
                style = int(self.rng.integers(8))
                if style < 3:  # extended identifier (not MAX_29_BIT_ID: ThirdNode.NOTHING)
                    m = message(int(self.rng.integers((1 << 29) - 1)), self.rng.bytes(8),
                                extended=True)
                elif style == 3:  # remote frame, identifier inside the block
                    m = message(int(self.rng.choice(BLOCK)), b"", remote=True)
                else:  # another node's standard identifier outside the block
                    can_id = int(self.rng.integers(MAX_11_BIT_ID - len(BLOCK)))
                    m = message(can_id if can_id < BLOCK.start else can_id + len(BLOCK),
                                self.rng.bytes(8))
            if self.third_node_burst is None:  # sent as drawn
                burst.append((m, self.third_node(m) if self.third_node is not None else True))
            else:
                burst.append((m, None))
        if self.third_node_burst is not None:  # the whole burst, in order, then the same counts
            burst = list(zip([m for m, _ in burst],
                             self.third_node_burst([m for m, _ in burst]), strict=True))
        reached = 0
        for m, sent in burst:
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

    #: what each kind of :data:`~hil.faults.spec.FAULT_KINDS` does to one step's frames:
    #: ``KINDS[kind](injector, step, frames) -> frames`` (tests/test_faults.py checks that the
    #: table names every kind)
    KINDS: ClassVar[dict[str, Callable[[Injector, int, list[can.Message]],
                                               list[can.Message]]]] = {
        "drop": _drop, "delay": _delay, "duplicate": _duplicate, "reorder": _reorder,
        "corrupt_crc": _corrupt_crc, "corrupt_payload": _corrupt_payload,
        "step_index": _step_index, "stale": _stale, "flood": _flood, "restart": _restart,
        "spike": _spike, "stuck": _stuck,
    }


class ThirdNode:
    """Another node on the bus (the flood's sender): a python-can socket of its own."""

    #: it sends only; a filter nobody matches keeps its receive queue empty
    NOTHING = [{"can_id": MAX_29_BIT_ID, "can_mask": MAX_29_BIT_ID, "extended": True}]

    def __init__(self, channel: str):
        self.bus = can.Bus(interface="socketcan", channel=channel, receive_own_messages=False,
                           can_filters=self.NOTHING)
        self.link = None  # hil.link.FrameLink on the bus's socket, for send_burst

    def send_burst(self, messages: list[can.Message]) -> list[bool]:
        """Sends ``messages`` in order with a few ``sendmmsg`` calls (``hil.link``: under
        User-Mode Linux python-can's ``send`` cost about 0.9 ms a frame at load 18, a batch
        3-13 us); per frame whether it went out (a full queue waited out, up to a limit)."""
        if self.link is None:
            from ..link import FrameLink

            self.link = FrameLink(self.bus, self.bus.channel)
        return self.link.send_each(messages)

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
