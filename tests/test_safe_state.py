"""The shared safe-state unit (``firmware_templates/safe_state/``): its C against its Python mirror
(``hil.session.FirmwareModel``) on recorded frame sequences, built with the project's warning
flags and ``-fsanitize=undefined,address``; the frozen-encoder check against the requirement (a
stuck joint encoder is a sensor fault after ``FROZEN_PERIODS`` moving periods, the torque sent
before the word froze is held while it stays frozen) and against the encoders it must not trip on
(12-bit, the whole path, the paper arm and the three-link arm, nominal and perturbed plants).
"""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from codegen.protocol import Fault
from codegen.safe_state import FROZEN_PERIODS, SAFE_RAMP_PERIODS, SafeReason
from hil.bus_campaign import FaultPlant
from hil.faults import FaultModel, Injector, parse_fault, run_offline
from hil.session import WireFormat
from reference.arm import perturbed_plant
from reference.cases import Scenario
from reference.dynamics import ArmDynamics
from reference.fixed.plan import ScalingPlan
from reference.plant import SensorModel

ROOT = Path(__file__).resolve().parents[1]
DRIVER = ROOT / "tests" / "safe_state_driver.c"
PHYSICAL_PLAN = ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json"
THREE_LINK_PLAN = ROOT / "tests" / "data" / "three-link-two-flexible-physical-plan.json"
WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion",
            "-Werror")
SANITIZE = ("-O1", "-g", "-fsanitize=undefined,address", "-fno-sanitize-recover=all")
TWELVE_BITS = 2 * math.pi / 2**12


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The shipped law's host firmware folder and the driver built from its core, protocol and
    safe_state sources under the sanitizers."""
    from hil.firmware_build import prepare_firmware

    folder, plan = prepare_firmware("paper-two-link", tmp_path_factory.mktemp("safe") / "fw",
                                    PHYSICAL_PLAN, echo=lambda _line: None)
    driver = folder / "build" / "safe_state_driver"
    sources = [*sorted((folder / "core").glob("*.c")), folder / "protocol" / "can_protocol.c",
               folder / "safe_state" / "safe_state.c", DRIVER]
    subprocess.run([shutil.which("gcc") or "gcc", *WARNINGS, *SANITIZE,
                    *(f"-I{folder / d}" for d in ("core", "protocol", "safe_state")),
                    "-o", str(driver), *map(str, sources)], check=True, capture_output=True)
    return folder, plan, driver


def model_run(folder, plan, table: dict | None, steps: int, recover_after: int = 5):
    """The firmware model offline under one fault: (every frame it received, one line per
    answer in the driver's format)."""
    wire = WireFormat.of_firmware(folder)
    model = FaultModel.with_controller(wire.protocol, Scenario.load(), plan, recover_after)
    frames, lines = [], []
    receive = model.receive

    def recording(message):
        frames.append(f"{message.arbitration_id:x} " + " ".join(f"{b:x}" for b in message.data))
        answers = len(model.answers)
        got = receive(message)
        if len(model.answers) > answers:
            e, rx = model.answers[-1].expected, model.rx
            lines.append(" ".join(str(v) for v in (
                e.step, *e.torque, int(e.fault), e.missing_periods, rx.safe_reason,
                rx.frozen_signal, rx.sensor_faults, model.safe_entries, model.recoveries)))
        return got

    model.receive = recording
    check = model._frozen_check
    model.inputs = []   # (joint words, setpoint) of every completed step, as received

    def watched(q, setpoint):
        model.inputs.append((list(q), list(setpoint)))
        return check(q, setpoint)

    model._frozen_check = watched
    spec = parse_fault(table).with_seed(4) if table is not None else None
    run_offline(FaultPlant(Scenario.load(), wire, steps), wire.protocol,
                Injector(spec, wire.protocol, steps, model), model)
    return model, frames, lines


@pytest.mark.parametrize("table, entries", [
    ({"kind": "stuck", "at": [60], "duration": 40, "frames": ["SENSOR_Q0"]}, 1),
    ({"kind": "stuck", "at": [60], "duration": 40, "frames": ["SENSOR_Q1"]}, 1),  # the stop
    ({"kind": "drop", "at": [100, 101, 102], "frames": ["SENSOR_Q0"]}, 1),
    ({"kind": "drop", "rate": 0.05}, None),          # windows, gaps inside them, re-seeds
    ({"kind": "delay", "at": [80, 150], "steps": 2}, None),  # two entries, late frames
], ids=["stuck-joint", "stuck-elbow", "drop-burst", "drop-5pct", "delay-2"])
def test_the_c_unit_answers_every_step_as_its_python_mirror(built, table, entries):
    folder, plan, driver = built
    model, frames, expected = model_run(folder, plan, table, 220)
    run = subprocess.run([str(driver), "5"], input="\n".join(frames) + "\n", text=True,
                         capture_output=True, check=True)
    got = run.stdout.splitlines()
    assert len(got) == len(expected) > 100
    for mine, theirs in zip(got, expected, strict=True):
        assert mine == theirs
    if entries is not None:
        assert model.safe_entries == model.recoveries == entries
    assert model.safe_entries > 0  # every sequence goes through the safe state


def frozen_entry(inputs, joint: int) -> int:
    """The requirement's first step at which ``joint``'s word counts as frozen, read off the
    whole input sequence (index = step): its word equal to the step before's over the moving
    steps (setpoint changed) since its last change c1 at least FROZEN_PERIODS of them, or,
    with an earlier change c0, |word[c1] - word[c1 - 1]| (binary angles wrap) times those
    moving steps above the limit times c1 - c0, the limit FROZEN_MOTION_WORDS or FROZEN_PERIODS
    counts of the encoder (the lowest bit in which its words up to c1 differ) if more."""
    from codegen.safe_state import FROZEN_MOTION_WORDS

    words = [q[joint] for q, _ in inputs]
    moved = [k > 0 and inputs[k][1] != inputs[k - 1][1] for k in range(len(inputs))]
    for k in range(1, len(words)):
        changes = [c for c in range(1, k + 1) if words[c] != words[c - 1]]
        if not changes or changes[-1] == k:
            continue
        run = sum(moved[changes[-1] + 1:k + 1])
        if run >= FROZEN_PERIODS:
            return k
        if len(changes) >= 2 and run > 0:
            rate = abs(((words[changes[-1]] - words[changes[-1] - 1] + 2**31) % 2**32) - 2**31)
            differ = 0
            for w in words[:changes[-1] + 1]:
                differ |= (w ^ words[0]) & 0xFFFFFFFF
            count = min(1 << b for b in range(32) if differ >> b & 1)
            limit = max(FROZEN_MOTION_WORDS, FROZEN_PERIODS * count)
            if rate * run > limit * (changes[-1] - changes[-2]):
                return k
    raise AssertionError(f"joint {joint} never frozen")


def test_a_stuck_joint_encoder_is_a_sensor_fault_and_its_torque_is_held(built):
    """SENSOR_Q0 keeps step 60's value over steps 60-99 while the path moves: the word is
    bit-identical from 61 on, and at the step the requirement names (``frozen_entry``: the
    motion the word's last rate predicts passes FROZEN_MOTION_WORDS, a few periods, well before
    FROZEN_PERIODS) SAFE_STATE (reason FROZEN_SIGNAL, joint 0, one sensor fault), answered
    with the torque sent at step 60 (the last one computed on live words) held as it is while
    the word stays frozen: nothing measures the base joint, so no joint's angle is known (a
    ramp to zero let the arm fall while the sensor stays stuck); from step 100 (the word moves
    again) the recovery window: the controller seeded and blended into that torque, now
    ramped down one twentieth a period from 100 on, 5 healthy steps, SAFE_STATE ends at 104."""
    folder, plan, _ = built
    model, _, _ = model_run(folder, plan, {"kind": "stuck", "at": [60], "duration": 40,
                                           "frames": ["SENSOR_Q0"]}, 160)
    answers = {a.expected.step: a.expected for a in model.answers}
    entry = frozen_entry(model.inputs, 0)
    assert 61 < entry < 60 + FROZEN_PERIODS // 4
    safe = [step for step, e in answers.items() if e.in_safe_state]
    assert safe == list(range(entry, 105))
    assert [step for step, e in answers.items() if e.recovered] == [104]
    assert (model.rx.safe_reason, model.rx.frozen_signal, model.rx.sensor_faults) == (
        SafeReason.FROZEN_SIGNAL, 0, 1)
    assert model.rx.fault == Fault.OK
    hold = answers[60].torque
    assert hold != answers[entry - 1].torque
    for step in range(entry, 101):             # 100: the seed, authority 0: the hold itself
        assert answers[step].torque == hold, step
    for step in range(101, 105):   # the window: seeded once at 100, authority 1..4, then 5
        ramp = [int(h * (SAFE_RAMP_PERIODS - (step - 100)) / SAFE_RAMP_PERIODS) for h in hold]
        assert answers[step].torque not in (hold, tuple(ramp)), step
    assert model.ramp_left == SAFE_RAMP_PERIODS - (104 - 100)   # the ramp ran from 100 to 104


def test_a_stuck_elbow_encoder_stops_the_base_joint_and_holds_the_elbow(built):
    """SENSOR_Q1 (the elbow) keeps step 60's value over steps 60-99: SAFE_STATE at the step
    the requirement names (reason FROZEN_SIGNAL, joint 1); while it stays frozen the elbow's
    torque is the one sent at step 60, held, and the base joint (its link's absolute angle
    still measured) gets the controller's torque on step 60's setpoint: the torque of the
    integer program alone, stepped from the model's state on each step's measurement and that
    setpoint, its torque history the torque sent."""
    import copy

    from hil.firmware_program import firmware_program

    folder, plan, _ = built
    table = {"kind": "stuck", "at": [60], "duration": 40, "frames": ["SENSOR_Q1"]}
    entry = frozen_entry(model_run(folder, plan, table, 160)[0].inputs, 1)
    assert 61 < entry < 60 + FROZEN_PERIODS   # the elbow is slower this early: 12 periods
    wire = WireFormat.of_firmware(folder)
    model = FaultModel.with_controller(wire.protocol, Scenario.load(), plan, 5)
    n, m = wire.protocol.n, wire.protocol.m
    program = firmware_program(Scenario.load(), plan)
    oracle = {}
    step_of = model._ctrl_step

    def controller(done):
        if done.step == entry:   # the oracle starts from the state the controller had
            oracle["state"] = copy.deepcopy(model.state)
        return step_of(done)

    model._ctrl_step = controller
    answer = model._answer

    def answering(done, had_last, advance):
        got = answer(done, had_last, advance)
        if entry <= done.step < 100:
            state = oracle["state"]
            u = program.step(state, list(done.values[:n]), list(done.values[n:n + m]),
                             oracle["setpoint"], done.step)
            oracle[done.step] = (int(u[0]), got[0])
            state.torque_1 = list(got[0])
        elif done.step == 60:
            oracle["setpoint"] = list(done.values[n + m:])
        return got

    model._answer = answering
    run_offline(FaultPlant(Scenario.load(), wire, 160), wire.protocol,
                Injector(parse_fault(table).with_seed(4), wire.protocol, 160, model), model)
    answers = {a.expected.step: a.expected for a in model.answers}
    hold = answers[60].torque
    assert (model.rx.safe_reason, model.rx.frozen_signal) == (SafeReason.FROZEN_SIGNAL, 1)
    assert [s for s, e in answers.items() if e.in_safe_state][0] == entry
    for step in range(entry, 100):
        base, sent = oracle[step]
        assert sent == answers[step].torque and sent[1] == hold[1] and sent[0] == base, step
    assert len({answers[s].torque[0] for s in range(entry, 100)}) > 10  # the base joint runs


def longest_joint_runs(arm: str, plan_path: Path, payload=0.0, stiffness=1.0, damping=None,
                       noise=0.0):
    """A whole run of the firmware model with 12-bit encoders on the arm's plant: (the longest
    run of moving periods each joint word stayed bit-identical, the model, the plant)."""
    scenario = Scenario.load(arm, sensors=SensorModel(TWELVE_BITS, noise, 5), payload=payload)
    scenario.plant_dyn = ArmDynamics(perturbed_plant(scenario.arm, payload, stiffness, damping))
    plan = ScalingPlan.load(plan_path)
    fracs = plan.fracs()
    wire = WireFormat.of_sizes(scenario.dyn.n, scenario.dyn.m, fracs["endpoint"],
                               fracs["torque"])
    model = FaultModel.with_controller(wire.protocol, scenario, plan)
    longest = [0] * scenario.dyn.n
    check = model._frozen_check

    def watched(q, setpoint):
        became = check(q, setpoint)
        longest[:] = [max(a, b) for a, b in zip(longest, model.frozen_run, strict=True)]
        return became

    model._frozen_check = watched
    source = FaultPlant(scenario, wire)
    run_offline(source, wire.protocol, Injector(None, wire.protocol, source.steps, model), model)
    return longest, model, source


@pytest.mark.parametrize("arm, plan_path, plant", [
    ("paper-two-link", PHYSICAL_PLAN, {}),
    ("paper-two-link", PHYSICAL_PLAN, {"payload": 2.0, "stiffness": 1.45, "damping": 0.3,
                                       "noise": 8e-5}),
    ("three-link-two-flexible", THREE_LINK_PLAN, {}),
    ("three-link-two-flexible", THREE_LINK_PLAN, {"payload": 2.4, "stiffness": 1.23,
                                                  "damping": 0.38, "noise": 1.3e-6}),
], ids=["paper-nominal", "paper-payload-stiff", "three-link-nominal", "three-link-payload"])
def test_twelve_bit_encoders_never_trip_the_frozen_check(arm, plan_path, plant):
    """The slowest stretches of the path (the ends of the trapezoidal profile, a joint's turning
    point) hold a 12-bit joint word for several periods; none as long as FROZEN_PERIODS."""
    longest, model, source = longest_joint_runs(arm, plan_path, **plant)
    print(f"{arm} {plant}: longest bit-identical joint run {longest} moving periods "
          f"(FROZEN_PERIODS {FROZEN_PERIODS})")
    assert 3 <= max(longest) < FROZEN_PERIODS  # 12 bits do repeat, but not that long
    assert model.rx.sensor_faults == 0 and model.safe_entries == 0
    assert source.divergence is None
    assert np.all(np.isfinite(np.asarray(source.record.p)))


def test_the_generated_header_holds_the_one_python_source_of_the_constants(built):
    """safe_state_config.h is codegen.safe_state's macros, and the model and the host process
    read the same module: a constant changed there moves all three."""
    import re

    from codegen import safe_state
    from hil import firmware
    from hil.session import model

    folder, _, _ = built
    header = (folder / "safe_state" / "safe_state_config.h").read_text()
    macros = [(name, int(value)) for name, value in
              re.findall(r"^#define (SAFE_\w+) \((\d+)u\)$", header, flags=re.MULTILINE)]
    assert macros == safe_state.constant_macros()
    assert dict(macros)["SAFE_FROZEN_PERIODS"] == model.FROZEN_PERIODS == FROZEN_PERIODS
    assert dict(macros)["SAFE_RAMP_PERIODS"] == model.SAFE_RAMP_PERIODS == SAFE_RAMP_PERIODS
    assert dict(macros)["SAFE_DEFAULT_RECOVER_AFTER"] == firmware.DEFAULT_RECOVER_AFTER
    largest = dict(macros)["SAFE_MAX_RECOVER_AFTER"]
    for value, code in ((largest + 1, 2), (-1, 2)):  # the binary's bound is the macro's
        run = subprocess.run([str(folder / "build" / "firmware"), "--recover-after",
                              str(value)], capture_output=True, text=True)
        assert run.returncode == code and f"0..{largest}" in run.stderr, run
