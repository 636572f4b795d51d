"""HIL runs on a real SocketCAN vcan0: the generated firmware against the Python plant.

Run by tests/test_hil.py where the bus is (inside one User-Mode Linux guest boot on machines
whose kernel has no CAN); see conftest.py.  Every run checks that neither side crashed: the
firmware ends on SIGTERM with its STOPPED line, and every frame is in the logs.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from codegen.protocol import Fault, e2e_crc
from hil.logs import read_frames
from hil.session import (
    ClosedLoopPlant,
    FirmwareModel,
    compare_torque_words,
    run_session,
)

# ---------------------------------------------------------------------------------------------
# helpers


def run(firmware_folder, wire, out: Path, source, **options):
    """A session; a generous step timeout, so that a loaded host is not taken for silence."""
    options.setdefault("step_timeout_s", 10.0)
    return run_session(source, wire, firmware_folder / "build" / "firmware", out, **options)


def frame(wire, name: str, value: int, step: int, alive: int, *, index: int | None = None,
          crc_xor: int = 0, length: int = 8) -> can.Message:
    """A frame of the protocol, optionally damaged: other signal index, CRC, length."""
    protocol = wire.protocol
    data = bytearray(protocol.encode(name, value, step=step, alive=alive))
    if index is not None:
        data[1] = alive | index << 4
        data[0] = e2e_crc(protocol.frame(name).data_id, bytes(data[1:]))
    data[0] ^= crc_xor
    return can.Message(arbitration_id=protocol.frame(name).can_id, data=bytes(data[:length]),
                       is_extended_id=False)


def copy(message: can.Message, **changes) -> can.Message:
    fields = {"arbitration_id": message.arbitration_id, "data": bytes(message.data),
              "is_extended_id": message.is_extended_id}
    fields.update(changes)
    return can.Message(**fields)


def by_name(wire, messages: list[can.Message]) -> dict[str, can.Message]:
    names = {f.can_id: f.name for f in wire.protocol.frames}
    return {names[m.arbitration_id]: m for m in messages if m.arbitration_id in names}


def assert_both_sides_healthy(result) -> None:
    fw = result.firmware
    assert fw["returncode"] == 0 and not fw["killed"], fw
    assert fw["stopped"], f"no STOPPED line from the firmware: {fw}"
    assert int(fw["stopped"]["send_errors"]) == 0
    text = read_frames(result.logs[0])
    binary = read_frames(result.logs[1])
    total = sum(result.frames_sent.values()) + sum(result.frames_received.values())
    assert len(text) == len(binary) == total
    assert [(m.arbitration_id, bytes(m.data)) for m in text] == \
        [(m.arbitration_id, bytes(m.data)) for m in binary]


def assert_status_as_expected(result) -> int:
    """Every STATUS frame received for a step equals the model's prediction, field for field."""
    received: dict[int, list[dict]] = {}
    for entry in result.status_history:
        received.setdefault(entry["step"], []).append(entry)
    compared = 0
    for step, expected in enumerate(result.expected):
        if expected is None:
            continue
        got = received.get(step & 0xFFFF, [])
        assert [page for page, _ in expected.status] == [g["page"] for g in got], step
        for (page, fields), entry in zip(expected.status, got, strict=True):
            for f in result.protocol.status_frame.pages[page].fields:  # every field
                assert entry[f.name] == fields[f.name], (step, page, f.name, entry, fields)
                compared += 1
    return compared


# ---------------------------------------------------------------------------------------------
# the key test


def test_lockstep_adaptive_run_is_bit_identical_to_the_in_process_fixed_point_loop(
        tmp_path, firmware_folder, wire, scenario, plan, reference):
    model = FirmwareModel.with_controller(wire.protocol, scenario, plan)
    result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire), model=model)
    assert result.error is None
    assert result.steps_done == 1201 and result.answered.all()
    comparison = compare_torque_words(result.torque_words, reference["torque"])
    assert comparison["torque_identical_to_fixed_point"], comparison
    for key in ("t", "p", "pd", "q", "eps", "tau"):  # hence the very same trajectory
        assert np.array_equal(result.arrays[key], reference[key]), key
    for key, ref_key in (("q", "q_sensor"), ("delta", "delta_sensor"), ("p", "setpoint")):
        assert np.array_equal(result.input_words[key] & 0xFFFFFFFF,
                              reference[ref_key] & 0xFFFFFFFF), key
    assert [e.torque for e in result.expected] == [tuple(r) for r in reference["torque"]]
    assert assert_status_as_expected(result) > 2000  # every page, its counters bit exact
    assert result.status["fault"] == Fault.OK and result.status["saturations"] == 0
    assert result.status["rlse_resets"] > 200  # (the model's count at each page: above)
    assert sum(result.plant_rejected.values()) == 0 and result.unexpected_answers == 0
    # and the start-up and end exchanges: HELLO, IDENTITY, CONSTANTS and the 64 state words,
    # each equal to the model's (the initial state, built from the constants; the final
    # state), and the constants digest the description's both times
    words = len(wire.word_names())
    assert result.frames_sent == {"sensor_q": 2402, "sensor_delta": 1201, "setpoint": 2402,
                                  "hello": 2}
    assert result.frames_received == {"torque": 1201 * 2, "status": 1201 + 2 * 2,
                                      "dump": 2 * words}
    assert [h["constants"]["constants_digest"] for h in result.hellos] == \
        [wire.protocol.constants_digest] * 2 and wire.protocol.constants_digest != 0
    assert [h["when"] for h in result.hellos] == ["start-up", "end (after step 1200)"]
    assert result.hellos[0]["words"] == list(model.program.initial_state().flat())
    assert result.hellos[1]["words"] == list(model.state.flat())
    assert result.word_mismatches == []
    assert_both_sides_healthy(result)


# ---------------------------------------------------------------------------------------------
# bad traffic


def test_bad_traffic_is_rejected_counted_and_changes_no_torque(tmp_path, firmware_folder, wire,
                                                               scenario, reference):
    """Wrong DLC, bad CRC, stale alive counters, unknown identifiers, a wrong signal index and
    a flood of unrelated frames from a third node: each frame is rejected and counted where it
    is received, every step still completes and the torques stay bit-identical."""
    steps = 120
    third_node = can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=False)
    flood_outside_block = 0
    flood_inside_block = 0

    def tamper(step: int, frames: list[can.Message]) -> list[can.Message]:
        nonlocal flood_outside_block, flood_inside_block
        f = by_name(wire, frames)
        alive = step & 0x0F
        if step == 10:  # wrong DLC: 7 and 0 data bytes
            return [copy(f["SENSOR_Q0"], data=bytes(f["SENSOR_Q0"].data)[:7]),
                    copy(f["SETPOINT_P1"], data=b""), *frames]
        if step == 20:  # bad CRC: the CRC byte, and a payload bit under an intact CRC
            corrupted = bytearray(f["SENSOR_D0"].data)
            corrupted[5] ^= 0x10
            return [frame(wire, "SENSOR_Q1", 0, step, alive, crc_xor=0x01),
                    copy(f["SENSOR_D0"], data=bytes(corrupted)), *frames]
        if step == 30:  # stale: the same frame twice (after the step completed, and within)
            p0 = frames.index(f["SETPOINT_P0"])
            return [*frames[:p0 + 1], copy(f["SETPOINT_P0"]), *frames[p0 + 1:],
                    copy(f["SENSOR_D0"])]
        if step == 40:  # unknown identifiers inside the protocol's block
            junk = [0x112, 0x119, 0x122, 0x100, 0x130, 0x13F]
            return [can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False)
                    for i in junk] + frames
        if step == 50:  # the signal index of another frame, under a valid CRC
            return [frame(wire, "SENSOR_Q0", 0, step, alive, index=1), *frames]
        if 60 <= step < 100:  # a third node floods the bus
            for k in range(100):
                third_node.send(can.Message(arbitration_id=(0x140 + 7 * k + step) % 0x6C0 + 0x140
                                            if k % 3 else k, data=bytes([k]) * 8,
                                            is_extended_id=False))
                flood_outside_block += 1
            third_node.send(can.Message(arbitration_id=0x110, data=bytes(8),
                                        is_extended_id=True))
            third_node.send(can.Message(arbitration_id=0x111, is_remote_frame=True, dlc=8,
                                        is_extended_id=False))
            flood_outside_block += 2
            for k in range(10):
                third_node.send(can.Message(arbitration_id=0x129 + k % 7, data=bytes(8),
                                            is_extended_id=False))
                flood_inside_block += 1
        return frames

    try:
        result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire, steps),
                     tamper=tamper)
    finally:
        third_node.shutdown()
    assert result.error is None
    assert result.answered.all()
    assert np.array_equal(result.torque_words, reference["torque"][:steps])
    expected = {"BAD_DLC": 2, "BAD_CRC": 2, "ALIVE_STALE": 2,
                "UNKNOWN_ID": 6 + flood_inside_block, "BAD_INDEX": 1, "WRONG_STEP": 0,
                "ALIVE_SKIPPED": 0, "NOT_PAIRED": 0}
    assert result.firmware_rejected() == expected
    # the model sees what the plant sent, not the third node's frames
    assert {r.name: c for r, c in result.model.rx.rejected.items()} == {
        **expected, "UNKNOWN_ID": 6}
    assert result.status["steps_dropped"] == 0 and result.status["fault"] == Fault.OK
    # the plant saw the third node's frames inside the block, and nothing outside it
    assert result.plant_rejected["UNKNOWN_ID"] == flood_inside_block == 400
    assert result.frames_received["other"] == flood_inside_block
    assert flood_outside_block == 4080
    assert_both_sides_healthy(result)


def test_lost_frames_cost_their_steps_and_the_firmware_rides_through(
        tmp_path, firmware_folder, wire, scenario, plan, reference):
    """A skipped alive counter (a lost frame) costs its step and the next; a frame of an old
    step costs its step; each abandoned step is a missing period (DEGRADED, not SAFE_STATE),
    and the controller goes on, as the firmware model predicts word for word."""
    steps = 100

    def tamper(step: int, frames: list[can.Message]) -> list[can.Message]:
        f = by_name(wire, frames)
        if step == 20:  # the sender's counter jumps: as if the previous Q0 frame were lost
            q0 = frames.index(f["SENSOR_Q0"])
            frames[q0] = frame(wire, "SENSOR_Q0", int.from_bytes(f["SENSOR_Q0"].data[4:],
                                                                  "little", signed=True),
                               step, (step + 1) & 0x0F)
        if step == 60:  # a frame that carries the previous step
            q1 = frames.index(f["SENSOR_Q1"])
            frames[q1] = frame(wire, "SENSOR_Q1", 0, step - 1, step & 0x0F)
        return frames

    model = FirmwareModel.with_controller(wire.protocol, scenario, plan)
    result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire, steps),
                 tamper=tamper, model=model)
    assert result.error is None
    assert np.flatnonzero(~result.answered).tolist() == [20, 21, 60]
    assert np.array_equal(result.torque_words[:20], reference["torque"][:20])
    for step, expected in enumerate(result.expected):
        if expected is not None:
            assert tuple(result.torque_words[step]) == expected.torque, step
    assert assert_status_as_expected(result) > 0
    degraded = {(e["step"], e["missing_periods"]) for e in result.status_history
                if e["page"] == 0 and e["fault"] == Fault.DEGRADED}  # (at once, and in turn)
    assert sorted(degraded) == [(22, 2), (61, 1)]
    assert result.firmware_rejected() == {
        "BAD_DLC": 0, "BAD_CRC": 0, "ALIVE_STALE": 1, "ALIVE_SKIPPED": 1, "UNKNOWN_ID": 0,
        "BAD_INDEX": 0, "WRONG_STEP": 1, "NOT_PAIRED": 0}
    assert result.status["steps_dropped"] == 3 and result.status["fault"] == Fault.OK
    assert result.firmware["stopped"]["safe_entries"] == "0"
    assert_both_sides_healthy(result)


# ---------------------------------------------------------------------------------------------
# safe state


def drop_steps(first: int, last: int):
    def tamper(step: int, frames: list[can.Message]) -> list[can.Message]:
        return [] if first <= step <= last else frames
    return tamper


def ramp(words, left: int) -> list[int]:
    """The safe state's envelope: ``words`` (the last torque sent) times left / SAFE_RAMP_PERIODS,
    truncated toward zero (README "Faults and the safe state")."""
    from hil.firmware import SAFE_RAMP_PERIODS

    return [int(int(w) * left / SAFE_RAMP_PERIODS) for w in words]


def test_lockstep_safe_state_after_missing_periods_then_recovery(
        tmp_path, firmware_folder, wire, scenario, plan, reference):
    """Steps 30-32 never sent: at step 33 every frame is an alive gap (rejected, resynchronised),
    step 34 completes after 4 missing periods: SAFE_STATE from the third on (the count stops
    there, latched).  Step 34 (the window's first step, after 4 lost periods: at most
    SAFE_BRIDGE_PERIODS, so the controller goes on through its gap guard, not seeded) is
    answered with the controller's own torque (full authority), not step 29's torque ramped
    down; 35-39 are the 5 healthy steps, and 39 ends SAFE_STATE.  Every torque word of the
    window and after it is the model's: the host firmware computes it to the bit."""
    from hil.firmware import SAFE_RAMP_PERIODS

    steps, recover_after = 80, 5
    model = FirmwareModel.with_controller(wire.protocol, scenario, plan, recover_after)
    result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire, steps),
                 tamper=drop_steps(30, 32), recover_after=recover_after, model=model)
    assert result.error is None
    assert np.flatnonzero(~result.answered).tolist() == [30, 31, 32, 33]
    assert np.array_equal(result.torque_words[:30], reference["torque"][:30])
    safe = [e.step for e in result.expected if e is not None and e.in_safe_state]
    assert safe == list(range(34, 40))
    assert list(result.torque_words[34]) != ramp(result.torque_words[29], SAFE_RAMP_PERIODS - 1)
    assert not np.any(np.all(result.torque_words[34:40] == 0, axis=1))  # never a step to zero
    recovered = [e.step for e in result.expected if e is not None and e.recovered]
    assert recovered == [39]
    for step in range(34, steps):  # the window and the controller after it, word for word
        assert tuple(result.torque_words[step]) == result.expected[step].torque, step
    assert assert_status_as_expected(result) > 0
    state_pages = [(e["step"], Fault(e["fault"]).name, e["missing_periods"])
                   for e in result.status_history if e["page"] == 0]
    assert (34, "SAFE_STATE", 3) in state_pages
    assert result.status["fault"] == Fault.OK
    stopped = result.firmware["stopped"]
    assert (stopped["safe_entries"], stopped["recoveries"]) == ("1", "1")
    stderr = (tmp_path / "firmware.stderr").read_text()
    assert "SAFE_STATE after 3 missing periods" in stderr and "recovered after 5" in stderr
    assert_both_sides_healthy(result)


def test_safe_state_is_latched_when_recovery_is_off(tmp_path, firmware_folder, wire, scenario):
    """recover_after = 0: SAFE_STATE for good, the torque the ramp alone: step 19's torque
    (the last before the loss) down by one SAFE_RAMP_PERIODS-th a period from the entry (at
    the third missing period, that of step 22), zero from the SAFE_RAMP_PERIODS-th period
    after it on."""
    from hil.firmware import SAFE_RAMP_PERIODS

    steps = 50
    result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire, steps),
                 tamper=drop_steps(20, 22), recover_after=0)
    assert result.error is None
    assert np.any(result.torque_words[19] != 0)
    for step in range(24, steps):  # one period of the ramp gone by step 24 (missing 23)
        left = max(SAFE_RAMP_PERIODS - (step - 23), 0)
        assert list(result.torque_words[step]) == ramp(result.torque_words[19], left), step
    assert np.all(result.torque_words[23 + SAFE_RAMP_PERIODS:] == 0)
    assert result.status["fault"] == Fault.SAFE_STATE
    assert result.firmware["stopped"]["recoveries"] == "0"
    assert_both_sides_healthy(result)


def test_realtime_safe_state_when_the_plant_falls_silent(tmp_path, firmware_folder, wire,
                                                         scenario, plan):
    """Wall clock: the plant sends nothing for 10 periods (50 ms).  The firmware reports each
    missing period on STATUS page STATE at once, is in SAFE_STATE by the end of the silence,
    and answers the plant's next complete step (41) with the controller's own torque, not the
    ramp: eleven lost periods are at most SAFE_BRIDGE_PERIODS, so the gap guard bridges them
    at full authority, as the tester's model computes it from the same frames.

    Whether it also recovers within the run, or went safe once before because the host
    stalled this guest for three periods, depends on the wall clock: both are reported in the
    STOPPED line, never asserted (the lockstep test shows recovery deterministically)."""
    steps = 70
    result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire, steps),
                 mode="realtime", tamper=drop_steps(30, 39), recover_after=5,
                 model=FirmwareModel.with_controller(wire.protocol, scenario, plan, 5))
    assert result.error is None, result.error
    pages = [(e["plant_step"], Fault(e["fault"]).name, e["missing_periods"])
             for e in result.status_history if e["page"] == 0]
    reports = [(fault, missing) for _, fault, missing in pages]
    entry = reports.index(("SAFE_STATE", 3))  # the first entry, announced as it happens,
    assert reports[entry - 2: entry] == [("DEGRADED", 1), ("DEGRADED", 2)]  # after 2 missing
    during = [fault for step, fault, _ in pages if 30 <= step <= 40]
    assert during and during[-1] == "SAFE_STATE"  # the silence ends in the safe state
    assert not result.answered[30:41].any()  # 40: an alive gap on every frame
    assert result.answered[41]
    from hil.firmware import SAFE_RAMP_PERIODS
    ramps = [ramp(result.torque_words[29], left) for left in range(SAFE_RAMP_PERIODS)]
    assert list(result.torque_words[41]) not in ramps
    assert tuple(result.torque_words[41]) == result.expected[41].torque  # bridged
    assert int(result.firmware["stopped"]["safe_entries"]) >= 1
    assert result.latency_figures()["count"] == int(result.answered.sum())
    assert_both_sides_healthy(result)
    assert_end_exchange(result, wire, steps)


def assert_end_exchange(result, wire, steps: int) -> None:
    """The wall clock's end exchange, as lockstep's: HELLO answered with IDENTITY, CONSTANTS
    (the description's digest) and every state word; the words are the model's whenever
    every answer was (else the reason they are not compared is recorded)."""
    assert [h["when"] for h in result.hellos] == ["start-up", f"end (after step {steps - 1})"]
    end = result.hellos[1]
    assert end["constants"]["constants_digest"] == wire.protocol.constants_digest
    assert len(end["words"]) == len(wire.word_names())
    if end["words_not_compared"] is None:
        assert list(result.model.state.flat()) == end["words"]
        assert result.word_mismatches == []


# ---------------------------------------------------------------------------------------------
# the firmware stops answering; the plant is interrupted


@pytest.mark.parametrize("how", ["stopped", "killed"])
def test_the_plant_stops_with_a_clear_error_when_the_firmware_goes_silent(
        tmp_path, firmware_folder, wire, scenario, how):
    processes = []

    def tamper(step: int, frames: list[can.Message]) -> list[can.Message]:
        if step == 50:
            os.kill(processes[0].process.pid, signal.SIGSTOP if how == "stopped"
                    else signal.SIGKILL)
            if how == "killed":
                processes[0].process.wait()
        return frames

    result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire, 200),
                 tamper=tamper, step_timeout_s=0.3, on_firmware=processes.append)
    assert result.error_kind == "firmware-silent"
    assert "step 50: no TORQUE_0, TORQUE_1 from the firmware within 0.3 s" in result.error
    assert "last answered step 49" in result.error and "frames.log" in result.error
    if how == "stopped":
        assert "still running" in result.error
        assert result.firmware["returncode"] == 0 and result.firmware["stopped"]
    else:
        assert "ended with status -9" in result.error
    assert result.steps_done == 50 and result.answered.all()
    logged = read_frames(result.logs[0])
    assert len(logged) == len(read_frames(result.logs[1])) == \
        sum(result.frames_sent.values()) + sum(result.frames_received.values())
    last_inputs = logged[-5:]  # the unanswered step's inputs are the last frames
    assert {int.from_bytes(m.data[2:4], "little") for m in last_inputs} == {50}
    assert all(not m.is_rx for m in last_inputs)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_and_sigterm_stop_the_run_with_complete_logs(tmp_path, firmware_folder, wire,
                                                            scenario, signum):
    def tamper(step: int, frames: list[can.Message]) -> list[can.Message]:
        if step == 40:
            os.kill(os.getpid(), signum)
        return frames

    result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire, 300),
                 tamper=tamper)
    assert result.error_kind == "interrupted"
    assert signal.Signals(signum).name in result.error
    assert result.steps_done == 40
    assert_both_sides_healthy(result)
    assert signal.getsignal(signal.SIGINT) is not None  # the guard restored the handlers


# ---------------------------------------------------------------------------------------------
# the command line's run and benchmark, where the bus is


@pytest.mark.runs_readme_command("hil --mode --steps --out")
def test_cli_realtime_run_reports_latency_jitter_and_deadline_misses(tmp_path, firmware_folder,
                                                                     capsys):
    import json

    from hil.cli import hil as hil_cli

    code = hil_cli.standalone_main("hil", [
        "--mode", "realtime", "--steps", "80", "--firmware", str(firmware_folder),
        "--out", str(tmp_path), "--prepared", "--no-plots"])
    printed = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    # on the wall clock a loaded host can stall the guest for 3 periods: SAFE_STATE, zero
    # torque, and the arm may fall; that is a finding of the run, reported, not a test failure
    assert code == 0 or summary["error_kind"] == "diverged", printed
    assert "latency min/median/p99/max:" in printed and "deadline misses" in printed
    latency = summary["latency_s"]
    assert 0 < latency["min"] <= latency["median"] <= latency["p99"] <= latency["max"]
    assert isinstance(summary["deadline_misses"], int)
    assert summary["send_jitter_s"]["count"] == summary["steps"]
    assert summary["mode"] == "realtime" and summary["steps_planned"] == 80
    assert {"torque_identical_to_fixed_point", "first_mismatch", "bus_load"} <= set(summary)


def test_bench_prints_steps_per_second_and_latency(tmp_path, firmware_folder):
    from hil.session import bench_hil

    lines: list[str] = []
    figures = bench_hil(firmware_folder, tmp_path, steps=60, realtime_steps=40,
                        echo=lines.append)
    assert figures["exchange"]["steps"] == figures["closed_loop"]["steps"] == 60
    assert figures["exchange"]["identical"] is True  # recorded inputs replayed: same torques
    assert figures["exchange"]["steps_per_s"] > 0 and figures["realtime"]["latency_s"]
    assert len(lines) == 5 and "steps/s" in lines[0] and "latency" in lines[4]
    assert "Python plant" in lines[1] and "compiled plant" in lines[2]  # side by side, one run
    assert "campaign's hil case" in lines[3]
    assert figures["closed_loop_python"]["steps"] == 60
    assert figures["closed_loop_model"]["steps"] == 60
    assert figures["closed_loop_model"]["torques_as_the_model"] is True
    assert {"deadline_misses", "safe_entries", "outcome"} <= set(figures["realtime"])


def test_realtime_a_stalled_firmware_counts_the_periods_it_slept_through(
        tmp_path, firmware_folder, wire, scenario, plan):
    """Wall clock: the firmware process is stopped (SIGSTOP) just as step 40's frames go out
    and continued (SIGCONT) 150 ms later, 30 periods.  The plant waits for the answer, so the
    frames of step 40 are in the socket when the firmware runs again: it completes step 40,
    and of the 30 periods due, the first had that step and the other 29 had none: they are
    missing periods (it answered nothing in them), so it is in SAFE_STATE at once, announces
    it on STATUS page STATE, and recovers later by the usual rule.  (A firmware that did not
    count the periods it slept through, as before, stayed OK.)"""
    steps, stall_s = 120, 0.15
    processes = []

    def tamper(step, frames):
        if step == 40:
            pid = processes[0].process.pid
            os.kill(pid, signal.SIGSTOP)
            threading.Timer(stall_s, os.kill, (pid, signal.SIGCONT)).start()
        return frames

    result = run(firmware_folder, wire, tmp_path, ClosedLoopPlant(scenario, wire, steps),
                 mode="realtime", tamper=tamper, recover_after=5,
                 on_firmware=processes.append,
                 model=FirmwareModel.with_controller(wire.protocol, scenario, plan, 5))
    assert result.error is None or result.error_kind == "diverged", result.error
    stopped = result.firmware["stopped"]
    assert int(stopped["overruns"]) >= 3 and int(stopped["safe_entries"]) >= 1
    pages = [(e["plant_step"], Fault(e["fault"]).name) for e in result.status_history
             if e["page"] == 0]
    # announced as the stall ends: received while the plant waits for step 40's answer, or
    # just after it (the answer and the pages leave in one wall-clock period, in either order)
    assert ("SAFE_STATE" in {fault for step, fault in pages if step in (40, 41)}), pages[30:60]
    assert "SAFE_STATE after 3 missing periods" in (tmp_path / "firmware.stderr").read_text()
    assert_both_sides_healthy(result)
    if result.error is None:
        # zero torque after the stall where the model, which never saw it, computed: the end
        # exchange happens, its words are recorded and not compared, saying why
        assert_end_exchange(result, wire, steps)
        assert result.hellos[1]["words_not_compared"].startswith("the firmware's answer to "
                                                                 "step ")


def test_mismatched_peers_refuse_each_other_every_time(tmp_path, firmware_folder, wire,
                                                       scenario):
    """Two configurations that differ only in the arm description behind the digest (same
    sizes and Q formats, so the same data IDs: the old 5-bit tag could not tell them apart).
    The plant's session refuses the firmware (its IDENTITY page names both digests) before
    sending a data frame; the firmware, greeted with the other digest, refuses all 100 data
    frames of 20 steps (NOT_PAIRED, no torque), and answers once greeted with its own."""
    from codegen.protocol import ID_HELLO, ID_STATUS, PeerMismatch, check_peer_digest
    from hil.firmware import FirmwareProcess
    from hil.session import MismatchedPeer, WireFormat  # noqa: F401 (named in the docstring)

    p = wire.protocol
    other = WireFormat.of_sizes(p.n, p.m, p.endpoint_frac, p.torque_frac,
                                {"arm": "another arm", "n": p.n, "m": p.m})
    assert other.protocol.config_tag == p.config_tag
    assert other.protocol.config_digest != p.config_digest
    result = run(firmware_folder, other, tmp_path / "plant",
                 ClosedLoopPlant(scenario, other, 20))
    assert result.error_kind == "mismatched-peer" and result.steps_done == 0
    assert (f"0x{p.config_digest:08X}, this side 0x{other.protocol.config_digest:08X}"
            in result.error)
    assert result.frames_sent == {"hello": 1}  # not one data frame

    firmware = FirmwareProcess(firmware_folder / "build" / "firmware", "vcan0",
                               tmp_path / "firmware")
    with firmware, can.Bus(interface="socketcan", channel="vcan0",
                           receive_own_messages=False) as bus:
        def exchange(frames, seconds=0.3):
            for can_id, data in frames:
                bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            got, give_up = [], time.monotonic() + seconds
            while (left := give_up - time.monotonic()) > 0:
                m = bus.recv(left)
                if m is not None:
                    got.append(m)
            return got

        def steps(first, count, plant):
            return [f for k in range(first, first + count) for f in plant.encode_inputs(
                [0] * p.n, [0] * p.m, [0] * p.n, step=k, alive=k & 0x0F)]

        got = exchange([(ID_HELLO, other.protocol.encode_hello())])
        identity = p.decode(ID_STATUS, bytes(got[0].data)).fields
        with pytest.raises(PeerMismatch):
            check_peer_digest(other.protocol, identity)
        refused = exchange(steps(0, 20, other.protocol))
        assert not [m for m in refused if m.arbitration_id < 0x110]  # no torque at all
        exchange([(ID_HELLO, p.encode_hello())])
        answered = exchange(steps(20, 10, p), seconds=1.0)
    torque = [m for m in answered if m.arbitration_id < 0x110]
    assert len(torque) == 10 * p.n
    pages = {d.index: d.fields for d in (p.decode(ID_STATUS, bytes(m.data)) for m in answered
                                         if m.arbitration_id == ID_STATUS)}
    assert pages[9]["rej_not_paired"] == 100 and pages[9]["hellos"] == 2
