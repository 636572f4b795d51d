"""What the firmware will do with the frames it receives, written down: :class:`FirmwareModel` (the
Python mirror of its receive path and safe-state rules) and what it predicts, :class:`HelloReply`
and :class:`ExpectedAnswer`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import can

from codegen.protocol import (
    ID_HELLO,
    NOT_AT_ONCE,
    STATE_DIGEST_PAGE,
    Assembler,
    Fault,
    Protocol,
)
from codegen.safe_state import (
    BRIDGE_PERIODS,
    DEFAULT_RECOVER_AFTER,
    FROZEN_MOTION_WORDS,
    FROZEN_PERIODS,
    SAFE_RAMP_PERIODS,
    SafeReason,
)
from reference.cases import Scenario
from reference.fixed.qformat import c_div
from reference.fixed.trig import signed_angle

from ..firmware_program import fault_count
from ..link import CAN_FRAME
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
    """Python mirror of the firmware's receive path and safe-state policy: ``protocol_rx``
    (the :class:`~codegen.protocol.Assembler`), the HAL main loop's lockstep bookkeeping and
    the shared safe-state unit (``firmware_templates/safe_state/safe_state.c``), to the bit.

    In lockstep the model predicts every answer exactly: which steps complete, the missing
    periods counted for skipped step indices, SAFE_STATE after ``safe_after_missing`` of them
    (or a lost sequence, or a joint encoder word frozen: held for longer than its last rate
    allows, or for ``FROZEN_PERIODS`` periods, while the setpoint moves), the safe state's
    torque (:meth:`safe_torque`: the last torque sent
    ramped to zero over ``SAFE_RAMP_PERIODS`` periods, and in the recovery window the
    controller's torque on the fresh measurements blended in, the blend fed back as the
    controller's torque history), recovery after ``recover_after`` healthy steps, the STATUS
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
        """The loop state at start-up (safe_state_init, a fresh receiver)."""
        n = self.protocol.n
        self.steps = 0  # completed steps (the firmware's fw.steps)
        self.status_page = 0
        self.healthy_run = 0
        self.safe_entries = 0
        self.recoveries = 0
        self.last_torque = (0,) * n                # the last torque words sent
        self.safe_hold = (0,) * n                  # ... when SAFE_STATE was entered
        self.ramp_left = 0                         # periods left of the ramp to zero
        self.missed = 0          # missing periods in SAFE_STATE since its last step
        self.seed_due = False    # ctrl_resume due before the next step in SAFE_STATE
        self.authority = 0       # the controller's share of the window, 0..recover_after
        self.fault_seen = self.rx.fault            # the fault state after the last tick
        self.frozen_run = [0] * n  # moving periods each joint word has been bit-identical
        self.repeat_run = [0] * n  # periods (moving or not) it has been bit-identical
        self.last_change = [0] * n  # its last change, binary-angle words (int32)
        self.change_gap = [0] * n   # periods between its last two changes
        self.changes = [0] * n      # changes seen, at most 2
        self.changed_bits = [0] * n  # every bit that has changed in it (its lowest: the count)
        self.frozen = False        # a joint word frozen: sensor fault
        self.frozen_joint = 0      # the first (most proximal) frozen joint
        self.stop_setpoint: list[int] | None = None  # the setpoint of the last trusted step
        self.last_q: list[int] | None = None       # the last completed step's joint words
        self.trusted_torque = (0,) * n  # the last torque sent while no joint word repeated
                                        # (moving or not)
        self.trusted_setpoint = [0] * n  # ... and that step's setpoint
        self.last_setpoint: list[int] | None = None

    @classmethod
    def with_controller(cls, protocol: Protocol, scenario: Scenario, plan,
                        recover_after: int = DEFAULT_RECOVER_AFTER) -> FirmwareModel:
        """A model that also runs the integer program of ``plan`` (the firmware's ctrl_step:
        the plan's adaptive law, ``hil.firmware_program``)."""
        from ..firmware_program import firmware_program

        return cls(protocol, recover_after, firmware_program(scenario, plan))

    @classmethod
    def on_core(cls, folder, protocol: Protocol, scenario: Scenario, plan,
                recover_after: int = DEFAULT_RECOVER_AFTER):
        """(model, core): a model whose ctrl_step is the generated firmware core of ``folder``
        in this process (``hil.firmware_core``, bit-exact to the integer program), as the bus
        campaigns run it, and that core; where it cannot load (no compiler, words other than
        32-bit) :meth:`with_controller`'s Python program, and None."""
        from ..firmware_core import CoreProgram, CoreUnavailable, load_core

        if plan.bits == 32:
            try:
                core = load_core(folder)
            except (CoreUnavailable, OSError):
                core = None
            if core is not None:
                return cls(protocol, recover_after, CoreProgram(core)), core
        return cls.with_controller(protocol, scenario, plan, recover_after), None

    def _enter_safe_state(self, reason: SafeReason | None = None) -> None:
        """safe_state.c's enter(): the receiver has just gone to SAFE_STATE (missing periods, a
        lost sequence, a frozen joint encoder): hold the last torque sent, start the ramp and
        the recovery window, note the reason (STATUS page SAFETY)."""
        if reason is None:
            reason = (SafeReason.MISSING
                      if self.rx.missing_periods >= self.protocol.safe_after_missing
                      else SafeReason.LOST_SEQUENCE)
        self.rx.safe_reason = int(reason)
        self.safe_entries += 1
        self.healthy_run = 0
        # a frozen encoder: the torques since its word froze were computed on it, so the ramp
        # starts from the last one sent before (the other faults: the last torque sent)
        hold = self.trusted_torque if reason == SafeReason.FROZEN_SIGNAL else self.last_torque
        self.safe_hold, self.ramp_left = hold, SAFE_RAMP_PERIODS
        self.missed, self.seed_due, self.authority = 0, True, 0
        self.fault_seen = Fault.SAFE_STATE

    def _tick(self, completed: bool = True) -> None:
        """``protocol_tick`` and safe_state_tick(): entering SAFE_STATE; each further period
        in it shortens the ramp; a period without a completed step in it restarts the count
        of healthy steps and is counted in ``missed``."""
        self.rx.tick()
        if self.rx.fault == Fault.SAFE_STATE:
            if self.fault_seen != Fault.SAFE_STATE:
                self._enter_safe_state()
            elif self.ramp_left > 0 and not self.frozen:  # a frozen word holds the torque
                self.ramp_left -= 1
            if not completed:
                self.healthy_run = 0
                self.missed = min(self.missed + 1, 255)
        self.fault_seen = self.rx.fault

    def _frozen_check(self, q: list[int], setpoint: list[int]) -> bool:
        """safe_state.c's frozen_check(): each joint word's runs since it last changed, in moving
        periods (the setpoint moved; a still setpoint neither counts nor ends it) and in all
        periods; a changed word ends both and notes the change and the periods since the one
        before.  A joint is frozen when its moving run reaches FROZEN_PERIODS, or (once it has
        changed twice) when the motion its last measured rate predicts over the moving run,
        |last change| x run / gap, exceeds :meth:`_motion_limit` (FROZEN_MOTION_WORDS, or 32
        counts of a coarse encoder) (the word compared with the
        last completed step's, across a gap too).  Returns whether a joint has just become
        frozen (the first one in ``frozen_signal``, counted in ``sensor_faults``); a frozen
        joint stays frozen until its word changes, and then the torque sent is the ramp's new
        start."""
        moving = self.last_setpoint is not None and setpoint != self.last_setpoint
        for i, word in enumerate(q):
            if self.last_q is None:
                self.frozen_run[i] = self.repeat_run[i] = 0
            elif word != self.last_q[i]:
                self.last_change[i] = signed_angle((word - self.last_q[i]) & 0xFFFFFFFF)
                self.change_gap[i] = min(self.repeat_run[i] + 1, 0xFFFF)
                self.changes[i] = min(self.changes[i] + 1, 2)
                self.changed_bits[i] |= (word ^ self.last_q[i]) & 0xFFFFFFFF
                self.frozen_run[i] = self.repeat_run[i] = 0
            else:
                if moving:
                    self.frozen_run[i] = min(self.frozen_run[i] + 1, 0xFFFF)
                self.repeat_run[i] = min(self.repeat_run[i] + 1, 0xFFFF)
        self.last_q, self.last_setpoint = list(q), list(setpoint)
        frozen = [i for i in range(len(q)) if self.frozen_run[i] >= FROZEN_PERIODS
                  or (self.changes[i] == 2 and self.frozen_run[i] > 0
                      and abs(self.last_change[i]) * self.frozen_run[i]
                      > self._motion_limit(i) * self.change_gap[i])]
        became = bool(frozen) and not self.frozen
        if self.frozen and not frozen:  # it moves again: the ramp starts from the torque sent
            self.safe_hold, self.ramp_left = self.last_torque, SAFE_RAMP_PERIODS
        self.frozen = bool(frozen)
        if frozen:
            self.frozen_joint = frozen[0]
        if became:
            self.rx.frozen_signal = frozen[0]
            self.rx.sensor_faults = min(self.rx.sensor_faults + 1, 0xFFFF)
        return became

    def _motion_limit(self, i: int) -> int:
        """safe_state.c's limit in joint_frozen(): FROZEN_MOTION_WORDS, or FROZEN_PERIODS
        counts of joint i's encoder if more (its count: the lowest bit that has ever changed in
        its word; a 12-bit encoder's 2^20 words make it 2^25)."""
        bits = self.changed_bits[i]
        return max(FROZEN_MOTION_WORDS, (bits & -bits) * FROZEN_PERIODS)

    def safe_torque(self, controller: tuple[int, ...] | None) -> tuple[int, ...]:
        """safe_state.c's torque(): the envelope e = hold * left / SAFE_RAMP_PERIODS (the last
        torque sent before SAFE_STATE, ramped to zero), and with the controller's torque u of
        the recovery window e + (u - e) * a / recover_after (a: ``authority``, the steps the
        controller has run since its seed, at most recover_after), C truncation on both
        quotients."""
        envelope = [c_div(h * self.ramp_left, SAFE_RAMP_PERIODS) for h in self.safe_hold]
        if controller is None or self.recover_after == 0:
            return tuple(envelope)
        return tuple(e + c_div((u - e) * self.authority, self.recover_after)
                     for e, u in zip(envelope, controller, strict=True))

    def status_fields(self, digest: bool = True) -> dict[str, int]:
        """Every STATUS field now (saturations, RLSE resets and the state digest known only
        with ``program``: without, those three are None).  ``digest=False``: the state digest
        None (not compared) instead of every state word flattened and digested."""
        if self.program is None:
            fields = self.rx.status_fields()
            fields.update(saturations=None, rlse_resets=None, state_digest=None)
            return fields
        fields = self.rx.status_fields(min(self.program.b.sat.total(), 0xFFFF),
                                       min(fault_count(self.state), 0xFFFF),
                                       self.state.flat() if digest else ())
        if not digest:
            fields["state_digest"] = None
        return fields

    def page_fields(self, page: int) -> dict[str, int]:
        """The fields for a periodic STATUS page ``page``: the state digest (about 0.3 ms of
        Python a step: every state word flattened) only where the page carries it."""
        return self.status_fields(digest=page == STATE_DIGEST_PAGE)

    def state_words(self) -> tuple[int, ...] | None:
        return tuple(int(w) for w in self.state.flat()) if self.state is not None else None

    def receive(self, message: can.Message) -> ExpectedAnswer | None:
        """The firmware receives ``message`` (only frames its acceptance filter passes)."""
        if not in_id_block(message):
            return None
        return self.receive_frame(message.arbitration_id, bytes(message.data[: message.dlc]))

    def receive_frame(self, can_id: int, data: bytes) -> ExpectedAnswer | None:
        """:meth:`receive` of a standard data frame inside the identifier block."""
        if can_id == ID_HELLO:  # answered with IDENTITY and the DUMP
            self.rx.feed(ID_HELLO, data)
            if self.rx.hello_reply:
                self.rx.hello_reply = False
                self.hello_replies.append(HelloReply(self.status_fields(), self.state_words()))
            return None
        previous = self.rx.last_done
        done = self.rx.feed(can_id, data)
        if done is None:
            return None
        return self._completed(done, previous)

    def receive_inputs(self, step: int, alive: int, values: Sequence[int],
                       records: bytes) -> ExpectedAnswer | None:
        """:meth:`receive` of a step's input frames as ``Protocol.input_records`` encoded them
        (``records``, carrying ``values``): at once where the receiver takes them whole
        (``Assembler.feed_inputs``), else frame by frame; the answer of the last frame that
        completes a step."""
        previous = self.rx.last_done
        done = self.rx.feed_inputs(step, alive, values)
        if done is not NOT_AT_ONCE:
            return self._completed(done, previous)
        expected = None
        for (can_id, dlc, data) in CAN_FRAME.iter_unpack(records):
            expected = self.receive_frame(can_id, data[:dlc]) or expected
        return expected

    def _completed(self, done, previous: int | None) -> ExpectedAnswer:
        """What the firmware does once a step's inputs are complete (``previous``: the last
        step completed before)."""
        advance = (done.step - previous) & 0xFFFF if previous is not None else 0
        pages: list[tuple[int, dict[str, int]]] = []
        if advance > 1:  # skipped step indices: missing periods, then STATUS page STATE
            self.rx.completed_since_tick = False
            for _ in range(min(advance - 1, 255)):
                self._tick(completed=False)
            self.rx.completed_since_tick = True
            pages.append((0, self.page_fields(0)))
        torque, safe, recover = self._answer(done, previous is not None, advance)
        if torque is not None:
            self.last_torque = torque
            if not any(self.repeat_run):
                self.trusted_torque = torque
                self.trusted_setpoint = list(done.values[self.protocol.n + self.protocol.m:])
        self.steps += 1
        if self.steps % self.protocol.status_period_steps == 0:
            pages.append((self.status_page, self.page_fields(self.status_page)))
            self.status_page = (self.status_page + 1) % len(self.protocol.status_frame.pages)
        if recover:  # safe_state_recover(): the controller goes on as it is
            self.rx.fault, self.rx.missing_periods = Fault.OK, 0
            self.fault_seen = Fault.OK
            self.healthy_run = 0
            self.recoveries += 1
        self._tick()
        return ExpectedAnswer(done.step, safe, tuple(pages), self.rx.fault,
                              self.rx.missing_periods, recover, torque)

    def _answer(self, done, had_last: bool, advance: int
                ) -> tuple[tuple[int, ...] | None, bool, bool]:
        """safe_state_answer(): the torque of a completed step (None without ``program``),
        whether it was answered in SAFE_STATE, whether it ends SAFE_STATE."""
        n, m = self.protocol.n, self.protocol.m
        q, setpoint = list(done.values[:n]), list(done.values[n + m:])
        if self.rx.fault == Fault.SAFE_STATE and self.fault_seen != Fault.SAFE_STATE:
            self._enter_safe_state()  # a lost sequence: the feed went to SAFE_STATE
        if self._frozen_check(q, setpoint) \
                and self.rx.fault != Fault.SAFE_STATE:
            self.rx.fault = Fault.SAFE_STATE
            self._enter_safe_state(SafeReason.FROZEN_SIGNAL)
        if self.rx.fault != Fault.SAFE_STATE:
            return (self._ctrl_step(done) if self.program is not None else None), False, False
        healthy = advance == 1 and self.missed == 0 and not self.frozen
        self.healthy_run = self.healthy_run + 1 if healthy else 0
        lost = max(self.missed, advance - 1)
        if not had_last or lost > BRIDGE_PERIODS or self.frozen:
            self.seed_due = True  # a long outage, or a frozen word: seeded once it moves
        elif self.seed_due and self.rx.safe_reason != SafeReason.FROZEN_SIGNAL:
            # the window's first step after a short outage: the gap guard bridges it, with
            # full authority at once
            self.seed_due, self.authority = False, self.recover_after
        self.missed = 0
        if self.recover_after != 0 and self.frozen and self.frozen_joint > 0:
            return self._stop_proximal(done), True, False
        if self.recover_after == 0 or self.frozen:  # the ramp (a frozen word: held) alone
            return (self.safe_torque(None) if self.program is not None else None), True, False
        if self.seed_due:     # ctrl_resume(): seeded from this step's measurement
            self.seed_due, self.authority = False, 0
            if self.program is not None:
                self.program.resume(self.state)
        else:                 # a shorter gap is bridged by the gap guard
            self.authority = min(self.authority + 1, self.recover_after)
        recover = self.healthy_run >= self.recover_after
        if self.program is None:
            return None, True, recover
        torque = self.safe_torque(self._ctrl_step(done))
        self.state.torque_1 = list(torque)  # ctrl_applied_torque: the blend is what was held
        return torque, True, recover

    def _stop_proximal(self, done) -> tuple[int, ...] | None:
        """safe_state.c's stop(): a joint word frozen, the first at joint j > 0: the joints
        before j (their links' absolute angles still measured) get the controller's torque on
        the setpoint of the last trusted step (a stop there), j and every joint after it (whose
        absolute angle nothing measures) the held torque; what is sent is the controller's
        torque history (ctrl_applied_torque)."""
        if self.program is None:
            return None
        n, m = self.protocol.n, self.protocol.m
        computed = self._ctrl_step(replace(done, values=(*done.values[:n + m],
                                                         *self.trusted_setpoint)))
        held = self.safe_torque(None)
        torque = tuple(int(computed[i]) if i < self.frozen_joint else held[i] for i in range(n))
        self.state.torque_1 = list(torque)
        return torque

    def _ctrl_step(self, done) -> tuple[int, ...]:
        """ctrl_step on a completed step's values (q, delta, setpoint) and index."""
        n, m = self.protocol.n, self.protocol.m
        values = done.values
        return tuple(self.program.step(self.state, list(values[:n]), list(values[n:n + m]),
                                       list(values[n + m:]), done.step))
