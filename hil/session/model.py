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
from reference.fixed.qformat import c_div

from ..firmware import DEFAULT_RECOVER_AFTER, SAFE_RAMP_PERIODS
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
    in_safe_state: bool              # answered in SAFE_STATE (the envelope, blended)
    status: tuple[tuple[int, dict[str, int]], ...]  # (page, every field) sent, in order
    fault: Fault                     # fault state once the step is done
    missing_periods: int
    recovered: bool                  # the step ended the safe state
    torque: tuple[int, ...] | None   # the torque words, when the model runs the controller


class FirmwareModel:
    """Python mirror of the host firmware's receive path: ``protocol_rx`` (the
    :class:`~codegen.protocol.Assembler`) plus ``main.c``'s lockstep policy.

    In lockstep the model predicts every answer exactly: which steps complete, the missing
    periods counted for skipped step indices, SAFE_STATE after ``safe_after_missing`` of them,
    the safe state's torque (:meth:`safe_torque`: the last torque sent ramped to zero over
    ``SAFE_RAMP_PERIODS`` periods, and in the recovery window the controller's torque on the
    fresh measurements blended in), recovery after ``recover_after`` healthy steps, the STATUS
    pages sent and their fields; with ``program`` (the plan's integer program, each step given
    its step index: the gap guard) also the torque words.  On the wall clock (real-time mode)
    only *whether* a step completes is predictable.
    """

    def __init__(self, protocol: Protocol, recover_after: int = DEFAULT_RECOVER_AFTER,
                 program=None):
        self.protocol = protocol
        self.rx = Assembler(protocol, require_hello=True)
        self.recover_after = recover_after
        self.hello_replies: list[HelloReply] = []
        self.program = program
        self.state = program.initial_state() if program is not None else None
        self.power_on()

    def power_on(self) -> None:
        """main.c's loop state at start-up (``memset(&fw, 0, ...)``, a fresh receiver)."""
        self.steps = 0  # completed steps (the firmware's fw.steps)
        self.status_page = 0
        self.healthy_run = 0
        self.safe_entries = 0
        self.recoveries = 0
        self.last_torque = (0,) * self.protocol.n  # the last torque words sent
        self.safe_hold = (0,) * self.protocol.n    # ... when SAFE_STATE was entered
        self.ramp_left = 0                         # periods left of the ramp to zero
        self.missed = 0          # missing periods in SAFE_STATE since its last step
        self.seed_due = False    # ctrl_resume due before the next step in SAFE_STATE
        self.authority = 0       # the controller's share of the window, 0..recover_after
        self.fault_seen = self.rx.fault            # the fault state after the last tick

    @classmethod
    def with_controller(cls, protocol: Protocol, scenario: Scenario, plan,
                        recover_after: int = DEFAULT_RECOVER_AFTER) -> FirmwareModel:
        """A model that also runs the integer program of ``plan`` (the firmware's ctrl_step:
        the plan's adaptive law, ``hil.firmware_program``)."""
        from ..firmware_program import firmware_program

        return cls(protocol, recover_after, firmware_program(scenario, plan))

    def _enter_safe_state(self) -> None:
        """main.c's enter_safe_state(): the receiver has just gone to SAFE_STATE (missing
        periods, or a lost sequence while feeding): hold the last torque sent, start the ramp
        and the recovery window."""
        self.safe_entries += 1
        self.healthy_run = 0
        self.safe_hold, self.ramp_left = self.last_torque, SAFE_RAMP_PERIODS
        self.missed, self.seed_due, self.authority = 0, True, 0
        self.fault_seen = Fault.SAFE_STATE

    def _tick(self, completed: bool = True) -> None:
        """``protocol_tick`` and main.c's tick(): entering SAFE_STATE; each further period in
        it shortens the ramp; a period without a completed step in it restarts the count of
        healthy steps and is counted in ``missed``."""
        self.rx.tick()
        if self.rx.fault == Fault.SAFE_STATE:
            if self.fault_seen != Fault.SAFE_STATE:
                self._enter_safe_state()
            elif self.ramp_left > 0:
                self.ramp_left -= 1
            if not completed:
                self.healthy_run = 0
                self.missed = min(self.missed + 1, 255)
        self.fault_seen = self.rx.fault

    def safe_torque(self, controller: tuple[int, ...] | None) -> tuple[int, ...]:
        """main.c's safe_torque(): the envelope e = hold * left / SAFE_RAMP_PERIODS (the last
        torque sent before SAFE_STATE, ramped to zero), and with the controller's torque u of
        the recovery window e + (u - e) * a / recover_after (a: ``authority``, the steps the
        controller has run since its seed, at most recover_after), C truncation on both
        quotients."""
        envelope = [c_div(h * self.ramp_left, SAFE_RAMP_PERIODS) for h in self.safe_hold]
        if controller is None or self.recover_after == 0:
            return tuple(envelope)
        return tuple(e + c_div((u - e) * self.authority, self.recover_after)
                     for e, u in zip(envelope, controller, strict=True))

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
                self._tick(completed=False)
            self.rx.completed_since_tick = True
            pages.append((0, self.status_fields()))
        if self.rx.fault == Fault.SAFE_STATE and self.fault_seen != Fault.SAFE_STATE:
            self._enter_safe_state()  # a lost sequence: the feed went to SAFE_STATE
        safe = self.rx.fault == Fault.SAFE_STATE
        recover = False
        torque = None
        if safe:
            healthy = advance == 1 and self.missed == 0
            self.healthy_run = self.healthy_run + 1 if healthy else 0
            recover = 0 < self.recover_after <= self.healthy_run
            lost = max(self.missed, advance - 1)
            if previous is None or lost >= self.protocol.safe_after_missing:
                self.seed_due = True  # a gap that would have been a safe state of its own
            self.missed = 0
            computed = None
            if self.recover_after > 0:
                if self.seed_due:     # ctrl_resume(): seeded from this step's measurement
                    self.seed_due, self.authority = False, 0
                    if self.program is not None:
                        self.program.resume(self.state)
                else:                 # a shorter gap is bridged by the gap guard
                    self.authority = min(self.authority + 1, self.recover_after)
                if self.program is not None:
                    computed = self._ctrl_step(done)
            if self.program is not None:
                torque = self.safe_torque(computed)
        elif self.program is not None:
            torque = self._ctrl_step(done)
        if torque is not None:
            self.last_torque = torque
        self.steps += 1
        if self.steps % self.protocol.status_period_steps == 0:
            pages.append((self.status_page, self.status_fields()))
            self.status_page = (self.status_page + 1) % len(self.protocol.status_frame.pages)
        if recover:  # the controller has run through the window: it goes on as it is
            self.rx.fault, self.rx.missing_periods = Fault.OK, 0
            self.fault_seen = Fault.OK
            self.healthy_run = 0
            self.recoveries += 1
        self._tick()
        return ExpectedAnswer(done.step, safe, tuple(pages), self.rx.fault,
                              self.rx.missing_periods, recover, torque)

    def _ctrl_step(self, done) -> tuple[int, ...]:
        """ctrl_step on a completed step's values (q, delta, setpoint) and index."""
        n, m = self.protocol.n, self.protocol.m
        values = done.values
        return tuple(self.program.step(self.state, list(values[:n]), list(values[n:n + m]),
                                       list(values[n + m:]), done.step))

