"""``FaultModel``: the session's firmware model that also knows what a fault does to the
firmware process (halted, restarted) and predicts what the plant's own receivers accept."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import can

from codegen.protocol import (
    ID_HELLO,
    ID_STATUS,
    INT32_MAX,
    INT32_MIN,
    NOT_AT_ONCE,
    AliveTracker,
    Assembler,
    Protocol,
    ProtocolError,
)
from reference.fixed import retain as retained_state

from ..firmware import DEFAULT_RECOVER_AFTER
from ..link import CAN_FRAME
from ..session import ExpectedAnswer, FirmwareModel, in_id_block


def _retained_words(state) -> list[int]:
    """ctrl_retained_words of a program state: the Python program's
    (``reference.fixed.retain``) or the firmware core's (``hil.firmware_core.CoreState``)."""
    own = getattr(state, "retained_words", None)
    return own() if own is not None else retained_state.retained_words(state)


def _restore(state, words: list[int]) -> None:
    """ctrl_restore of ``words`` into a program state (as :func:`_retained_words`)."""
    own = getattr(state, "restore", None)
    if own is not None:
        own(words)
    else:
        retained_state.restore(state, words)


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
    which answers the plant will use, and records every answer the firmware sends.

    ``retain`` (the firmware runs with its retained state, ``--retain`` or .noinit RAM): the
    learning state after every controller step is kept (``retained``: its step and words,
    ``reference.fixed.retain``), and a restarted process restores it at its first controller
    step when it is young enough (:meth:`_ctrl_step`); ``retain_verdicts`` says, per process,
    what its controller started from (retain.h's verdict names)."""

    def __init__(self, protocol: Protocol, recover_after: int = DEFAULT_RECOVER_AFTER,
                 program=None, retain: bool = True):
        super().__init__(protocol, recover_after, program)
        self.retain = retain
        self.retained: tuple[int, list[int]] | None = None  # (step, words) of the record
        self.retain_verdicts: list[str] = [self._boot_verdict()]
        self._first_step = True   # retain_first_step not run yet in this process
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
        self.retain_verdicts.append(self._boot_verdict())
        self._first_step = True
        self._torque_alive = self._status_alive = 0
        self.down = False
        self.run += 1
        self.started_at.append(self.plant_step)

    def _boot_verdict(self) -> str:
        """retain_open's verdict for a process starting now."""
        if not self.retain:
            return "no-storage"
        if self.state is not None and not _retained_words(self.state):
            return "nothing-kept"
        return "empty" if self.retained is None else "pending"

    def _ctrl_step(self, done) -> tuple[int, ...]:
        """main.c's controller_step: before the first step of a process the record restored
        if young enough (retain_first_step), after every step the state written to it."""
        if self._first_step:
            self._first_step = False
            if self.retain_verdicts[-1] == "pending":
                step, words = self.retained
                if retained_state.young_enough(step, done.step):
                    _restore(self.state, words)
                    self.retain_verdicts[-1] = "restored"
                else:
                    self.retain_verdicts[-1] = "too-old"
        torque = super()._ctrl_step(done)
        if self.retain and self.retain_verdicts[-1] != "nothing-kept":
            self.retained = (done.step, _retained_words(self.state))
        return torque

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
        return self._sent(super().receive(message), previous)

    def receive_inputs(self, step: int, alive: int, values, records: bytes
                       ) -> ExpectedAnswer | None:
        """:meth:`receive` of plant step ``step``'s input frames as records, as the session
        sends them where no hook tampers with them (``FirmwareModel.receive_inputs``): the
        plant's step noted (the injector's ``tamper`` notes it on the message path)."""
        self.plant_step = step
        if self.down:
            self.unheard += len(records) // CAN_FRAME.size  # every input frame is in the block
            return None
        previous = self.rx.last_done
        return self._sent(super().receive_inputs(step, alive, values, records), previous)

    def _sent(self, expected: ExpectedAnswer | None, previous: int | None
              ) -> ExpectedAnswer | None:
        """The answer the firmware sends to a completed step (``previous``: the last step
        completed before), followed through the plant's receivers and recorded; what the
        session waits for (None: the plant will not use it)."""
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
                # the plant's receiver takes the set at once where that ends as feeding the
                # frames one by one (Assembler.feed_values), else frame by frame
                torque_done = self.plant_rx.feed_values(
                    expected.step, self._torque_alive, words) \
                    if all(INT32_MIN <= w <= INT32_MAX for w in words) else NOT_AT_ONCE
                if torque_done is NOT_AT_ONCE:
                    for can_id, data in self.protocol.encode_torque(
                            words, step=expected.step, alive=self._torque_alive):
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
