"""Host-in-the-loop over real SocketCAN: the generated firmware against the Python plant.

The tests that need the bus (tests/hil_guest/) run where the bus is: natively when this kernel
has CAN and vcan0, otherwise inside ONE User-Mode Linux guest boot (hil.bus.run_on_bus), as a
pytest run of their own whose exit status and JUnit report are checked here, so none is skipped
for lack of a bus.  ``flexarm hil`` itself is run as a user runs it: it finds the bus and, on
this kind of machine, boots the guest by itself.  The rest (logs read by other tools, replay,
the firmware process's errors, signals) needs no bus.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from ctrl_c import ctrl_c_when

from codegen.protocol import describe_protocol
from hil.bus import choose_bus, run_on_bus
from hil.firmware import FirmwareError, FirmwareProcess
from hil.firmware_build import prepare_firmware
from hil.logs import BLF_COMPRESSION, FrameLog, Interrupted, SignalGuard, read_frames
from hil.results import RUN_KEYS
from hil.session import WireFormat, compare_torque_words
from reference.metrics import PAPER_TRACKING

REPO = Path(__file__).resolve().parents[1]
GOLDEN_PLAN = REPO / "tests" / "golden" / "paper-two-link" / "plan.json"
PYTHON = sys.executable
GUEST_SUITE = REPO / "tests" / "hil_guest"


def _guest_tests() -> int:
    """The tests in tests/hil_guest as pytest collects them here, all of which must pass."""
    done = subprocess.run(
        [PYTHON, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         str(GUEST_SUITE)], cwd=REPO, env=dict(os.environ, FLEXARM_HIL_GUEST="1"),
        capture_output=True, text=True, timeout=120)
    ids = [line for line in done.stdout.splitlines() if "::" in line]
    assert done.returncode == 0 and ids, done.stdout + done.stderr
    return len(ids)


RUN_TIMEOUT_S = 600


@pytest.fixture(scope="module")
def firmware(golden_host_firmware) -> Path:
    """The paper arm's host firmware, generated with the golden plan and built (once a
    session: tests/conftest.py); a test that changes it works on a copy."""
    return golden_host_firmware


@pytest.fixture(scope="module")
def cli_process(firmware, tmp_path_factory):
    """``flexarm hil --case adaptive`` (lockstep, 1,201 steps), run as a user runs it."""
    out = tmp_path_factory.mktemp("hil")
    process = subprocess.Popen(
        [PYTHON, "-m", "hil.cli.hil", "--case", "adaptive", "--firmware", str(firmware),
         "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    yield process, out
    if process.poll() is None:
        process.kill()
        process.wait()


@pytest.fixture(scope="module", autouse=True)
def _cli_run_beside_the_guest_suite(cli_process):
    """Starts the command before the first test, so that its guest and the suite's run side
    by side (each guest has its own vcan0)."""
    yield


@pytest.fixture(scope="module")
def cli_run(cli_process) -> tuple[subprocess.CompletedProcess, Path]:
    process, out = cli_process
    stdout, stderr = process.communicate(timeout=RUN_TIMEOUT_S)
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr), out


# ---------------------------------------------------------------------------------------------
# on the bus


def test_the_hil_tests_run_on_the_bus_and_pass(firmware, tmp_path, request):
    report = tmp_path / "junit.xml"
    env = dict(os.environ, FLEXARM_HIL_GUEST="1", FLEXARM_HIL_FIRMWARE=str(firmware))
    if shutil.which("arm-none-eabi-gcc"):  # built once here, not again inside the guest
        env["FLEXARM_HIL_M4_FIRMWARE"] = str(request.getfixturevalue("golden_m4_firmware"))
    choice, done = run_on_bus(
        [PYTHON, "-m", "pytest", str(GUEST_SUITE), "-q", "-p", "no:cacheprovider",
         f"--junitxml={report}", f"--basetemp={tmp_path / 'guest'}"],
        env=env, cwd=REPO, timeout=RUN_TIMEOUT_S)
    output = done.stdout.decode(errors="replace") + done.stderr.decode(errors="replace")
    assert done.returncode == 0, f"{choice.describe()}\n{output}"
    suite = ElementTree.parse(report).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    counts = {key: int(suite.get(key)) for key in ("tests", "failures", "errors", "skipped")}
    assert counts == {"tests": _guest_tests(), "failures": 0, "errors": 0, "skipped": 0}, output


def test_flexarm_hil_lockstep_equals_the_fixed_point_loop_bit_for_bit(cli_run, firmware):
    done, out = cli_run
    assert done.returncode == 0, done.stdout + done.stderr
    if choose_bus().path == "uml":
        assert "bus: using User-Mode Linux guest" in done.stdout
    assert "torque words vs in-process fixed point (1201 steps): identical" in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["torque_identical_to_fixed_point"] is True
    assert summary["first_mismatch"] is None and summary["steps_compared"] == 1201
    assert summary["steps"] == summary["steps_answered"] == 1201
    # the steps, and the start-up and end exchanges (HELLO; IDENTITY, CONSTANTS and every
    # state word)
    words = len(WireFormat.of_firmware(firmware).word_names())
    assert summary["frames_sent"]["total"] == 1201 * 5 + 2
    assert summary["frames_received"] == {"total": 1201 * 3 + 2 * 2 + 2 * words,
                                          "torque": 2402, "status": 1201 + 2 * 2,
                                          "dump": 2 * words}
    assert summary["word_mismatches"] == []
    assert [e["when"] for e in summary["start_up_exchanges"]] == ["start-up",
                                                                  "end (after step 1200)"]
    for side in ("firmware", "firmware_expected", "plant"):
        assert sum(summary["rejected_frames"][side].values()) == 0, side
    # 7 data frames and a status frame of 135 bits (worst-case stuffing) per 5 ms at 1 Mbit/s
    assert summary["bus_load"]["worst_fraction"] == pytest.approx(8 * 135 / 5000)
    measured = summary["bus_load_measured"]     # its own frames, real stuffing: below the bound
    # every logged frame: the steps and the start-up and end exchanges
    exchange = 1 + 2 + words                    # HELLO, IDENTITY, CONSTANTS, the DUMP
    assert measured["frames"] == 1201 * 8 + 2 * exchange and measured["periods"] == 1201
    # the exchanges measured apart (no step runs during them), each under its own bound; the
    # control periods, busiest one included, under the step bound
    assert measured["exchanges"] == 2 and measured["exchange_max_frames"] == exchange
    assert summary["bus_load"]["exchange_bits"] == exchange * 135
    assert 0 < measured["exchange_max_bits"] <= exchange * 135
    assert 0.16 < measured["mean_fraction"] <= measured["max_fraction"] < 8 * 135 / 5000
    assert summary["firmware_status"]["fault_name"] == "OK"
    assert summary["firmware"]["returncode"] == 0 and summary["firmware"]["stopped"]
    assert summary["latency_s"] is None or summary["mode"] == "lockstep"
    assert summary["bus"] in ("native", "ip-link", "uml")
    with np.load(out / "hil.npz") as run:
        assert set(RUN_KEYS) <= set(run.files)
        assert {"torque_words", "answered", "q_words", "delta_words", "p_words"} <= set(run.files)
        assert run["t"].shape == (1201,) and run["torque_words"].shape == (1201, 2)
        on_path = run["t"] <= 4.0 + 1e-9                  # the circle, 0-4 s; radius 0.2 m
        worst_ex = 100 * np.max(np.abs(run["pd"][on_path, 0] - run["p"][on_path, 0])) / 0.2
    # the summary's figure is the run's own worst x error, within the paper's 2 % (Section 5)
    assert summary["metrics"]["max_ex_percent"] == pytest.approx(worst_ex, rel=1e-12)
    assert 0 < worst_ex < PAPER_TRACKING["adaptive"][0]
    for name in ("frames.log", "frames.blf", "frames.dbc", "firmware.stdout", "firmware.stderr",
                 "hil.png", "hil-vs-fixed.png"):
        assert (out / name).is_file(), name
    assert (out / "firmware.stdout").read_text().startswith("READY interface=vcan0")


THREE_LINK_STEPS = 200


@pytest.mark.runs_readme_command("hil --arm --steps")
def test_flexarm_hil_runs_the_shipped_law_on_the_three_link_arm(tmp_path):
    """``flexarm hil --arm three-link-two-flexible``: the shipped law (the default) proposed,
    generated, built and run over the bus; every torque word equals the in-process
    fixed-point loop of the same law and every word the firmware exposes (state words at
    start-up and end, every STATUS page) equals the tester's model of it."""
    out = tmp_path / "hil"
    done = subprocess.run([PYTHON, "-m", "hil.cli.hil", "--arm", "three-link-two-flexible",
                           "--steps", str(THREE_LINK_STEPS), "--no-plots", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "plan: proposing one for the shipped law (physical)" in done.stdout
    assert (f"torque words vs in-process fixed point ({THREE_LINK_STEPS} steps): identical"
            in done.stdout), done.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["adaptation"] == "physical" and summary["arm"] == "three-link-two-flexible"
    assert summary["steps"] == summary["steps_answered"] == THREE_LINK_STEPS
    assert summary["word_mismatches"] == []
    words = len(WireFormat.of_firmware(out / "firmware").word_names())
    exchanges = summary["start_up_exchanges"]
    assert [e["state_words"] for e in exchanges] == [words, words] and words > 0
    assert all(e["words_not_compared"] is None for e in exchanges)
    assert summary["firmware_status"]["fault_name"] == "OK"
    assert summary["firmware_status"]["saturations"] == 0
    with np.load(out / "hil.npz") as run:
        assert run["torque_words"].shape == (THREE_LINK_STEPS, 3)
    print(f"three-link shipped law over HIL, {THREE_LINK_STEPS} steps: max e_x "
          f"{summary['metrics']['max_ex_percent']:.2f} %, e_y "
          f"{summary['metrics']['max_ey_percent']:.2f} % of the radius")


def test_flexarm_hil_refuses_a_plan_of_another_law(tmp_path):
    """The golden plan is the paper's law's: asking for the shipped law with it is a bad
    input (one line naming the plan, exit 2), never a silent rebuild."""
    done = subprocess.run([PYTHON, "-m", "hil.cli.hil", "--plan", str(GOLDEN_PLAN),
                           "--adaptation", "physical", "--out", str(tmp_path / "x")], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip().count("\n") == 0
    assert str(GOLDEN_PLAN) in done.stderr and "adaptation paper" in done.stderr
    assert not (tmp_path / "x" / "firmware").exists()


def test_flexarm_hil_rejects_bad_input_before_building(tmp_path):
    done = subprocess.run([PYTHON, "-m", "hil.cli.hil", "--steps", "0", "--out", str(tmp_path)],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "--steps must be >= 1" in done.stderr and not (tmp_path / "firmware").exists()


def test_ctrl_c_on_flexarm_hil_stops_the_run_with_complete_logs(firmware, tmp_path):
    """Ctrl-C reaches the host process; it asks the run (in the guest here) to stop, which
    closes the logs and writes the summary; exit status 130."""
    out = tmp_path / "interrupted"
    log = out / "frames.log"
    done = ctrl_c_when([PYTHON, "-m", "hil.cli.hil", "--firmware", str(firmware), "--out",
                        str(out), "--no-plots", "--steps", "20000"],  # longer than the wait
                       lambda: log.is_file() and log.stat().st_size > 0,  # every 64 steps
                       cwd=REPO, wait_s=120, stop_s=120)
    assert done.returncode == 130, done.stdout + done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["error_kind"] == "interrupted" and "SIGINT" in summary["error"]
    assert 0 < summary["steps"] < summary["steps_planned"] == 20000
    assert summary["torque_identical_to_fixed_point"] is False
    assert summary["identical_steps"] == summary["steps"]  # identical as far as it went
    frames = summary["frames_sent"]["total"] + summary["frames_received"]["total"]
    assert len(read_frames(out / "frames.log")) == len(read_frames(out / "frames.blf")) == frames
    assert summary["firmware"]["returncode"] == 0 and summary["firmware"]["stopped"]


# ---------------------------------------------------------------------------------------------
# the logs, read by other tools; replay


def test_the_logs_hold_every_frame_and_other_tools_read_them(cli_run, firmware):
    _, out = cli_run
    text, binary = read_frames(out / "frames.log"), read_frames(out / "frames.blf")
    words = len(WireFormat.of_firmware(firmware).word_names())
    assert len(text) == len(binary) == 1201 * 8 + 2 * (1 + 2 + words)
    assert [(m.arbitration_id, bytes(m.data), m.is_rx) for m in text] == \
        [(m.arbitration_id, bytes(m.data), m.is_rx) for m in binary]
    assert sum(not m.is_rx for m in text) == 1201 * 5 + 2  # direction kept: T sent, R received
    database = cantools.database.load_file(str(out / "frames.dbc"))
    # HELLO, IDENTITY, CONSTANTS, DUMP
    assert [m.arbitration_id for m in text[:4]] == [0x128, 0x130, 0x130, 0x131]
    assert database.decode_message(0x130, bytes(text[1].data))["page"] == "IDENTITY"
    assert database.decode_message(0x130, bytes(text[2].data))["page"] == "CONSTANTS"
    steps = text[3 + words:]  # after the start-up exchange
    decoded = [database.decode_message(m.arbitration_id, bytes(m.data)) for m in steps[:16]]
    assert decoded[4]["p1"] == pytest.approx(0.0, abs=1e-4)
    assert {"tau0", "step", "alive", "crc"} <= set(decoded[5])
    assert decoded[7]["page"] == "STATE" and decoded[7]["fault"] == "WAITING"
    shown = subprocess.run([PYTHON, "-m", "cantools", "decode", str(out / "frames.dbc")],
                           stdin=open(out / "frames.log"), capture_output=True, text=True,
                           timeout=120)
    assert shown.returncode == 0, shown.stderr
    for named in ("SENSOR_Q0(", "SENSOR_D0(", "SETPOINT_P1(", "TORQUE_1(", "tau0: ", " N m",
                  "q0: ", " rad", "STATUS(", "page: STATE", "fault: OK", "page: CONFIG",
                  "torque_frac: 22"):
        assert named in shown.stdout, named


def test_replay_reproduces_every_logged_sensor_frame(cli_run, tmp_path):
    _, out = cli_run
    done = subprocess.run([PYTHON, "-m", "hil.cli.replay", str(out / "frames.blf"), "--out",
                           str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1201 logged torque sets" in done.stdout
    assert "reproduced bit for bit: 1201 of 1201 complete steps" in done.stdout
    assert "torque Q9.22 (from the log's STATUS CONFIG page)" in done.stdout
    with np.load(tmp_path / "replay.npz") as replayed, np.load(out / "hil.npz") as run:
        for key in RUN_KEYS:
            assert np.array_equal(replayed[key], run[key]), key
    assert (tmp_path / "replay.png").is_file()


def test_replay_finds_the_first_step_a_changed_torque_frame_moves(cli_run, tmp_path):
    """One torque set of the log re-encoded (valid CRC) with other values: the replayed plant
    leaves the logged sensor frames at the next step, and replay says so."""
    _, out = cli_run
    frames = read_frames(out / "frames.log")
    protocol = describe_protocol(2, 1, endpoint_frac=30, torque_frac=22)
    changed = tmp_path / "changed.log"
    with can.io.CanutilsLogWriter(changed) as writer:
        for message in frames:
            data = bytes(message.data)
            if message.arbitration_id == 0x100 and int.from_bytes(data[2:4], "little") == 600:
                value = int.from_bytes(data[4:], "little", signed=True) + 4096
                data = protocol.encode("TORQUE_0", value, step=600, alive=data[1] & 0x0F)
            writer.on_message_received(can.Message(
                timestamp=message.timestamp, arbitration_id=message.arbitration_id, data=data,
                is_extended_id=False, is_rx=message.is_rx, channel="vcan0"))
    done = subprocess.run([PYTHON, "-m", "hil.cli.replay", str(changed), "--no-plots"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "601 of 1201 complete steps" in done.stdout
    assert "first difference: {'step': 601" in done.stdout


def test_frame_log_is_complete_after_an_error(tmp_path):
    with pytest.raises(RuntimeError, match="boom"):
        with FrameLog(tmp_path, channel="vcan0") as log:
            for k in range(300):
                log.sent(can.Message(timestamp=1.0 + k, arbitration_id=0x110,
                                     data=bytes([k % 256]) * 8, is_extended_id=False))
                log.received(can.Message(timestamp=1.5 + k, arbitration_id=0x100, data=bytes(8),
                                         is_extended_id=False))
            raise RuntimeError("boom")
    for path in (tmp_path / "frames.log", tmp_path / "frames.blf"):
        frames = read_frames(path)
        assert len(frames) == 600, path
        assert [m.is_rx for m in frames[:2]] == [False, True]
        assert frames[-2].data == bytes([299 % 256]) * 8
    with FrameLog(tmp_path, "asc-run", binary="asc") as log:
        log.sent(can.Message(timestamp=2.0, arbitration_id=0x111, data=bytes(8),
                             is_extended_id=False))
    assert len(read_frames(tmp_path / "asc-run.asc")) == 1
    with pytest.raises(ValueError, match="not one of"):
        FrameLog(tmp_path, binary="mf4")


@pytest.mark.parametrize("binary", ["blf", "asc"])
def test_frame_log_writes_the_bytes_python_cans_writers_write(tmp_path, binary):
    """FrameLog hands the binary writer the channel number it would derive itself: the files
    are byte for byte those of python-can's writers fed each frame directly (the oracle)."""
    frames = [can.Message(timestamp=1.7e9 + k / 8, arbitration_id=0x100 + k % 7,
                          data=bytes([k % 256, 255 - k % 256]) * 4, is_extended_id=False,
                          channel=("vcan0", "vcan3", None, "can")[k % 4], is_rx=bool(k % 2))
              for k in range(400)]
    with FrameLog(tmp_path / "ours", channel="vcan0", binary=binary) as log:
        for k in range(0, len(frames), 5):
            log.received_all(frames[k:k + 5]) if frames[k].is_rx else log.sent_all(frames[k:k + 5])
    assert [m.channel for m in frames[:4]] == ["vcan0", "vcan3", None, "can"]  # left as given
    (tmp_path / "direct").mkdir()
    writers = [can.io.CanutilsLogWriter(tmp_path / "direct" / "frames.log", channel="vcan0"),
               can.io.BLFWriter(tmp_path / "direct" / "frames.blf", channel=1,
                                compression_level=BLF_COMPRESSION) if binary == "blf"
               else can.io.ASCWriter(tmp_path / "direct" / "frames.asc", channel=1)]
    for message in frames:
        for writer in writers:
            writer.on_message_received(message)
    for writer in writers:
        writer.stop()
    for name in ("frames.log", f"frames.{binary}"):
        ours, direct = ((tmp_path / d / name).read_bytes() for d in ("ours", "direct"))
        if binary == "asc" and name.endswith(".asc"):  # its header names the hour of writing
            ours, direct = (b.split(b"\n", 1)[1] for b in (ours, direct))
        assert ours == direct, name


def test_signal_guard_never_interrupts_a_log_write(tmp_path):
    before = signal.getsignal(signal.SIGINT)
    finished_write = False
    with pytest.raises(Interrupted) as caught:
        with SignalGuard() as guard:
            with guard.critical():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.01)
                finished_write = True  # the handler ran, but raised nothing yet
    assert finished_write and caught.value.signum == signal.SIGTERM
    assert isinstance(caught.value, KeyboardInterrupt)
    assert signal.getsignal(signal.SIGINT) is before
    with pytest.raises(Interrupted):  # outside a write: at once
        with SignalGuard():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)


# ---------------------------------------------------------------------------------------------
# the firmware process


def fake_firmware(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "fake-firmware"
    path.write_text("#!/bin/sh\n" + textwrap.dedent(body))
    path.chmod(0o755)
    return path


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def test_firmware_that_cannot_open_its_interface_is_reported_with_its_stderr(firmware,
                                                                             tmp_path):
    process = FirmwareProcess(firmware / "build" / "firmware", "nosuchcan9", tmp_path)
    with pytest.raises(FirmwareError) as caught:
        process.start()
    message = str(caught.value)
    assert "ended with status 1 before READY" in message and "firmware.stderr" in message
    assert "socket(PF_CAN)" in message or "interface nosuchcan9" in message
    assert not process.alive()


def test_firmware_without_ready_line_is_killed_after_the_timeout(tmp_path):
    process = FirmwareProcess(fake_firmware(tmp_path, "exec sleep 30\n"), "vcan0", tmp_path,
                              ready_timeout_s=0.3)
    started = time.monotonic()
    with pytest.raises(FirmwareError, match="no READY line within 0.3 s"):
        process.start()
    assert time.monotonic() - started < 3
    assert not alive(process.process.pid)


def test_firmware_is_stopped_with_sigterm_then_killed(tmp_path):
    polite = fake_firmware(tmp_path, """\
        trap 'echo "STOPPED steps=0 fault=0"; exit 0' TERM
        echo "READY interface=$2 n=2 m=1"
        while true; do sleep 0.05; done
        """)
    with FirmwareProcess(polite, "vcan0", tmp_path, name="polite") as process:
        assert process.ready == {"interface": "vcan0", "n": "2", "m": "1"}
    assert process.returncode == 0 and process.stopped == {"steps": "0", "fault": "0"}
    assert not process.killed
    stubborn = fake_firmware(tmp_path, """\
        trap '' TERM
        echo READY
        while true; do sleep 0.05; done
        """)
    process = FirmwareProcess(stubborn, "vcan0", tmp_path, stop_timeout_s=0.3, name="stubborn")
    with pytest.raises(ZeroDivisionError):
        with process:
            1 / 0  # noqa: B018 - an error inside the block stops the firmware too
    assert process.killed and process.returncode == -signal.SIGKILL
    assert not alive(process.process.pid)


def test_prepare_firmware_reuses_an_unchanged_build(firmware):
    executable = firmware / "build" / "firmware"
    before = executable.stat().st_mtime_ns
    lines: list[str] = []
    folder, plan = prepare_firmware("paper-two-link", firmware, GOLDEN_PLAN, echo=lines.append)
    assert folder == firmware and executable.stat().st_mtime_ns == before
    assert any("reusing the build" in line for line in lines)
    assert plan.fracs()["torque"] == 22


def _patch_constant(folder: Path, name: str = "THETA_C0",
                    source: str = "core/ctrl_constants.h") -> tuple[int, int]:
    """Adds 1 LSB to the first word of the int32 constant array ``name`` inside the built
    binary (the bytes of its words, as ``source`` gives them, everywhere the compiler put
    them: THETA_C0 stands twice, as the array and as the initial state's copy); (old, new)."""
    import re

    header = (folder / source).read_text()
    values = [int(v) for v in re.search(rf"{name}\[\w+\] = \{{([^}}]*)\}}",
                                        header).group(1).split(",")]
    pattern = struct.pack(f"<{len(values)}i", *values)
    executable = folder / "build" / "firmware"
    binary = executable.read_bytes()
    assert binary.count(pattern) >= 1
    patched = struct.pack(f"<{len(values)}i", values[0] + 1, *values[1:])
    executable.write_bytes(binary.replace(pattern, patched))
    return values[0], values[0] + 1


def test_a_reused_build_is_checked_by_the_binary_s_own_digest(firmware, tmp_path):
    copy = tmp_path / "firmware"
    shutil.copytree(firmware, copy)
    old, _ = _patch_constant(copy, "THETA_C0")
    lines: list[str] = []
    prepare_firmware("paper-two-link", copy, GOLDEN_PLAN, echo=lines.append)
    assert any("is not the binary built from these sources" in line for line in lines), lines
    rebuilt = (copy / "build" / "firmware").read_bytes()
    assert struct.pack("<i", old) in rebuilt and struct.pack("<i", old + 1) not in rebuilt
    stamp = (copy / "build" / "firmware.sha256").read_text()
    assert stamp.split()[0] == hashlib.sha256(rebuilt).hexdigest()
    lines.clear()
    prepare_firmware("paper-two-link", copy, GOLDEN_PLAN, echo=lines.append)  # now reused
    assert any("reusing the build" in line for line in lines), lines


def _run_patched(firmware: Path, tmp_path: Path, name: str,
                 source: str = "core/ctrl_constants.h"):
    """``flexarm hil`` on a copy of ``firmware`` whose constant ``name`` (an array of
    ``source``) is 1 LSB off in the binary, the recorded binary digest made to match (a binary
    that is not what its sources say: a toolchain fault, a flipped bit in storage); (old, new,
    process, out folder)."""
    copy = tmp_path / "firmware"
    shutil.copytree(firmware, copy)
    old, new = _patch_constant(copy, name, source)
    return old, new, *_run_with_recorded_digest(copy, tmp_path)


def _run_with_recorded_digest(copy: Path, tmp_path: Path):
    """``flexarm hil --firmware copy`` with the binary's digest recorded as built from these
    sources; (process, out folder)."""
    executable = copy / "build" / "firmware"
    digest = hashlib.sha256(executable.read_bytes()).hexdigest()
    (copy / "build" / "firmware.sha256").write_text(f"{digest}  firmware\n")
    out = tmp_path / "hil"
    done = subprocess.run([PYTHON, "-m", "hil.cli.hil", "--firmware", str(copy), "--out",
                           str(out), "--steps", "40", "--no-plots"], cwd=REPO,
                          capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    return done, out


CONSTANTS_REFUSED = ("start-up: firmware: constants digest 0x", ", the description's 0x",
                     ": a constant of the binary is not the one its intermediate.json gives")


def test_flexarm_hil_names_a_constant_changed_by_one_lsb_in_the_binary(firmware, tmp_path):
    """THETA_C0[0] + 1 LSB in the binary: its constants digest (STATUS page CONSTANTS) is not
    the description's, so the plant refuses the peer before any data frame, and the first
    words of the start-up exchange, the initial state, differ from the model's: ``flexarm
    hil`` exits 1 naming both.  (No torque word needs to move for it.)"""
    old, new, done, out = _run_patched(firmware, tmp_path, "THETA_C0")
    assert done.returncode == 1, done.stdout + done.stderr
    assert "reusing the build" in done.stdout
    assert all(part in done.stderr for part in CONSTANTS_REFUSED), done.stderr
    assert (f"start-up: state word theta_c[0] (DUMP index 9): firmware {new}, model {old}"
            in done.stderr), done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["word_mismatches"][0].startswith("start-up: state word theta_c[0]")
    assert summary["error_kind"] == "mismatched-peer" and summary["steps"] == 0


def test_flexarm_hil_refuses_a_constant_that_never_enters_the_state(firmware, tmp_path):
    """TORQUE_LIMIT[0] + 1 LSB: no state word moves (the limit only acts when a torque
    saturates), only the constants digest shows it: refused at start-up, exit 1."""
    _, _, done, out = _run_patched(firmware, tmp_path, "TORQUE_LIMIT")
    assert done.returncode == 1, done.stdout + done.stderr
    assert all(part in done.stderr for part in CONSTANTS_REFUSED), done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["word_mismatches"] == [] and summary["error_kind"] == "mismatched-peer"


def test_flexarm_hil_refuses_one_lsb_of_a_trig_table(firmware, tmp_path):
    """TRIG_TABLE[0] (static in trig.c) + 1 LSB in the binary: the sine moves by far less than
    an LSB of any state word at step 0, but the constants digest covers trig.c's tables:
    refused at start-up, exit 1."""
    old, new, done, out = _run_patched(firmware, tmp_path, "TRIG_TABLE", "core/trig.c")
    assert done.returncode == 1, done.stdout + done.stderr
    assert "reusing the build" in done.stdout
    assert all(part in done.stderr for part in CONSTANTS_REFUSED), done.stderr
    assert json.loads((out / "summary.json").read_text())["error_kind"] == "mismatched-peer"


def test_flexarm_hil_refuses_one_lsb_of_a_protocol_macro(firmware, tmp_path):
    """A binary built with PROTOCOL_SAFE_AFTER_MISSING + 1 (a macro that shows only when
    periods are missed) from sources that then say otherwise: its CONSTANTS page digests
    every protocol macro, so the plant refuses it at start-up, exit 1."""
    import re

    from codegen.build import build

    copy = tmp_path / "firmware"
    shutil.copytree(firmware, copy)
    header = copy / "protocol" / "can_protocol.h"
    text = header.read_text()
    found = re.search(r"#define PROTOCOL_SAFE_AFTER_MISSING \((\d+)u\)", text)
    header.write_text(text[:found.start(1)] + str(int(found.group(1)) + 1) + text[found.end(1):])
    build(copy)
    header.write_text(text)
    done, out = _run_with_recorded_digest(copy, tmp_path)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "reusing the build" in done.stdout
    assert all(part in done.stderr for part in CONSTANTS_REFUSED), done.stderr
    assert json.loads((out / "summary.json").read_text())["error_kind"] == "mismatched-peer"


# ---------------------------------------------------------------------------------------------
# comparison, bus provisioning


def test_compare_torque_words_names_the_first_mismatch():
    fixed = np.arange(20).reshape(10, 2)
    assert compare_torque_words(fixed, fixed)["torque_identical_to_fixed_point"] is True
    changed = fixed.copy()
    changed[6, 1] += 1
    changed[8, 0] -= 1
    result = compare_torque_words(changed, fixed)
    assert result["torque_identical_to_fixed_point"] is False
    assert result["first_mismatch"] == {"step": 6, "joint": 1, "hil_word": 14,
                                        "fixed_point_word": 13, "steps_differing": 2}
    short = compare_torque_words(fixed[:4], fixed)
    assert short["torque_identical_to_fixed_point"] is False
    assert short["first_mismatch"]["step"] == 4


def test_vcan_up_says_which_path_hil_runs_will_take():
    done = subprocess.run([PYTHON, "-m", "hil.cli.vcan", "up", "--no-create"], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    choice = choose_bus(allow_create=False)
    expected = {"native": "vcan0: ready", "ip-link": "created with ip link",
                "uml": "the User-Mode Linux guest will be used"}[choice.path]
    assert expected in done.stdout


@pytest.mark.runs_readme_command("vcan run")
def test_vcan_run_runs_the_command_where_vcan0_is_and_returns_its_status():
    done = subprocess.run([PYTHON, "-m", "hil.cli.vcan", "run", "--", "sh", "-c",
                           "ip link show vcan0 && exit 3"], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 3, done.stderr
    assert "vcan0:" in done.stdout and "UP" in done.stdout
