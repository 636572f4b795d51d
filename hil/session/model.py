"""What the firmware will do with the frames it receives, written down: :class:`FirmwareModel` (the
Python mirror of its receive path and safe-state rules) and what it predicts, :class:`HelloReply`
and :class:`ExpectedAnswer`.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from codegen.protocol import (
    ID_HELLO,
    Assembler,
    Fault,
    Protocol,
)
from reference.cases import Scenario

from ..firmware import DEFAULT_RECOVER_AFTER
from ..firmware_program import fault_count
from .wire import in_id_block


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
        from ..firmware_program import firmware_program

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
