"""The fault checker on real runs over vcan: it holds for a run as written down, and it fails
when the expectation, the model, the logs or the firmware process disagree.

Run inside the bus by tests/test_hil.py (see conftest.py); the CI-size fault campaign itself
runs from tests/test_faults.py.
"""

from __future__ import annotations

import os
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np

from hil.faults import FaultModel, Injector, check, message, parse_fault
from hil.logs import read_frames
from hil.session import ClosedLoopPlant, run_session


def faulty_run(out: Path, firmware_folder, wire, scenario, plan, table: dict, steps: int,
               recover_after: int = 5, kill_at: int | None = None):
    """A lockstep run with one fault; ``kill_at``: SIGKILL the firmware behind the
    injector's back before that step."""
    spec = parse_fault(table).with_seed(11)
    model = FaultModel.with_controller(wire.protocol, scenario, plan, recover_after)
    injector = Injector(spec, wire.protocol, steps, model)
    processes = []

    def tamper(step, frames):
        if step == kill_at:
            os.kill(processes[0].process.pid, signal.SIGKILL)
            processes[0].process.wait()
        return injector.tamper(step, frames)

    def on_firmware(firmware):
        processes.append(firmware)
        injector.on_firmware(firmware)

    result = run_session(ClosedLoopPlant(scenario, wire, steps), wire,
                         firmware_folder / "build" / "firmware", out, tamper=tamper,
                         on_firmware=on_firmware, model=model, recover_after=recover_after,
                         step_timeout_s=10.0 if kill_at is None else 0.5)
    return spec, injector, model, result


def test_a_lost_burst_is_as_written_and_another_expectation_fails(
        tmp_path, firmware_folder, wire, scenario, plan, reference):
    table = {"kind": "drop", "at": [60, 61, 62], "frames": ["SENSOR_Q0"]}
    spec, injector, model, result = faulty_run(tmp_path, firmware_folder, wire, scenario, plan,
                                               table, 160)
    verdict = check(spec, injector, model, result, reference["torque"], recover_after=5)
    assert verdict.matches, verdict.failures
    assert verdict.outcome == "recover" and verdict.injected == 3
    assert verdict.frames_lost == 0 and verdict.crashes == 0 and verdict.checks > 150
    stopped = result.firmware["stopped"]
    assert (stopped["safe_entries"], stopped["recoveries"]) == ("1", "1")

    as_duplicate = check(parse_fault({"kind": "duplicate", "at": [60]}), injector, model,
                         result, reference["torque"], recover_after=5)
    assert not as_duplicate.matches
    failures = "\n".join(as_duplicate.failures)
    assert "outcome recover, expected ride-through" in failures
    assert "rejection counters that must not move did: {'ALIVE_SKIPPED': 1}" in failures


def test_a_model_that_recovers_later_than_the_firmware_is_caught(
        tmp_path, firmware_folder, wire, scenario, plan, reference):
    """The frames the plant sent, replayed into a model told recover_after = 8 while the
    firmware ran with 5: the status frames, the torque sets and the steps answered differ.
    The outage (Q0 lost at 60-84: 26 lost periods) is longer than SAFE_BRIDGE_PERIODS, so the
    firmware seeds and blends in a recovery window, whose length recover_after sets (a
    shorter outage is bridged at full authority: only the status frames would differ)."""
    table = {"kind": "drop", "at": list(range(60, 85)), "frames": ["SENSOR_Q0"]}
    spec, injector, _, result = faulty_run(tmp_path, firmware_folder, wire, scenario, plan,
                                           table, 160)
    wrong = FaultModel.with_controller(wire.protocol, scenario, plan, recover_after=8)
    for m in read_frames(result.logs[0]):
        if not m.is_rx:
            wrong.plant_step = int.from_bytes(m.data[2:4], "little")
            wrong.receive(m)
    verdict = check(spec, injector, wrong, result, reference["torque"], recover_after=5)
    failures = "\n".join(verdict.failures)
    assert "torque sets in the log differ from the model's" in failures
    assert "differs from the model's" in failures  # a status frame, named by its step
    assert verdict.frames_lost == 0 and verdict.crashes == 0


def test_a_frame_missing_from_the_log_is_a_frame_lost(tmp_path, firmware_folder, wire,
                                                      scenario, plan, reference):
    table = {"kind": "duplicate", "rate": 0.05}
    spec, injector, model, result = faulty_run(tmp_path / "run", firmware_folder, wire,
                                               scenario, plan, table, 100)
    assert check(spec, injector, model, result, reference["torque"]).matches
    text = result.logs[0].read_text().splitlines(keepends=True)
    cut = tmp_path / "cut.log"
    cut.write_text("".join(text[:200] + text[201:]))  # one frame the log no longer has
    verdict = check(spec, injector, model, replace(result, logs=(cut, result.logs[1])),
                    reference["torque"])
    assert verdict.frames_lost >= 2 and not verdict.matches  # against the session, the BLF
    assert any(f.startswith("frames lost:") for f in verdict.failures)


def test_a_firmware_that_dies_unbidden_is_a_crash(tmp_path, firmware_folder, wire, scenario,
                                                  plan, reference):
    table = {"kind": "reorder", "rate": 0.1}
    spec, injector, model, result = faulty_run(tmp_path, firmware_folder, wire, scenario, plan,
                                               table, 120, kill_at=50)
    assert result.error_kind == "firmware-silent"
    verdict = check(spec, injector, model, result, reference["torque"])
    assert verdict.crashes == 1 and not verdict.matches
    failures = "\n".join(verdict.failures)
    assert "firmware process 0 ended with status -9" in failures and "expected 0" in failures
    assert "the run stopped at step 50: firmware-silent" in failures


def test_a_restart_keeps_both_runs_output_and_the_plant_greets_the_new_process(
        tmp_path, firmware_folder, wire, scenario, plan, reference):
    """SIGKILL before step 150, started again at once: 150 answers from the first process;
    the plant greets the new one (HELLO: its IDENTITY and its initial state words back, the
    plant's receivers start afresh, so the new counters from 0 are accepted), and from 150
    on the restarted controller (ctrl_init, its histories seeded from step 150's
    measurement) answers every step."""
    table = {"kind": "restart", "at": [150], "signal": "kill"}
    spec, injector, model, result = faulty_run(tmp_path, firmware_folder, wire, scenario, plan,
                                               table, 200)
    verdict = check(spec, injector, model, result, reference["torque"])
    assert verdict.matches, verdict.failures
    assert verdict.outcome == "recover" and verdict.crashes == 0
    previous = result.firmware["previous"]
    assert len(previous) == 1 and previous[0]["returncode"] == -9
    assert previous[0]["halted"] == "kill" and not previous[0]["stopped"]
    assert (tmp_path / "firmware.0.stdout").read_text().startswith("READY")
    assert "STOPPED" not in (tmp_path / "firmware.0.stdout").read_text()
    assert result.firmware["stopped"]["steps"] == str(200 - 150)
    assert dict(result.plant_rejected) == {}
    assert [h["when"] for h in result.hellos] == ["start-up", "restart before step 150",
                                                  "end (after step 199)"]
    assert result.hellos[1]["words"] == result.hellos[0]["words"]  # both initial states
    assert result.word_mismatches == []
    assert result.answered.all()
    assert np.array_equal(result.torque_words[:150], reference["torque"][:150])
    assert np.any(result.torque_words[151] != reference["torque"][151])


def test_a_valid_frame_from_far_ahead_costs_its_own_step_only(
        tmp_path, firmware_folder, wire, scenario, plan, reference):
    """What an undetected corruption of the step index does (CRC-8 passes some 3-bit errors:
    the full fault campaign met one that turned step 933 into 10149): a frame of step
    60 + 9000 with a valid CRC is outside the step window (1..16 after the last completed
    step), so it is rejected (WRONG_STEP) and step 60, which lacks its genuine SENSOR_D0,
    cannot complete; step 61 completes after one missing period and from then on every step
    is answered, as the model predicts word for word.  (Before the window rule the receiver
    took it as the start of step 9060 and fell silent for the rest of the run.)"""
    steps = 120
    model = FaultModel.with_controller(wire.protocol, scenario, plan)
    injector = Injector(None, wire.protocol, steps, model)

    def tamper(step, frames):
        if step == 60:
            d0 = frames[2]
            value = int.from_bytes(d0.data[4:], "little", signed=True)
            frames[2] = message(d0.arbitration_id, wire.protocol.encode(
                "SENSOR_D0", value, step=step + 9000, alive=step & 0x0F))
        return injector.tamper(step, frames)

    result = run_session(ClosedLoopPlant(scenario, wire, steps), wire,
                         firmware_folder / "build" / "firmware", tmp_path, tamper=tamper,
                         model=model, step_timeout_s=10.0)
    assert result.error is None
    assert np.flatnonzero(~result.answered).tolist() == [60]  # answered again at step 61
    verdict = check(None, injector, model, result, reference["torque"])
    assert verdict.outcome == verdict.predicted == "hold"  # not silent
    assert "outcome hold, expected ride-through" in "\n".join(verdict.failures)
    assert not [f for f in verdict.failures if "model" in f], verdict.failures
    assert verdict.frames_lost == 0 and verdict.crashes == 0
    assert result.firmware_rejected()["WRONG_STEP"] == 1
    assert result.status["steps_dropped"] == 1 and result.status["resyncs"] == 0
    assert result.firmware["stopped"]["safe_entries"] == "0"
    assert result.firmware["stopped"]["steps"] == str(steps - 1)
    assert np.array_equal(result.torque_words[:60], reference["torque"][:60])


def test_a_plant_that_restarts_its_step_counter_is_answered_again(
        tmp_path, firmware_folder, wire, scenario, plan):
    """The plant restarts at its step 80: from then on its frames carry steps 0, 1, 2, ...
    (alive counters continue).  Step 0's frames are outside the window: the first
    K - 1 = 4 are rejected (WRONG_STEP), the fifth is followed (a lost sequence: resyncs 1,
    SAFE_STATE as the frame is fed); restarted step 1 is the first answered, i.e. within 2
    steps of the restart, with the safe state's ramp at its start: the last torque sent (at
    step 79) itself, no tick having gone by; steps 2..6 are the recover_after = 5 healthy
    steps (1 follows the lost sequence: not healthy), over which the controller, seeded at
    1, is blended in; the 5th is the controller's own torque and ends SAFE_STATE.  Every
    torque set in the log is the one the model predicts."""
    steps, restart, recover_after = 140, 80, 5
    model = FaultModel.with_controller(wire.protocol, scenario, plan, recover_after)

    def tamper(step, frames):
        if step < restart:
            model.plant_step = step
            return frames
        model.plant_step = step - restart  # the plant's own count, which the answers carry
        names = {f.can_id: f.name for f in wire.protocol.frames}
        return [message(m.arbitration_id, wire.protocol.encode(
            names[m.arbitration_id], int.from_bytes(m.data[4:], "little", signed=True),
            step=step - restart, alive=m.data[1] & 0x0F)) for m in frames]

    result = run_session(ClosedLoopPlant(scenario, wire, steps), wire,
                         firmware_folder / "build" / "firmware", tmp_path, tamper=tamper,
                         model=model, recover_after=recover_after, step_timeout_s=10.0)
    assert result.error is None, result.error
    n = wire.protocol.n
    torque = [m for m in read_frames(result.logs[0])
              if m.is_rx and m.arbitration_id in {f.can_id for f in wire.protocol.torque_frames}]
    sets = [(int.from_bytes(torque[k].data[2:4], "little"),
             tuple(int.from_bytes(m.data[4:], "little", signed=True) for m in torque[k:k + n]))
            for k in range(0, len(torque), n)]  # every torque set the firmware sent, in order
    answered = [step for step, _ in sets]
    assert answered[:restart] == list(range(restart))
    assert answered[restart:] == list(range(1, steps - restart))  # restarted 0 is lost
    assert sets[restart] == (1, sets[restart - 1][1])  # the ramp at its start: held
    safe = [a.expected.step for a in model.answers[restart:] if a.expected.in_safe_state]
    assert safe == [1, 2, 3, 4, 5, 6]  # SAFE_STATE; 2..6 healthy, the 5th ends it
    assert sets == [(a.expected.step, a.expected.torque) for a in model.answers]
    assert result.status["resyncs"] == 1
    assert result.firmware_rejected()["WRONG_STEP"] == len(wire.protocol.input_frames) - 1
    stopped = result.firmware["stopped"]
    assert (stopped["safe_entries"], stopped["recoveries"]) == ("1", "1")
    stderr = (tmp_path / "firmware.stderr").read_text()
    assert "1 lost sequences" in stderr and "recovered after 5" in stderr


def test_a_restarted_firmware_restores_what_it_had_learnt(tmp_path, firmware_folder, wire,
                                                        scenario, plan, reference):
    """SIGKILL before step 150, started again at once: the new process finds the record its
    predecessor wrote after step 149 (the run folder's retained-state file, ``--retain``) and
    restores the estimate at its first step (its stderr says so, as the model predicts), every
    torque word and status page as the model's, which restores the same words. The same
    restart after a power cut (the file emptied before the restart, the model's record
    forgotten) starts from the prior: its stderr says ``empty`` and its torques differ."""
    table = {"kind": "restart", "at": [150], "signal": "kill"}
    kept = faulty_run(tmp_path / "kept", firmware_folder, wire, scenario, plan, table, 200)
    spec, injector, model, result = kept
    verdict = check(spec, injector, model, result, reference["torque"])
    assert verdict.matches, verdict.failures
    assert model.retain_verdicts == ["empty", "restored"]
    assert "retained state at boot: empty" in (tmp_path / "kept" / "firmware.0.stderr").read_text()
    restarted = (tmp_path / "kept" / "firmware.stderr").read_text()
    assert "retained state at boot: pending" in restarted
    assert "retained state restored at step 150 (record of step 149)" in restarted
    assert result.firmware["stopped"]["retained"] == "restored"

    lost = tmp_path / "lost"
    spec = parse_fault(table).with_seed(11)
    model = FaultModel.with_controller(wire.protocol, scenario, plan, 5)
    injector = Injector(spec, wire.protocol, 200, model)

    def tamper(step, frames):
        if step == 150:   # a power cut: the storage loses the record (the process is idle)
            os.truncate(lost / "firmware.retain", 0)
            model.retained = None
        return injector.tamper(step, frames)

    result_lost = run_session(ClosedLoopPlant(scenario, wire, 200), wire,
                              firmware_folder / "build" / "firmware", lost, tamper=tamper,
                              on_firmware=injector.on_firmware, model=model, recover_after=5,
                              step_timeout_s=10.0)
    verdict = check(spec, injector, model, result_lost, reference["torque"])
    assert verdict.matches, verdict.failures
    assert model.retain_verdicts == ["empty", "empty"]
    assert "retained state empty at step 150" in (lost / "firmware.stderr").read_text()
    assert np.array_equal(result_lost.torque_words[:150], result.torque_words[:150])
    assert np.any(result_lost.torque_words[150:] != result.torque_words[150:])


def test_a_stuck_joint_encoder_takes_the_firmware_to_the_safe_state_and_the_tester_sees_why(
        tmp_path, firmware_folder, wire, scenario, plan, reference):
    """SENSOR_Q0 frozen over steps 60-99 while the path moves: the firmware counts the
    periods its word stays bit-identical, enters SAFE_STATE once the motion its last rate
    predicts passes SAFE_FROZEN_MOTION_WORDS (a few periods, before SAFE_FROZEN_PERIODS),
    says why on STATUS page SAFETY (reason FROZEN_SIGNAL, joint 0, one sensor fault) and in
    its STOPPED line, and recovers once the word moves again; every torque and status frame
    as the model predicts (the checker)."""
    from codegen.protocol import ID_STATUS
    from codegen.safe_state import FROZEN_PERIODS, SafeReason

    table = {"kind": "stuck", "at": [60], "duration": 40, "frames": ["SENSOR_Q0"]}
    spec, injector, model, result = faulty_run(tmp_path, firmware_folder, wire, scenario, plan,
                                               table, 160)
    verdict = check(spec, injector, model, result, reference["torque"], recover_after=5)
    assert verdict.matches, verdict.failures
    assert verdict.outcome == "recover" and verdict.crashes == 0 and verdict.frames_lost == 0
    stopped = result.firmware["stopped"]
    assert (stopped["safe_entries"], stopped["recoveries"], stopped["sensor_faults"]) == (
        "1", "1", "1")
    safety = [wire.protocol.decode(m.arbitration_id, bytes(m.data)).fields
              for m in read_frames(result.logs[0])
              if m.arbitration_id == ID_STATUS and m.data[1] >> 4 == 11]
    seen = [(f["step"], f["safe_reason"], f["frozen_signal"], f["sensor_faults"])
            for f in safety]
    entry = next(a.expected.step for a in model.answers if a.expected.in_safe_state)
    assert 61 < entry <= 60 + FROZEN_PERIODS
    assert all(reason == 0 for step, reason, _, _ in seen if step < entry)
    after = [s for s in seen if s[0] >= entry]
    assert after and all(s[1:] == (SafeReason.FROZEN_SIGNAL, 0, 1) for s in after), seen
