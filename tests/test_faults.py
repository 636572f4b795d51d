"""Fault injection (hil.faults, hil.bus_campaign): the fault description, the injector on frames
without a bus, the firmware model under faults, and the CI-size fault campaign on the bus.

The campaign tests check the run of ``campaigns/faults-small.toml`` that ``flexarm demo`` makes
(tests/conftest.py ``demo_run``: the campaign command in process, run once for the session),
then run ``flexarm campaign --config campaigns/faults-small.toml`` as a user runs it on that
folder (it resumes: nothing to run, the summary printed) and again, interrupted, on a new one:
the command finds the bus and, where the kernel has no CAN, runs the cases inside the
User-Mode Linux guest, so nothing is skipped for lack of a bus.  The on-bus tests of the
checker itself (that it fails when the firmware, the logs or the expectation disagree) are in
tests/hil_guest/test_faults.py.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from ctrl_c import ctrl_c_when

from codegen.protocol import BadCrc, Fault, ProtocolError, Reject
from hil import campaign as campaigns
from hil.bus import choose_bus
from hil.faults import (
    FAULT_KINDS,
    OUTCOMES,
    FaultError,
    FaultModel,
    Injector,
    behaviour,
    classify,
    message,
    parse_fault,
    run_offline,
)
from hil.session import ClosedLoopPlant, RecordedInputs, WireFormat, fixed_point_reference
from reference.cases import Scenario
from reference.fixed import trig

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "campaigns" / "faults-small.toml"
FULL = ROOT / "campaigns" / "faults-full.toml"
CAMPAIGN_TIMEOUT_S = 900


@pytest.fixture(scope="module")
def wire(golden_plan):
    fracs = golden_plan.fracs()
    return WireFormat.of_sizes(2, 1, fracs["endpoint"], fracs["torque"])


@pytest.fixture(scope="module")
def scenario():
    return Scenario.load()


def step_frames(protocol, step: int, values=(11, -22, 33, 44, -55)) -> list[can.Message]:
    """The five input frames of one step of the (2, 1) protocol, as the session makes them."""
    q, delta, p = list(values[:2]), list(values[2:3]), list(values[3:])
    return [message(cid, data) for cid, data in protocol.encode_inputs(
        q, delta, p, step=step, alive=step & 0x0F)]


def run_steps(injector, protocol, steps: int) -> list[list[can.Message]]:
    return [injector.tamper(i, step_frames(protocol, i)) for i in range(steps)]


def fault(**table):
    return parse_fault(table).with_seed(5)


# --------------------------------------------------------------------------- the description

@pytest.mark.parametrize("table, error", [
    ({}, "fault.kind: missing (one of drop, delay"),
    ({"kind": "dorp", "rate": 0.1}, "fault.kind: 'dorp'"),
    ({"kind": "drop"}, "fault: give exactly one of rate (per frame) and at (steps)"),
    ({"kind": "flood", "rate": 0.1, "at": [20]}, "fault: give exactly one of rate (per step)"),
    ({"kind": "drop", "rate": 1.5}, "fault.rate: must be in (0, 1], got 1.5"),
    ({"kind": "drop", "rate": "often"}, "fault.rate: expected a finite number, got 'often'"),
    ({"kind": "drop", "at": [30, 20]}, "fault.at: steps must be increasing"),
    ({"kind": "drop", "at": [12, "x"]}, "fault.at[1]: expected an integer >= 1, got 'x'"),
    ({"kind": "drop", "at": [5]}, "fault.at: steps must lie in [start, stop)"),
    ({"kind": "drop", "rate": 0.1, "start": 50, "stop": 40}, "fault.stop: expected an integer "
                                                             ">= 51, got 40"),
    ({"kind": "drop", "rate": 0.1, "steps": 2}, "fault.steps: unknown key for a drop fault"),
    ({"kind": "delay", "rate": 0.1, "steps": 0}, "fault.steps: expected an integer >= 1"),
    ({"kind": "delay", "rate": 0.1, "steps": 16}, "fault.steps: must be <= 15, got 16"),
    ({"kind": "spike", "rate": 0.1, "frames": ["SETPOINT_P0"]},
     "fault.frames[0]: 'SETPOINT_P0' is not a sensor frame"),
    ({"kind": "drop", "rate": 0.1, "frames": ["TORQUE_0"]},
     "fault.frames[0]: 'TORQUE_0' is not an input frame"),
    ({"kind": "reorder", "rate": 0.1, "frames": ["SENSOR_Q0"]},
     "fault.frames: a reorder fault hits no single frame"),
    ({"kind": "flood", "rate": 0.1, "burst": 5, "in_block": 6},
     "fault.in_block: must be <= burst (5), got 6"),
    ({"kind": "restart", "at": [20], "signal": "hup"},
     "fault.signal: 'hup' is not one of kill, term"),
    ({"kind": "stale", "rate": 0.1, "position": "middle"}, "fault.position: 'middle'"),
    ({"kind": "spike", "rate": 0.1, "amplitude": 0.0}, "fault.amplitude: must be in (0,"),
    ({"kind": "drop", "name": "two words", "rate": 0.1}, "fault.name: expected letters"),
])
def test_a_bad_fault_description_names_the_field(table, error):
    with pytest.raises(FaultError) as caught:
        parse_fault(table)
    assert error in str(caught.value)


def campaign_document(**faults_table) -> dict:
    return {"name": "f", "seed": 3, "samples": 2, "kinds": ["hil", "faults"],
            "plugins": ["hil.bus_campaign"], "options": {"duration": 1.0},
            "faults": {"fault": [{"kind": "drop", "rate": 0.01},
                                 {"kind": "flood", "rate": 0.1}], **faults_table}}


def test_a_fault_campaign_expands_one_case_per_fault_and_sample():
    campaign = campaigns.parse_campaign(campaign_document(), "f.toml")
    assert campaigns.needs_bus(campaign)
    groups = [campaigns.group_name(c.kind, c.variant) for c in campaign.cases()]
    assert groups == ["hil", "faults/drop", "faults/flood"] * 2


@pytest.mark.parametrize("change, error", [
    ({"fault": [{"kind": "drop", "rate": 0.01}, {"kind": "drop", "rate": 2}]},
     "f.toml: faults.fault[1].rate: must be in (0, 1], got 2"),
    ({"fault": [{"kind": "drop", "rate": 0.01}, {"kind": "drop", "rate": 0.1}]},
     "f.toml: faults.fault[1].name: 'drop' is used twice"),
    ({"fault": []}, "f.toml: faults.fault: expected one [[faults.fault]] table per fault"),
    ({"keep_logs": "some"}, "f.toml: faults.keep_logs: 'some' is not one of failed, all, none"),
    ({"recover_after": -1}, "f.toml: faults.recover_after: expected an integer >= 0"),
    ({"rate": 0.1}, "f.toml: faults.rate: unknown key (allowed: bits, duration, fault"),
])
def test_a_bad_fault_campaign_names_the_field(change, error):
    with pytest.raises(campaigns.CampaignError) as caught:
        campaigns.parse_campaign(campaign_document(**change), "f.toml")
    assert error in str(caught.value)


def test_the_command_rejects_a_bad_fault_campaign_before_any_run(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.read_text().replace('kind = "reorder"\nrate = 0.05',
                                             'kind = "reorder"\nrate = 0.05\nframes = ["X"]'))
    done = subprocess.run([sys.executable, "-m", "hil.cli.campaign", "--config", str(bad),
                           "--out", str(tmp_path / "out")], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "bad.toml: faults.fault[5].frames: a reorder fault hits no single frame" in\
        done.stderr
    assert not (tmp_path / "out" / "results.jsonl").exists()


def test_the_shipped_fault_campaigns_cover_every_fault_kind():
    for path in (SMALL, FULL):
        campaign = campaigns.load_campaign(path)
        assert set(campaign.kinds) == {"hil", "faults"}, path
        kinds = {t["kind"] for t in campaign.kind_config["faults"]["faults"]}
        assert kinds == set(FAULT_KINDS), path
    small, full = campaigns.load_campaign(SMALL), campaigns.load_campaign(FULL)
    assert len(full.cases()) > 5 * len(small.cases())


def test_the_injector_table_names_every_kind_and_nothing_else():
    """Injector.KINDS (what each kind does to a step's frames) against the kinds' registry."""
    assert set(Injector.KINDS) == set(FAULT_KINDS)
    assert all(callable(apply) for apply in Injector.KINDS.values())


def test_every_kind_has_a_written_down_behaviour():
    for name, info in FAULT_KINDS.items():
        spec = parse_fault({"kind": name, "at": [20]})
        for recover_after in (20, 0):
            rule = behaviour(spec, recover_after)
            assert rule.expected and set(rule.outcomes) <= set(OUTCOMES), name
            assert rule.may_reject <= {r.name for r in Reject}, name
            if recover_after:   # the safe state is left again ...
                assert "safe-state" not in rule.outcomes, name
            elif name != "restart":  # ... or latched until a restart
                assert "recover" not in rule.outcomes, name
        assert info.does
    assert behaviour(None).outcomes == ("ride-through",) and behaviour(None).bit_identical


def test_the_written_down_behaviours_say_the_safe_state_policy():
    """The words of each expectation (and the README's table, which says them too) name the
    policy the firmware model and the C unit implement (checked there step by step): a
    short outage bridged with full authority, a longer one seeded and blended; a frozen
    joint word's torque held, not ramped, while it stays frozen."""
    readme = (ROOT / "README.md").read_text()
    for kind in ("drop", "corrupt_crc"):
        words = behaviour(parse_fault({"kind": kind, "at": [20]})).expected
        assert "SAFE_BRIDGE_PERIODS" in words and "full authority" in words, kind
        assert "seeded" in words and "blended" in words, kind
    stuck = behaviour(parse_fault({"kind": "stuck", "at": [20]})).expected
    assert "held as it is (not ramped)" in stuck and "FROZEN_SIGNAL" in stuck
    rows = {line.split("|")[1].strip(): line for line in readme.splitlines()
            if line.startswith("| `")}
    assert "`SAFE_BRIDGE_PERIODS`" in rows["`drop`"] and "full authority" in rows["`drop`"]
    assert "held (not ramped)" in rows["`stuck` (`duration`)"]


@pytest.mark.parametrize("answered, safe, recoveries, restarts, after, outcome", [
    ([True] * 5, 0, 0, 0, True, "ride-through"),
    ([True, False, True], 0, 0, 0, True, "hold"),
    ([True, False, True], 1, 0, 0, True, "safe-state"),
    ([True, False, True], 2, 1, 0, True, "safe-state"),
    ([True, False, True], 2, 2, 0, True, "recover"),
    ([True, False, True], 0, 0, 1, True, "recover"),
    ([True, False, False], 0, 0, 1, False, "down"),
    ([True, True, False], 0, 0, 0, True, "silent"),
    ([True, False, True, False], 1, 1, 0, True, "silent"),
])
def test_outcomes(answered, safe, recoveries, restarts, after, outcome):
    assert classify(answered, safe, recoveries, restarts, after) == outcome


# --------------------------------------------------------------------------- the injector

def test_the_same_seed_gives_the_same_faults_and_another_seed_others(wire):
    def injections(seed):
        injector = Injector(parse_fault({"kind": "drop", "rate": 0.05}).with_seed(seed),
                            wire.protocol, 200)
        run_steps(injector, wire.protocol, 200)
        return [(i.step, i.frame) for i in injector.injections]

    assert injections(1) == injections(1) and injections(1) != injections(2)
    assert len(injections(1)) > 10


def test_drop_removes_frames_and_only_inside_its_window(wire):
    injector = Injector(fault(kind="drop", rate=0.2, start=20, stop=60), wire.protocol, 100)
    sent = run_steps(injector, wire.protocol, 100)
    dropped = [i for i in injector.injections if i.what == "dropped"]
    assert dropped and all(20 <= i.step < 60 for i in dropped)
    assert sum(map(len, sent)) == 5 * 100 - len(dropped) == injector.returned
    for i in dropped:
        assert i.frame not in [wire.protocol.by_id(m.arbitration_id).name for m in sent[i.step]]


def test_at_hits_the_named_frames_at_those_steps(wire):
    injector = Injector(fault(kind="drop", at=[30, 31], frames=["SENSOR_D0", "SETPOINT_P1"]),
                        wire.protocol, 100)
    sent = run_steps(injector, wire.protocol, 100)
    assert [(i.step, i.frame) for i in injector.injections] == [
        (30, "SENSOR_D0"), (30, "SETPOINT_P1"), (31, "SENSOR_D0"), (31, "SETPOINT_P1")]
    assert [len(frames) for frames in sent[29:33]] == [5, 3, 3, 5]


def test_duplicate_sends_the_same_bytes_twice_in_a_row(wire):
    injector = Injector(fault(kind="duplicate", rate=0.1), wire.protocol, 100)
    sent = run_steps(injector, wire.protocol, 100)
    copies = 0
    for frames in sent:
        pairs = [(a, b) for a, b in zip(frames, frames[1:], strict=False)
                 if (a.arbitration_id, bytes(a.data)) == (b.arbitration_id, bytes(b.data))]
        copies += len(pairs)
    assert copies == injector.counts["copied"] > 0


def test_reorder_shuffles_a_step_and_keeps_its_frames(wire):
    injector = Injector(fault(kind="reorder", rate=0.3), wire.protocol, 100)
    sent = run_steps(injector, wire.protocol, 100)
    shuffled = {i.step for i in injector.injections}
    assert shuffled
    for step, frames in enumerate(sent):
        original = step_frames(wire.protocol, step)
        key = [(m.arbitration_id, bytes(m.data)) for m in frames]
        want = [(m.arbitration_id, bytes(m.data)) for m in original]
        assert sorted(key) == sorted(want)
        assert (key != want) == (step in shuffled)


def test_corrupted_frames_fail_the_crc_unless_the_injector_says_undetected(wire):
    protocol = wire.protocol
    injector = Injector(fault(kind="corrupt_crc", rate=0.2), protocol, 100)
    hits = {(i.step, i.frame) for i in injector.injections}
    for step, frames in enumerate(run_steps(injector, protocol, 100)):
        for m in frames:
            name = protocol.by_id(m.arbitration_id).name
            if (step, name) in {(i.step, i.frame) for i in injector.injections}:
                with pytest.raises(BadCrc):
                    protocol.decode(m.arbitration_id, bytes(m.data))
            else:
                protocol.decode(m.arbitration_id, bytes(m.data))
    assert injector.counts["corrupted"] > 30 and not hits
    undetected = 0
    for bits in (1, 2, 3):
        injector = Injector(fault(kind="corrupt_payload", rate=0.5, bits=bits), protocol, 400)
        sent = run_steps(injector, protocol, 400)
        hits = {(i.step, i.frame): i.what for i in injector.injections}
        for step, frames in enumerate(sent):
            clean = {m.arbitration_id: bytes(m.data) for m in step_frames(protocol, step)}
            for m in frames:
                name = protocol.by_id(m.arbitration_id).name
                what = hits.get((step, name))
                if what is None:
                    assert bytes(m.data) == clean[m.arbitration_id]
                    continue
                flipped = sum(bin(a ^ b).count("1") for a, b in
                              zip(m.data[1:], clean[m.arbitration_id][1:], strict=True))
                assert flipped == bits and m.data[0] == clean[m.arbitration_id][0]
                try:
                    protocol.decode(m.arbitration_id, bytes(m.data))
                    accepted = True
                except BadCrc:
                    accepted = False
                except ProtocolError:    # a flipped index or step bit under a good CRC
                    accepted = True
                assert accepted == (what == "undetected"), (step, name, bits)
                undetected += what == "undetected"
        if bits < 3:  # CRC-8 SAE J1850 detects every 1- and 2-bit error in these 9 bytes
            assert injector.counts["undetected"] == 0 and injector.counts["corrupted"] > 100
    assert undetected == injector.counts["undetected"]


def test_stale_replays_the_frame_of_age_steps_ago_after_or_before_the_genuine_one(wire):
    for position in ("after", "before"):
        injector = Injector(fault(kind="stale", rate=0.1, age=16, position=position),
                            wire.protocol, 120)
        sent = run_steps(injector, wire.protocol, 120)
        assert injector.counts["replayed"] > 3
        for i in injector.injections:
            frames = [(wire.protocol.by_id(m.arbitration_id).name, bytes(m.data))
                      for m in sent[i.step]]
            names = [name for name, _ in frames]
            first = names.index(i.frame)
            old = {wire.protocol.by_id(m.arbitration_id).name: bytes(m.data)
                   for m in step_frames(wire.protocol, i.step - 16)}[i.frame]
            new = {wire.protocol.by_id(m.arbitration_id).name: bytes(m.data)
                   for m in step_frames(wire.protocol, i.step)}[i.frame]
            pair = [frames[first][1], frames[first + 1][1]]
            assert pair == ([new, old] if position == "after" else [old, new])
            assert old[1] & 0x0F == new[1] & 0x0F  # 16 steps back: the same alive counter


def test_delay_sends_the_frame_first_thing_that_many_steps_later(wire):
    injector = Injector(fault(kind="delay", at=[40], frames=["SENSOR_Q1"], steps=3),
                        wire.protocol, 100)
    sent = run_steps(injector, wire.protocol, 100)
    late = step_frames(wire.protocol, 40)[1]
    assert [m.arbitration_id for m in sent[40]] == [0x110, 0x118, 0x120, 0x121]
    assert (sent[43][0].arbitration_id, bytes(sent[43][0].data)) == (0x111, bytes(late.data))
    assert len(sent[43]) == 6 and [i.what for i in injector.injections] == ["delayed",
                                                                            "released"]


def test_spike_and_stuck_send_valid_frames_with_other_angles(wire):
    protocol = wire.protocol
    spike = Injector(fault(kind="spike", rate=0.2, amplitude=0.01), protocol, 100)
    stuck = Injector(fault(kind="stuck", at=[30], frames=["SENSOR_Q0"], duration=10),
                     protocol, 100)
    offset = trig.rad_to_binary(0.01)
    for injector in (spike, stuck):
        for step in range(100):
            values = (1000 * step, -7 * step, 3 * step, 44, -55)
            for m in injector.tamper(step, step_frames(protocol, step, values)):
                decoded = protocol.decode(m.arbitration_id, bytes(m.data))  # a valid frame
                assert decoded.step == step and decoded.alive == step & 0x0F
                clean = dict(zip((0x110, 0x111, 0x118, 0x120, 0x121), values, strict=True))
                change = decoded.value - clean[m.arbitration_id]
                if injector is spike:
                    assert change in (0, offset, -offset)
                elif m.arbitration_id == 0x110 and 30 <= step < 40:
                    assert decoded.value == 30000
                else:
                    assert change == 0
    assert spike.counts["spiked"] > 10 and stuck.injected == 1
    spiked = {(i.step, i.frame) for i in spike.injections}
    assert all(frame.startswith("SENSOR") for _, frame in spiked)


def test_flood_sends_bursts_with_unknown_identifiers_inside_the_block(wire):
    seen: list[can.Message] = []
    model = FaultModel(wire.protocol)
    injector = Injector(fault(kind="flood", rate=0.5, burst=40, in_block=7), wire.protocol,
                        100, model, third_node=lambda m: seen.append(m) or True)
    run_steps(injector, wire.protocol, 100)
    bursts = injector.counts["flooded"]
    assert bursts > 20 and len(seen) == 40 * bursts
    inside = [m for m in seen if not m.is_extended_id and not m.is_remote_frame
              and 0x100 <= m.arbitration_id < 0x140]
    assert len(inside) == 7 * bursts == injector.counts["flood_in_block"]
    assert all(wire.protocol.by_id(m.arbitration_id) is None for m in inside)
    assert any(m.is_extended_id for m in seen) and any(m.is_remote_frame for m in seen)
    assert model.rx.rejected[Reject.UNKNOWN_ID] == len(inside)


# --------------------------------------------------------------------------- the model

def offline(wire, scenario, plan, spec, steps, recover_after=20):
    model = FaultModel.with_controller(wire.protocol, scenario, plan, recover_after)
    injector = Injector(spec, wire.protocol, steps, model)
    words = run_offline(ClosedLoopPlant(scenario, wire, steps), wire.protocol, injector, model)
    return model, injector, words


def test_without_faults_the_offline_loop_is_the_fixed_point_loop(wire, scenario, golden_plan):
    model, injector, words = offline(wire, scenario, golden_plan, None, 150)
    _, io = fixed_point_reference(scenario, golden_plan, 150)
    assert np.array_equal(words, io.arrays()["torque"])
    assert len(model.awaited) == 150 and injector.returned == 750


def _safe_state_run(wire, scenario, plan, at, recover_after=5, steps=200):
    """Q0 dropped at the steps ``at`` in an offline run of the firmware model: (model, the
    torque words, the inputs of every step, the program state before step 100)."""
    import copy

    spec = fault(kind="drop", at=at, frames=["SENSOR_Q0"])
    model = FaultModel.with_controller(wire.protocol, scenario, plan, recover_after)
    injector = Injector(spec, wire.protocol, steps, model)
    inputs, before = {}, {}

    class Watch(ClosedLoopPlant):
        def inputs(self, i):
            inputs[i] = got = super().inputs(i)
            if i == 100:
                before["state"] = copy.deepcopy(model.state)
            return got

    words = run_offline(Watch(scenario, wire, steps), wire.protocol, injector, model)
    return model, words, inputs, before["state"]


def _oracle(scenario, plan, state, inputs, last_torque, schedule, recover_after=5,
            seeded=True):
    """The safe state's torques from the requirement (README "Faults and the safe state"),
    with the integer program alone as the controller: ``schedule`` is (step, periods of the
    ramp gone, the controller's authority) of each answered step from the first in SAFE_STATE
    on; the program is resumed (ctrl_resume) before the first when ``seeded`` (an outage of
    more than SAFE_BRIDGE_PERIODS; a shorter one is bridged) and given every step index (the
    gap guard bridges the others), and the torque applied (the blend) is its torque history
    (ctrl_applied_torque).  Returns the torque words of each step."""
    from hil.firmware import SAFE_RAMP_PERIODS
    from hil.firmware_program import firmware_program

    program = firmware_program(scenario, plan)
    if seeded:
        program.resume(state)
    out = {}
    for step, gone, authority in schedule:
        x = inputs[step]
        u = program.step(state, list(x.q), list(x.delta), list(x.p), step)
        left = max(SAFE_RAMP_PERIODS - gone, 0)
        ramp = [int(int(w) * left / SAFE_RAMP_PERIODS) for w in last_torque]
        out[step] = [e + int((c - e) * authority / recover_after) for e, c in zip(ramp, u,
                                                                                   strict=True)]
        state.torque_1 = list(out[step])  # the applied blend is the controller's torque history
    return out, program, state


def test_the_model_follows_a_lost_burst_into_the_safe_state_and_out(wire, scenario, golden_plan):
    """Q0 lost at steps 100-102: steps 100-103 cannot complete (103: the alive gap), 104
    completes after 4 missing periods, SAFE_STATE from the 3rd.  4 lost periods are at most
    SAFE_BRIDGE_PERIODS: at 104 the controller goes on through its gap guard (not seeded)
    with full authority, so every answer of the window is its torque u (e + (u - e) 5 / 5);
    104 follows a gap, so the 5 healthy steps are 105-109, and 109 ends SAFE_STATE.  Checked
    word for word against the oracle (the integer program given steps 104-109 after its state
    before the fault, bridging the gap itself)."""
    from codegen.safe_state import BRIDGE_PERIODS

    assert 4 <= BRIDGE_PERIODS
    model, words, inputs, state = _safe_state_run(wire, scenario, golden_plan, [100, 101, 102])
    unanswered = [i for i in range(200) if i not in model.awaited]
    assert unanswered == [100, 101, 102, 103]
    assert model.rx.rejected[Reject.ALIVE_SKIPPED] == 1
    safe = [a.expected.step for a in model.answers if a.expected.in_safe_state]
    assert safe == list(range(104, 110))
    recovered = [a.expected.step for a in model.answers if a.expected.recovered]
    assert recovered == [109] and model.run_records() == [
        {"steps": 196, "safe_entries": 1, "recoveries": 1}]
    assert model.rx.fault == Fault.OK
    schedule = [(step, step - 103, 5) for step in range(104, 110)]
    expected, program, state = _oracle(scenario, golden_plan, state, inputs, words[99],
                                       schedule, seeded=False)
    for step, torque in expected.items():
        assert list(words[step]) == torque, step
    x = inputs[110]                           # the controller goes on from there as it is
    assert list(words[110]) == program.step(state, list(x.q), list(x.delta), list(x.p), 110)


def test_a_long_outage_seeds_the_controller_and_blends_it_into_the_ramp(wire, scenario,
                                                                         golden_plan):
    """Q0 lost at steps 100-121: 22 steps later than the step window, the receiver
    re-synchronises (a lost sequence: SAFE_STATE entered at the first step it completes,
    more than SAFE_BRIDGE_PERIODS after the last): the controller is seeded at that step
    (ctrl_resume: its histories from that measurement) and its torque u blended into the
    ramp of step 99's torque, e + (u - e) a / 5 with a = 0 at the seed and one more each
    step, the ramp one twentieth a period from that entry; the next 5 healthy steps end
    SAFE_STATE.  Word for word against the oracle."""
    from codegen.safe_state import BRIDGE_PERIODS, SafeReason

    model, words, inputs, state = _safe_state_run(wire, scenario, golden_plan,
                                                  list(range(100, 122)))
    sent = {a.expected.step: a.expected for a in model.answers}
    first = min(step for step in sent if step >= 100)
    assert first - 100 > BRIDGE_PERIODS
    safe = [step for step, e in sent.items() if e.in_safe_state]
    assert safe == list(range(first, first + 6))
    assert [step for step, e in sent.items() if e.recovered] == [first + 5]
    assert model.rx.safe_reason == SafeReason.LOST_SEQUENCE
    schedule = [(step, step - first, a) for a, step in enumerate(safe)]
    expected, _, _ = _oracle(scenario, golden_plan, state, inputs, words[99], schedule)
    assert expected[first] == list(words[99])   # a = 0 at the seed: step 99's torque held
    for step, torque in expected.items():
        assert list(sent[step].torque) == torque, step


def test_a_short_gap_inside_the_recovery_window_is_bridged_not_seeded_again(
        wire, scenario, golden_plan):
    """As above, and Q0 lost again at 106 (106 and 107 lost: 2 missing periods): the healthy
    count starts again (108 does not count, 109-113 are the 5 healthy steps, 113 ends
    SAFE_STATE), but the controller is not seeded: its gap guard bridges 100-103 and
    106-107, as outside the safe state, and its authority stays full, so the stale ramp
    does not come back."""
    model, words, inputs, state = _safe_state_run(wire, scenario, golden_plan,
                                                  [100, 101, 102, 106])
    assert [i for i in range(100, 120) if i not in model.awaited] == [100, 101, 102, 103,
                                                                      106, 107]
    safe = [a.expected.step for a in model.answers if a.expected.in_safe_state]
    assert safe == [104, 105, 108, 109, 110, 111, 112, 113]
    assert [a.expected.step for a in model.answers if a.expected.recovered] == [113]
    schedule = [(step, step - 103, 5) for step in safe]
    expected, _, _ = _oracle(scenario, golden_plan, state, inputs, words[99], schedule,
                             seeded=False)
    for step, torque in expected.items():
        assert list(words[step]) == torque, step


@pytest.mark.parametrize("table", [
    {"kind": "drop", "at": [100, 101, 102], "frames": ["SENSOR_Q0"]},   # faults-small drop-burst
    {"kind": "delay", "at": [150], "steps": 2},                          # ... delay-2
    {"kind": "drop", "at": list(range(100, 110))},                       # a 50 ms outage
], ids=["drop-burst", "delay-2", "outage-10"])
def test_the_shipped_law_recovers_from_the_safe_state_within_10_mm(table):
    """Issue 12's bound on the end-point error after a SAFE_STATE recovery (under
    ``hil.report.RECOVERY_BOUND_MM`` = 10 mm, from the first resumed step to the end of the
    run), on the firmware model of the shipped law (the default plan, equal word for word to
    the firmware) against the nominal plant: the run goes through SAFE_STATE and out, the arm
    stays in its bounds and nothing saturates."""
    from hil.bus_campaign import FaultPlant, recovery_errors, resume_steps
    from hil.firmware import DEFAULT_RECOVER_AFTER
    from hil.report import RECOVERY_BOUND_MM
    from reference.fixed.plan import ScalingPlan

    plan = ScalingPlan.load(ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json")
    scenario = Scenario.load()
    fracs = plan.fracs()
    physical = WireFormat.of_sizes(2, 1, fracs["endpoint"], fracs["torque"])
    model = FaultModel.with_controller(physical.protocol, scenario, plan, DEFAULT_RECOVER_AFTER)
    source = FaultPlant(scenario, physical, 400)
    run_offline(source, physical.protocol, Injector(parse_fault(table).with_seed(3),
                                                    physical.protocol, 400, model), model)
    assert model.run_records()[-1]["safe_entries"] == model.run_records()[-1]["recoveries"] == 1
    recovery = recovery_errors(source.record, resume_steps(model))
    assert source.divergence is None and model.program.b.sat.total() == 0
    assert recovery["worst_after_mm"] < RECOVERY_BOUND_MM, recovery


def faults_full_offline(name: str, sample: int):
    """``campaigns/faults-full.toml``'s case of fault ``name`` on ``sample`` on the firmware
    model offline: its perturbed plant, the fault drawn as ``run_fault_case`` draws it, its
    plan (the golden physical plan, the one the campaign proposes).  Returns (model, plant)."""
    import zlib

    from hil import campaign as campaigns
    from hil.bus_campaign import FaultPlant
    from reference.dynamics import ArmDynamics
    from reference.fixed.plan import ScalingPlan

    camp = campaigns.load_campaign(ROOT / "campaigns" / "faults-full.toml")
    case = next(c for c in camp.cases() if c.kind == "faults" and c.sample == sample
                and c.variant["fault"] == name)
    spec = parse_fault(case.config["fault"], name)
    spec = spec.with_seed(int(np.random.default_rng(
        [spec.seed, case.params["sensor_seed"], zlib.crc32(spec.name.encode())]
    ).integers(2**31)))
    plan = ScalingPlan.load(ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json")
    scenario = campaigns.case_scenario(case)
    scenario.plant_dyn = ArmDynamics(campaigns.plant_arm(case.arm, case.params))
    fracs = plan.fracs()
    physical = WireFormat.of_sizes(2, 1, fracs["endpoint"], fracs["torque"])
    model = FaultModel.with_controller(physical.protocol, scenario, plan,
                                       case.config["recover_after"])
    source = FaultPlant(scenario, physical)
    run_offline(source, physical.protocol, Injector(spec, physical.protocol, source.steps,
                                                    model), model)
    return model, source


@pytest.mark.parametrize("name, sample", [("drop-1pct", 8), ("corrupt_payload-3bits", 1)])
def test_faults_full_worst_recoveries_stay_within_10_mm(name, sample):
    """The two worst SAFE_STATE recoveries of ``campaigns/faults-full.toml`` on main before
    the bridge (32.4 and 24.3 mm, firmware model offline): the campaign's own case on the
    firmware model offline recovers under issue 12's bound, in the arm's bounds, without a
    saturation."""
    from hil.bus_campaign import recovery_errors, resume_steps
    from hil.report import RECOVERY_BOUND_MM

    model, source = faults_full_offline(name, sample)
    recovery = recovery_errors(source.record, resume_steps(model))
    assert sum(r["recoveries"] for r in model.run_records()) > 0
    assert source.divergence is None and model.program.b.sat.total() == 0
    assert recovery["worst_after_mm"] < RECOVERY_BOUND_MM, recovery


@pytest.mark.parametrize("sample, joint", [(2, 0), (3, 1)], ids=["base", "elbow"])
def test_a_joint_encoder_stuck_for_400_steps_keeps_the_arm_in_its_bounds(sample, joint):
    """``stuck-long`` of ``campaigns/faults-full.toml`` (a joint word frozen over steps
    500-899 while the path moves), the campaign's own case on the firmware model offline:
    with the frozen check of the 32 moving periods alone and the torque held the arm left its
    bounds on these samples (1,408 mm, base joint, and 1,026 mm, elbow: main on 2026-12-17);
    found within a few periods and stopped (the base joint: every torque held; the elbow: held,
    the base joint stopped by the controller on the last trusted setpoint), it stays in them
    (end-point error under 0.5 m on each axis, deflections under 1 rad) through the fault and
    the recovery after it.  Issue 12: stuck sensors stay bounded."""
    from codegen.safe_state import FROZEN_PERIODS, SafeReason
    from hil.bus_campaign import resume_steps

    model, source = faults_full_offline("stuck-long", sample)
    entered = [a.plant_step for a in model.answers if a.expected.in_safe_state]
    assert (model.rx.safe_reason, model.rx.frozen_signal, model.rx.sensor_faults) == (
        SafeReason.FROZEN_SIGNAL, joint, 1)
    assert 500 < entered[0] < 500 + FROZEN_PERIODS // 4
    assert resume_steps(model) and resume_steps(model)[0] > 900   # recovered once it moved
    assert source.divergence is None, source.divergence
    assert len(source.record.t) == source.steps


def test_step_index_sends_valid_frames_of_other_steps(wire):
    protocol = wire.protocol
    injector = Injector(fault(kind="step_index", rate=0.2), protocol, 400)
    hits = 0
    for step in range(10, 300):
        genuine = step_frames(protocol, step)
        sent = injector.tamper(step, list(genuine))
        assert len(sent) == len(genuine)
        for m, g in zip(sent, genuine, strict=True):
            decoded = protocol.decode(m.arbitration_id, bytes(m.data))  # the CRC holds
            original = protocol.decode(g.arbitration_id, bytes(g.data))
            assert (decoded.alive, decoded.value) == (original.alive, original.value)
            hits += decoded.step != step
    assert hits == injector.counts["renumbered"] > 20


def test_the_model_answers_again_after_frames_of_arbitrary_steps(wire, scenario, golden_plan):
    """The worst case the CRC lets through, at 2 % of the frames: the firmware model never
    falls silent (the last 30 steps, without injections, are all answered) and loses at most
    the step of each injection and the next.  (Recorded inputs, so that the arm, which the
    lost steps spoil, cannot end the run early.)"""
    _, io = fixed_point_reference(scenario, golden_plan, 400)
    arrays = io.arrays()
    spec = fault(kind="step_index", rate=0.02)
    model = FaultModel.with_controller(wire.protocol, scenario, golden_plan, 5)
    injector = Injector(spec, wire.protocol, 400, model)
    run_offline(RecordedInputs(arrays["q_sensor"], arrays["delta_sensor"], arrays["setpoint"]),
                wire.protocol, injector, model)
    hit_steps = {i.step for i in injector.injections if i.what == "renumbered"}
    unanswered = {i for i in range(400) if i not in model.awaited}
    assert len(hit_steps) > 20 and unanswered
    assert unanswered <= hit_steps | {s + 1 for s in hit_steps}
    assert all(i in model.awaited for i in range(370, 400))
    assert model.rx.rejected[Reject.WRONG_STEP] >= 1


def test_a_restart_starts_a_fresh_firmware_which_the_plant_greets_again(
        wire, scenario, golden_plan):
    """Halted before step 50, started before 53: the plant's HELLO to the new process starts
    its own receivers afresh (the new counters start at 0), so 53 is answered at once."""
    spec = fault(kind="restart", at=[50], down=3)
    model, injector, _ = offline(wire, scenario, golden_plan, spec, 120)
    assert [i.what for i in injector.injections] == ["halted", "started"]
    assert model.unheard == 3 * 5 and model.run == 1
    assert model.plant_rejected == {} and len(model.hello_replies) == 2
    assert [i for i in range(120) if i not in model.awaited] == [50, 51, 52]
    assert [r["steps"] for r in model.run_records()] == [50, 120 - 53]


# --------------------------------------------------------------------------- on the bus

@pytest.fixture(scope="module")
def small_campaign(demo_run):
    """(what the demo printed, the folder of its faults-small campaign)."""
    _, printed, demo = demo_run
    return printed, demo / "campaigns" / SMALL.stem


def test_the_small_fault_campaign_runs_on_the_bus_and_every_fault_behaves_as_written(
        small_campaign):
    printed, out = small_campaign
    stages = json.loads((out.parents[1] / "stages.json").read_text())["stages"]
    stage = next(s for s in stages if s["name"] == "fault-injection campaign")
    assert stage["status"] == "passed", (stage, printed)
    if choose_bus().path == "uml":
        assert "bus: using User-Mode Linux guest" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bus"] in ("native", "ip-link", "uml") and summary["passed"] is True
    assert summary["finished"] == summary["cases"] == 17 and summary["pending"] == 0
    groups = summary["groups"]
    faults = {name: g for name, g in groups.items() if g["kind"] == "faults"}
    assert {g["about"]["kind"] for g in faults.values()} == set(FAULT_KINDS)
    for name, group in groups.items():
        columns = group["columns"]
        assert columns["error"] == 0 and columns["matches"] is True, (name, columns)
        assert columns["frames_lost"] == 0 and columns["crashes"] == 0, (name, columns)
    for name, group in faults.items():
        columns, about = group["columns"], group["about"]
        assert columns["injected"] > 0, name
        assert set(columns["outcome"]) <= set(about["outcomes"].split("/")), name
    assert groups["hil"]["columns"]["differ"] == 0
    results = campaigns.ResultStore(out / "results.jsonl").load().values()
    for record in results:
        assert record["outcome"] == record["predicted_outcome"], record["id"]
        assert record["failures"] == [] and record["checks"] > 300, record["id"]
    rejected = {name: g["columns"]["rejected"] or {} for name, g in faults.items()}
    injected = {name: g["columns"]["injected"] for name, g in faults.items()}
    assert rejected["faults/duplicate"] == {"ALIVE_STALE": injected["faults/duplicate"]}
    assert rejected["faults/flood"] == {"UNKNOWN_ID": 10 * injected["faults/flood"]}
    assert rejected["faults/reorder"] == rejected["faults/stuck"] == {}
    assert faults["faults/drop-burst"]["columns"]["outcome"] == {"recover": 1}
    # the worst end-point error after a resume: measured where the controller resumed
    # (a SAFE_STATE recovery, a restart), absent where it never stopped
    for name, group in faults.items():
        resumed = set(group["columns"]["outcome"]) == {"recover"}
        figure = group["columns"]["recovery_error_mm"]
        assert (figure is not None) == resumed, (name, figure)
        if resumed:
            print(f"{name}: worst end-point error after a resume {figure:.1f} mm")
    assert "silent" not in faults["faults/step_index"]["columns"]["outcome"]
    assert set(rejected["faults/step_index"]) == {"WRONG_STEP"}


def test_resuming_the_small_campaign_runs_nothing_again(small_campaign):
    _, out = small_campaign
    again = subprocess.run([sys.executable, "-m", "hil.cli.campaign", "--config", str(SMALL),
                            "--out", str(out), "--no-plots"], cwd=ROOT, capture_output=True,
                           text=True, timeout=CAMPAIGN_TIMEOUT_S)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "ran 0 cases, 17 already finished (skipped)" in again.stdout
    summary = json.loads((out / "summary.json").read_text())
    for name in summary["groups"]:  # the printed table has a row per fault
        assert f"\n{name} " in again.stdout, name


def test_ctrl_c_stops_a_bus_campaign_and_keeps_what_finished(tmp_path, small_campaign):
    """Ctrl-C reaches the command; where the cases run in the guest it asks them to stop
    (a stop file the inner run polls), the started cases finish and are kept, the summary
    says how many are left; exit status 130. (The plan and firmware build of the finished
    campaign are copied in, so that the command reuses them instead of building again.)"""
    out = tmp_path / "interrupted"
    out.mkdir()
    for prepared in small_campaign[1].glob("*-*"):  # plan-KEY.json, firmware-KEY/
        if prepared.name.startswith("plan-"):
            shutil.copy2(prepared, out / prepared.name)
        elif prepared.name.startswith("firmware-") and prepared.is_dir():
            shutil.copytree(prepared, out / prepared.name, symlinks=True)
    results = out / "results.jsonl"
    done = ctrl_c_when([sys.executable, "-m", "hil.cli.campaign", "--config", str(SMALL),
                        "--out", str(out), "--no-plots"],
                       lambda: results.is_file() and len(results.read_text().splitlines()) >= 2,
                       cwd=ROOT, wait_s=CAMPAIGN_TIMEOUT_S, stop_s=300)
    assert done.returncode == 130, done.stdout + done.stderr
    finished = len(results.read_text().splitlines())
    summary = json.loads((out / "summary.json").read_text())
    cases = 17  # campaigns/faults-small.toml: 16 fault cases and one HIL run
    assert 2 <= finished == summary["finished"] < cases
    assert summary["pending"] == cases - finished
    assert "run the same command again to resume" in done.stderr


def test_the_e2e_crc_detects_every_one_and_two_bit_error_but_not_every_three_bit_one(wire):
    """Every pattern of 1, 2 and 3 flipped bits in bytes 1-7 of one frame (the CRC is linear:
    which patterns pass does not depend on the data)."""
    from itertools import combinations

    from codegen.protocol import e2e_crc

    protocol = wire.protocol
    frame = protocol.frame("SENSOR_Q0")
    data = protocol.encode("SENSOR_Q0", 123456789, step=4321, alive=9)
    passed = {}
    for bits in (1, 2, 3):
        passed[bits] = 0
        for pattern in combinations(range(8, 64), bits):
            damaged = bytearray(data)
            for bit in pattern:
                damaged[bit // 8] ^= 1 << (bit % 8)
            passed[bits] += e2e_crc(frame.data_id, bytes(damaged[1:])) == damaged[0]
    assert passed[1] == passed[2] == 0
    assert 0 < passed[3] < math.comb(56, 3) // 100   # fewer than 1 % of them
