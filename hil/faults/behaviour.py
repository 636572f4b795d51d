"""The written-down expectation of each fault kind (``behaviour``): the outcome, the rejection
counters that may move and those the injections alone fix, whether the torques stay
bit-identical to the in-process fixed-point loop."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from codegen.protocol import (
    Reject,
)

from ..firmware import DEFAULT_RECOVER_AFTER
from .spec import FaultError, FaultSpec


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
       "3 in a row: SAFE_STATE, the last torque sent ramped to zero over SAFE_RAMP_PERIODS " \
       "periods; at the next completed step after at most SAFE_BRIDGE_PERIODS lost periods " \
       "the controller goes on through its gap guard with full authority (its torque sent as " \
       "it is), after a longer outage it resumes from the measured state (ctrl_resume: " \
       "histories seeded from its measurement) blended into the ramp, its share growing by " \
       "one `recover_after`-th a step; `recover_after` healthy steps in a row end SAFE_STATE"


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
            "and answers from ctrl_init and its retained state (the estimate the last run "
            "learnt, restored at its first step when the record is valid and at most "
            "RETAIN_MAX_AGE_STEPS old; the histories seeded from its first measurement: its "
            "first step index is not 0), its counters from 0",
            ("recover",), frozenset(), False)
    if kind == "stuck":
        return Behaviour(
            "valid frames, nothing rejected, every step answered; a joint encoder word "
            "bit-identical while the setpoint moves for longer than its last rate allows (the "
            "motion it predicts above SAFE_FROZEN_MOTION_WORDS, or SAFE_FROZEN_PERIODS "
            "periods) is a sensor fault: SAFE_STATE (STATUS page SAFETY: reason FROZEN_SIGNAL, "
            "the joint, sensor_faults + 1); while it stays frozen the torque sent at the last "
            "trusted step held as it is (not ramped) on that joint and the ones after it, the "
            "joints before it stopped by the controller on that step's setpoint; once it "
            "moves again the recovery window on the fresh measurements (the controller seeded "
            "and blended into the torque last sent, now ramped to zero over "
            "SAFE_RAMP_PERIODS); a stuck deflection, or a joint stuck while the path is still "
            "or for fewer periods, is computed on as it is (torques as the model predicts)",
            ("ride-through", "recover") if recover_after else ("ride-through", "safe-state"),
            frozenset(), False)
    if kind == "spike":
        return Behaviour("valid frames: the firmware cannot tell, nothing is rejected, every "
                         "step answered; the controller computes on the wrong angle (torques "
                         "as the model predicts from what was sent)", ("ride-through",),
                         frozenset(), False)
    raise FaultError(f"kind: {kind!r} has no written-down behaviour")
