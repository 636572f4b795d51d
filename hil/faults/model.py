"""``FaultModel``: the session's firmware model that also knows what a fault does to the
firmware process (halted, restarted) and predicts what the plant's own receivers accept."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import can

from codegen.protocol import (
    ID_HELLO,
    ID_STATUS,
    AliveTracker,
    Assembler,
    Protocol,
    ProtocolError,
)

from ..firmware import DEFAULT_RECOVER_AFTER
from ..session import ExpectedAnswer, FirmwareModel, in_id_block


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
        self.power_on()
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
