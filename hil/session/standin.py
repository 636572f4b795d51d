"""The tester's own CPU per lockstep step without a bus: an in-process stand-in for the firmware
and its bus (:class:`StandIn`), for ``flexarm bench --suite tester``.

Under User-Mode Linux a step's wall time is mostly system calls and switches between guest
processes, and swings with the host's load; the tester's own CPU is what a change to the tester
can move.  :class:`StandIn` answers every frame in the same call that sends it, with the frames
the firmware would send (its receive path, safe-state rules and integer program:
:class:`~hil.session.model.FirmwareModel` ``with_controller``, encoded as ``hal/host/main.c``
sends them: the torque frames, then the STATUS pages due, each identifier with its own alive
counter), through :class:`~hil.link.FrameLink`'s own packing and unpacking of the kernel's
frame records, so the tester does all its work except the system calls.  The stand-in's own
time (its model) is measured apart and taken off (``StandIn.cpu_s``), or it replays the answers
it recorded in an earlier run (a list index; the benchmark's measured rounds do that, and
callgrind's instruction counts need it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import can

from codegen.protocol import (
    CONSTANTS_PAGE,
    ID_DUMP,
    ID_STATUS,
    IDENTITY_PAGE,
    Protocol,
)

from ..link import CAN_FRAME, FrameBuffer, pack_messages, unpack_messages
from .model import FirmwareModel


class StandIn:
    """The firmware and the bus, in this process: ``node`` and ``link`` for
    :func:`~hil.session.run.run_session`."""

    def __init__(self, protocol: Protocol, model: FirmwareModel | None,
                 channel: str = "vcan0", script: list | None = None):
        self.protocol = protocol
        self.model = model          # the firmware's side (its own, not the tester's)
        #: per send, (the records sent, the records answered): recorded with a ``model``,
        #: replayed without (the stand-in then costs a list index: instruction counts)
        self.script: list[tuple[bytes, bytes]] = [] if script is None else script
        self.replaying = model is None
        if self.replaying and script is None:
            raise ValueError("a stand-in needs a firmware model or a recorded script")
        self._played = 0
        self.channel = channel
        self.counters: dict[int, int] = {}  # the alive counter of each identifier sent
        self.queue = FrameBuffer(64)
        self.sent = FrameBuffer(64)  # what sendmmsg would hand the kernel (packed, not read)
        self.timestamp = 0.0
        self.cpu_s = 0.0            # its own CPU after the first HELLO (taken off the tester's)
        self.greeted = False        # the first HELLO answered (its time is not in the steps)
        self.system_calls = 0       # none: a FrameLink's figure, for the result
        self.previous: list[dict] = []
        self.process = None
        self.ready = {"node": "stand-in"}

    # --- the node (what run_session starts and stops) --------------------------------------

    def node(self, executable: Path, channel: str, out_dir: Path, **options) -> StandIn:
        return self

    def __enter__(self) -> StandIn:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def alive(self) -> bool:
        return True

    def describe(self) -> dict:
        return {"node": "stand-in (in-process, no bus)"}

    def stderr_tail(self) -> str:
        return ""

    # --- the link (what the exchange sends and receives through) ---------------------------

    def link(self, bus: can.BusABC, channel: str) -> StandIn:
        return self

    def send(self, messages: Sequence[can.Message]) -> None:
        """The firmware receives ``messages`` and queues its answer (its time counted apart)."""
        if len(messages) * CAN_FRAME.size > len(self.sent.records):
            self.sent = FrameBuffer(len(messages))
        pack_messages(self.sent.records, messages)  # the tester's share of a FrameLink send
        self.timestamp = messages[0].timestamp if messages else 0.0
        self._sent(bytes(self.sent.records[:len(messages) * CAN_FRAME.size]), messages)

    def send_records(self, records: bytes, count: int) -> None:
        """:meth:`send` of ``count`` frames as ``struct can_frame`` records (FrameLink's)."""
        if count * CAN_FRAME.size > len(self.sent.records):
            self.sent = FrameBuffer(count)
        self.sent.records[:len(records)] = records  # FrameLink copies them so, then sends
        self.timestamp = time.time()  # the tester read the clock just before (not kept)
        self._sent(records, None)

    def _sent(self, records: bytes, messages: Sequence[can.Message] | None) -> None:
        if self.replaying:  # a list index and a comparison: counted in the tester's time
            if self._played >= len(self.script):
                raise RuntimeError("the stand-in's script ended: not the run it recorded")
            sent, answer = self.script[self._played]
            self._played += 1
            if sent != records:
                raise RuntimeError(f"send {self._played}: not the frames the stand-in "
                                   f"recorded")
            self.queue.put_records(answer)
            return
        if messages is None:
            messages = unpack_messages(records, len(records) // CAN_FRAME.size, self.channel,
                                       [self.timestamp] * (len(records) // CAN_FRAME.size))
        started = time.process_time()
        first = self.queue.count
        for message in messages:
            self._answer(message)
        self.script.append((records, bytes(
            self.queue.records[first * CAN_FRAME.size:self.queue.count * CAN_FRAME.size])))
        if self.greeted:
            self.cpu_s += time.process_time() - started
        self.greeted = True  # the first send is the start-up HELLO

    def receive(self, timeout: float | None, *, precise: bool = False) -> list[can.Message]:
        """Every frame queued (as :class:`~hil.link.FrameLink` builds them from the kernel's
        records); none when the stand-in has nothing to say."""
        records, count = self.queue.take_records()
        return unpack_messages(records, count, self.channel, [self.timestamp] * count)

    def receive_records(self, timeout: float | None, *,
                        precise: bool = False) -> tuple[bytes, int, list[float]]:
        """:meth:`receive` as FrameLink's records and timestamps."""
        records, count = self.queue.take_records()
        return records, count, [self.timestamp] * count

    def _queue(self, can_id: int, data: bytes) -> None:
        self.queue.put(can_id, data)

    def _alive(self, can_id: int) -> int:
        value = self.counters.get(can_id, -1) + 1 & 0x0F
        self.counters[can_id] = value
        return value

    def _answer(self, message: can.Message) -> None:
        model, protocol = self.model, self.protocol
        replies = len(model.hello_replies)
        expected = model.receive(message)
        if len(model.hello_replies) != replies:  # a HELLO: IDENTITY, CONSTANTS, DUMP
            reply = model.hello_replies[-1]
            fields = {k: (0 if v is None else v) for k, v in reply.fields.items()}
            for page in (IDENTITY_PAGE, CONSTANTS_PAGE):
                self._queue(ID_STATUS, protocol.encode_status(
                    page, fields, step=0, alive=self._alive(ID_STATUS)))
            for index, word in enumerate(reply.words or ()):
                self._queue(ID_DUMP, protocol.encode_dump(index, word,
                                                          alive=self._alive(ID_DUMP)))
            return
        if expected is None:
            return
        for frame, word in zip(protocol.torque_frames, expected.torque, strict=True):
            self._queue(frame.can_id, protocol.encode(frame.name, word, step=expected.step,
                                                      alive=self._alive(frame.can_id)))
        for page, fields in expected.status:
            fields = {k: (0 if v is None else v) for k, v in fields.items()}
            self._queue(ID_STATUS, protocol.encode_status(page, fields, step=expected.step,
                                                          alive=self._alive(ID_STATUS)))


def bench_tester(firmware_folder: Path, out_dir: Path, *, arm: str = "paper-two-link",
                 steps: int | None = None,
                 rounds: int = 2, echo=print) -> dict:
    """The tester's CPU per lockstep step (``time.process_time``, the stand-in's own time taken
    off) in the four loops of ``flexarm hil --bench``: the exchange alone on recorded inputs,
    the closed loop with the Python plant and with the compiled one, and the campaign's ``hil``
    case (the compiled plant, the tester's model running the integer program every step on
    the firmware core where it loads, ``FirmwareModel.on_core``);
    ``rounds`` times each, interleaved, after a first round in which each stand-in records its
    answers (its firmware model live), which the measured rounds replay (the stand-in then
    costs a list index and a comparison of the records sent, counted in the tester's figure).
    ``steps``: the first steps of each loop (``bench --suite tester --duration``).  Printed and
    returned, never asserted."""
    from reference.cases import Scenario
    from reference.fixed.plan import ScalingPlan

    from .comparison import fixed_point_reference
    from .run import run_session
    from .sources import ClosedLoopPlant, RecordedInputs
    from .wire import WireFormat

    wire = WireFormat.of_firmware(firmware_folder)
    scenario = Scenario.load(arm)
    plan = ScalingPlan.load(Path(firmware_folder) / "plan.json")
    _, io = fixed_point_reference(scenario, plan, steps)
    arrays = io.arrays()

    def loops():
        yield "exchange", RecordedInputs(arrays["q_sensor"], arrays["delta_sensor"],
                                         arrays["setpoint"]), None
        yield "closed_loop_python", ClosedLoopPlant(scenario, wire, steps,
                                                    python_plant=True), None
        yield "closed_loop", ClosedLoopPlant(scenario, wire, steps), None
        # the tester's model on the firmware core as the bus campaigns run it (the stand-in's
        # own model of round 0 keeps the Python program: the core holds one state at a time)
        yield "closed_loop_model", ClosedLoopPlant(scenario, wire, steps), \
            FirmwareModel.on_core(firmware_folder, wire.protocol, scenario, plan)[0]

    labels = {"exchange": "the exchange alone (recorded inputs)",
              "closed_loop_python": "the closed loop, Python plant",
              "closed_loop": "the closed loop, compiled plant",
              "closed_loop_model": "a campaign's hil case (the model runs the integer program "
                                   "on the firmware core where it loads)"}
    figures: dict[str, list[float]] = {key: [] for key in labels}
    scripts: dict[str, list] = {}
    for round_ in range(rounds + 1):  # round 0 records each stand-in's answers
        for key, source, model in loops():
            firmware = (StandIn(wire.protocol,
                                FirmwareModel.with_controller(wire.protocol, scenario, plan))
                        if round_ == 0 else StandIn(wire.protocol, None,
                                                    script=list(scripts[key])))
            result = run_session(source, wire, Path("stand-in"),
                                 Path(out_dir) / f"{key}-{round_}", node=firmware.node,
                                 link=firmware.link, interface="virtual", batch=False,
                                 model=model)
            if result.error is not None or result.word_mismatches:
                raise RuntimeError(f"stand-in run {key}: "
                                   f"{result.error or result.word_mismatches[0]}")
            if round_ == 0:
                scripts[key] = firmware.script
                continue
            figures[key].append(1e6 * result.cpu_s / result.steps_done)
    for key, label in labels.items():
        echo(f"tester CPU per lockstep step, no bus, {label}: "
             f"{' / '.join(f'{us:,.0f}' for us in figures[key])} us "
             f"(best {min(figures[key]):,.0f} us = {1e6 / min(figures[key]):,.0f} steps/s "
             f"of tester CPU)")
    return figures
