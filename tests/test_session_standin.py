"""The whole tester (hil/session: encoding, the exchange, the model, the frame logs, the plant)
against the in-process stand-in firmware (hil/session/standin.py), no bus: the torque words are
the in-process fixed-point closed loop's, every STATUS page and state word is the model's, and
both logs hold every frame sent and received, in order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from codegen.protocol import ID_STATUS
from hil.firmware_build import prepare_firmware
from hil.logs import read_frames
from hil.session.comparison import fixed_point_reference
from hil.session.model import FirmwareModel
from hil.session.run import run_session
from hil.session.sources import ClosedLoopPlant
from hil.session.standin import StandIn
from hil.session.wire import WireFormat
from reference.cases import Scenario

STEPS = 150


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    folder, plan = prepare_firmware("paper-two-link",
                                    tmp_path_factory.mktemp("standin") / "firmware", None,
                                    echo=lambda _: None)
    scenario = Scenario.load()
    return WireFormat.of_firmware(folder), scenario, plan


def _run(setup, out: Path, *, tester_model: bool, binary_log: str = "blf"):
    wire, scenario, plan = setup
    firmware = StandIn(wire.protocol, FirmwareModel.with_controller(wire.protocol, scenario,
                                                                    plan))
    model = FirmwareModel.with_controller(wire.protocol, scenario, plan) if tester_model \
        else None
    result = run_session(ClosedLoopPlant(scenario, wire, STEPS), wire, Path("stand-in"), out,
                         node=firmware.node, link=firmware.link, interface="virtual",
                         batch=False, model=model, binary_log=binary_log)
    return result, firmware


@pytest.mark.parametrize("tester_model", [False, True])
def test_stand_in_closed_loop_is_the_fixed_point_loop(setup, tmp_path, tester_model):
    wire, scenario, plan = setup
    result, firmware = _run(setup, tmp_path, tester_model=tester_model)
    assert result.error is None
    assert result.steps_done == STEPS
    assert result.word_mismatches == []
    _, io = fixed_point_reference(scenario, plan, STEPS)  # the integer program's own words
    assert np.array_equal(result.torque_words, np.asarray(io.arrays()["torque"])[:STEPS])
    assert result.answered.all()
    # a status page per status period, each decoded into the history; the CPU is counted
    assert len(result.status_history) >= STEPS // wire.protocol.status_period_steps
    assert result.cpu_s > firmware.cpu_s >= 0


@pytest.mark.parametrize("binary_log", ["blf", "asc"])
def test_stand_in_logs_hold_every_frame_in_order(setup, tmp_path, binary_log):
    result, _ = _run(setup, tmp_path, tester_model=False, binary_log=binary_log)
    sent = sum(result.frames_sent.values())
    received = sum(result.frames_received.values())
    for path in result.logs:
        frames = read_frames(path)
        assert len(frames) == sent + received, path
        assert sum(not f.is_rx for f in frames) == sent, path
        status = [bytes(f.data) for f in frames if f.arbitration_id == ID_STATUS and f.is_rx]
        assert len(status) == result.frames_received["status"], path
    text, binary = (read_frames(p) for p in result.logs)
    assert [(f.arbitration_id, bytes(f.data), f.is_rx) for f in text] == \
        [(f.arbitration_id, bytes(f.data), f.is_rx) for f in binary]


def test_bench_tester_suite_prints_the_four_loops(tmp_path, capsys):
    from hil.cli.main import main

    status = main(["bench", "--suite", "tester", "--duration", "0.5", "--out", str(tmp_path)])
    printed = capsys.readouterr().out
    assert status == 0, printed
    lines = [line for line in printed.splitlines() if line.startswith("tester CPU per")]
    assert len(lines) == 4, printed
    for line, what in zip(lines, ("exchange alone", "Python plant", "compiled plant",
                                  "campaign's hil case"), strict=True):
        assert what in line and " us (best " in line, line


def test_fault_model_without_a_fault_takes_the_records_path_as_the_message_path(setup,
                                                                                tmp_path):
    """A campaign case with no fault (``Injector(None)``: ``hook`` None) sends records
    (``FaultModel.receive_inputs``) and predicts, counts and logs exactly what the same run
    through the injector's ``tamper`` (messages, ``FaultModel.receive``) does."""
    from hil.faults import FaultModel, Injector
    from hil.faults.check import check
    from hil.session.exchange import Exchange

    wire, scenario, plan = setup
    runs = {}
    for path in ("records", "messages"):
        firmware = StandIn(wire.protocol, FirmwareModel.with_controller(wire.protocol,
                                                                        scenario, plan))
        model = FaultModel.with_controller(wire.protocol, scenario, plan)
        injector = Injector(None, wire.protocol, STEPS, model)
        assert injector.hook is None  # no fault: no hook
        taken = []
        original = Exchange.send_records

        def spy(self, *args, original=original, taken=taken):
            taken.append(args[-1])
            return original(self, *args)

        Exchange.send_records = spy
        try:
            result = run_session(ClosedLoopPlant(scenario, wire, STEPS), wire,
                                 Path("stand-in"), tmp_path / path, node=firmware.node,
                                 link=firmware.link, interface="virtual", batch=False,
                                 model=model, tamper=injector.hook if path == "records"
                                 else injector.tamper)
        finally:
            Exchange.send_records = original
        injector.untampered(len(result.expected))
        assert result.error is None and result.word_mismatches == []
        assert taken == (list(range(STEPS)) if path == "records" else [])
        reference = np.asarray(fixed_point_reference(scenario, plan, STEPS)[1]
                               .arrays()["torque"])
        verdict = check(None, injector, model, result, reference, 5)
        runs[path] = (result, model, injector, verdict)
    (fast, fast_model, fast_injector, fast_verdict), (slow, slow_model, slow_injector,
                                                      slow_verdict) = runs.values()
    assert fast_verdict.as_json() == slow_verdict.as_json()
    # (the stand-in reports no firmware process: the verdict's one failure, on both paths)
    assert fast_verdict.failures == ["0 firmware processes, the model has 1"]
    assert fast_model.answers == slow_model.answers
    assert fast_model.awaited == slow_model.awaited
    assert [a.plant_step for a in fast_model.answers] == list(range(STEPS))
    assert (fast_injector.encoded, fast_injector.returned) == \
        (slow_injector.encoded, slow_injector.returned) == (STEPS * len(
            wire.protocol.input_frames),) * 2
    assert fast.frames_sent == slow.frames_sent
    assert fast.frames_received == slow.frames_received
    assert fast.expected == slow.expected
    for a, b in zip(fast.logs, slow.logs, strict=True):  # (their timestamps differ)
        frames = [(f.arbitration_id, bytes(f.data), f.is_rx) for f in read_frames(a)]
        assert frames == [(f.arbitration_id, bytes(f.data), f.is_rx) for f in read_frames(b)]
        assert len(frames) == sum(fast.frames_sent.values()) + sum(
            fast.frames_received.values())
