"""The gap guard and the seeded resume of the adaptive program (issue 12, lost steps).

The nominal run is compared with recorded torques: the guard must change nothing without a
gap. They were recorded on main at cef3e62, before the guard existed, and the run matched them
bit for bit until the paper law's solve E x = w became a Gaussian elimination with back
substitution (a23fca5, 17b65db: a deliberate change of the arithmetic, in the C too, fixed vs
float 0.00018 mm); they were re-recorded then at d63b1c7 (the integer words moved by at most
40,991 LSB, the float program by 2e-9 N m, the float law not at all), and again at 4ea8c35
(tests/data/nominal-torques-4ea8c35.npz), when sin/cos became a 64-segment table (branch trig,
a deliberate change of the arithmetic, in the C too, bit-exact on six targets): the integer
words moved by at most 43,451 LSB, the float program and the float law not at all (their
recorded arrays are d63b1c7's, unchanged).
"""

from __future__ import annotations

from pathlib import Path

import needed_tools
import numpy as np
import pytest

from reference.fixed.backend import FixedBackend, FloatBackend
from reference.fixed.controller import ProgramController
from reference.fixed.program import AdaptiveProgram
from reference.metrics import paper_metrics

ROOT = Path(__file__).resolve().parents[1]

BEFORE = Path(__file__).parent / "data" / "nominal-torques-4ea8c35.npz"
#: lost periods cost little with the guard: the issue's notes measured 1.1-1.5 % of the radius
#: for two lost periods at seven times (the nominal run: 1.15 / 1.23 %)
LOST_BOUND_PERCENT = 1.6


@pytest.fixture(scope="module")
def before():
    return np.load(BEFORE)


def fixed_controller(scenario, plan):
    return ProgramController(scenario, FixedBackend(plan.fracs(), bits=plan.bits))


def worst_percent(record) -> float:
    run = record.arrays()
    m = paper_metrics(run["t"], run["p"], run["pd"], run["eps"], 0.2)
    return max(m["max_ex_percent"], m["max_ey_percent"])


def test_without_a_gap_the_torques_are_those_from_before_the_guard(paper_scenario, proposed_plan,
                                                                   before):
    controller = fixed_controller(paper_scenario, proposed_plan)
    paper_scenario.run(controller)
    np.testing.assert_array_equal(controller.io.arrays()["torque"],
                                  before["fixed_torque_words"])
    assert controller.io.step == list(range(1201))
    float_program = paper_scenario.run(
        ProgramController(paper_scenario, FloatBackend())).arrays()["tau"]
    np.testing.assert_array_equal(float_program, before["float_program_torque"])
    np.testing.assert_array_equal(paper_scenario.run("adaptive").arrays()["tau"],
                                  before["float_torque"])


def test_integer_interpolation_truncates_toward_zero_as_c_does():
    # C: -7 * 1 / 2 == -3 (toward zero), not floor's -4; 7 * 1 / 2 == 3
    assert FixedBackend.interpolate(0, -7, 1, 2) == -3
    assert FixedBackend.interpolate(0, 7, 1, 2) == 3
    assert FixedBackend.interpolate(10, 3, 2, 3) == 10 + (-14 // 3 + 1)     # 10 - 4
    # the widest difference (2^32 - 1 = 65535 * 65537) over the longest gap: exact, in range
    assert FixedBackend.interpolate(-2**31, 2**31 - 1, 65534, 65535) == 2**31 - 1 - 65537
    assert FixedBackend.interpolate(5, 9, 0, 2) == 5                        # the last sample


def recorded_run_and_fresh_program(scenario, plan):
    """The fixed-point closed loop run once (its ``inputs``, ``io``) and a fresh integer program
    of the same constants, to replay those inputs with other step indices."""
    controller = fixed_controller(scenario, plan)
    scenario.run(controller)
    program = AdaptiveProgram(FixedBackend(plan.fracs(), bits=plan.bits), controller.constants)
    return controller, program


def run_program(program, state, inputs, indices):
    return [program.step(state, q, d, p, i) for (q, d, p), i in zip(inputs, indices,
                                                                     strict=True)]


def test_a_gap_interpolates_the_history_and_holds_the_estimate_two_steps(paper_scenario,
                                                                         proposed_plan):
    controller, program = recorded_run_and_fresh_program(paper_scenario, proposed_plan)
    inputs = controller.inputs
    state = program.initial_state()
    run_program(program, state, inputs[:200], range(200))
    last_p, last_pd = list(state.endpoint_1), list(state.setpoint_1)
    theta = [list(r) for r in state.theta_e]
    # steps 200 and 201 lost: step 202 comes next
    program.step(state, *inputs[202], 202)
    p_now = state.endpoint_1
    assert state.theta_e == theta                       # no update on the gapped step
    expected_p1 = [a + int((c - a) * 2 / 3) for a, c in zip(last_p, p_now, strict=True)]
    assert state.endpoint_2 == expected_p1              # p_201, shifted into k-2
    assert state.setpoint_2 == [a + int((c - a) * 2 / 3)
                                for a, c in zip(last_pd, inputs[202][2], strict=True)]
    held = controller.io.torque[199]
    assert state.torque_2 == held                       # the held torque is the history
    program.step(state, *inputs[203], 203)
    assert state.theta_e == theta                       # k-2 is still an interpolated sample
    program.step(state, *inputs[204], 204)
    assert state.theta_e != theta                       # three consecutive samples again
    assert state.last_step == 204 and state.consecutive == 2


@pytest.mark.parametrize("arith,lost", [("fixed", (200,)), ("fixed", (200, 201)),
                                        ("float", (50, 51)), ("float", (700, 701))])
def test_lost_periods_cost_little(paper_scenario, proposed_plan, arith, lost):
    controller = (fixed_controller(paper_scenario, proposed_plan) if arith == "fixed"
                  else ProgramController(paper_scenario, FloatBackend()))
    record = paper_scenario.run(controller, lost_steps=lost)
    assert record.error is None
    assert worst_percent(record) < LOST_BOUND_PERCENT
    if arith == "fixed":
        assert controller.backend.sat.total() == 0
        assert controller.io.step[lost[0]] == lost[-1] + 1


def test_the_float_controller_follows_the_same_gap_and_resume_rules(paper_scenario):
    """verify's gap run (one, two and four lost steps, then a resume) on the float
    AdaptiveController and on the float program: equal to rounding, and on its path."""
    from codegen.verify import GAP_RESUME_AT, gap_run

    law = gap_run(paper_scenario, paper_scenario.make_controller("adaptive"))
    program = gap_run(paper_scenario, ProgramController(paper_scenario, FloatBackend()))
    assert law.error is None and program.error is None
    a, b = law.arrays(), program.arrays()
    assert np.max(np.abs(a["tau"] - b["tau"])) < 1e-6
    assert np.max(np.abs(a["p"] - b["p"])) < 1e-9
    nominal = paper_scenario.run("adaptive").arrays()
    assert np.max(np.abs(a["tau"][GAP_RESUME_AT:] - nominal["tau"][GAP_RESUME_AT:])) > 1.0


def test_resume_and_restart_seed_from_the_measurement_not_the_path_start(paper_scenario,
                                                                         proposed_plan):
    controller, program = recorded_run_and_fresh_program(paper_scenario, proposed_plan)
    inputs = controller.inputs
    # a restart in mid-path: the first step after init is step 400
    state = program.initial_state()
    theta = [list(r) for r in state.theta_e]
    q, d, pd = inputs[400]
    program.step(state, q, d, pd, 400)
    assert state.setpoint_2 == pd and state.setpoint_1 == pd      # as received, not p^d(0)
    assert state.theta_e == theta                                 # no update from one sample
    assert state.endpoint_2 == state.endpoint_1                   # the measurement, twice
    # a resume after a safe state: steps 401-430 never reached the controller
    run_program(program, state, inputs[401:410], range(401, 410))
    theta = [list(r) for r in state.theta_e]
    program.resume(state)
    q, d, pd = inputs[431]
    program.step(state, q, d, pd, 431)
    assert state.setpoint_2 == pd and state.theta_e == theta
    program.step(state, *inputs[432], 432)
    assert state.theta_e == theta
    program.step(state, *inputs[433], 433)
    assert state.theta_e != theta


def test_the_firmware_model_resumes_from_the_measurement_after_the_safe_state(paper_scenario):
    """Q0 lost at steps 100-102 (steps 100-103 lost, SAFE_STATE from the third, the recovery
    window 104-109, recovery there): four lost periods are at most SAFE_BRIDGE_PERIODS, so
    the controller goes on at step 104, the window's first step, through the gap guard with
    the estimate it had before the fault (not from the path start, not re-seeded): the
    missing setpoint of step 103 interpolated between those of 99 and 104 (C's truncating
    division); the estimator waits for three measured samples again."""
    from hil.faults import FaultModel, Injector, parse_fault, run_offline
    from hil.session import ClosedLoopPlant, WireFormat
    from reference.fixed.plan import ScalingPlan

    plan = ScalingPlan.load(Path(__file__).parent / "golden" / "paper-two-link" / "plan.json")
    fracs = plan.fracs()
    wire = WireFormat.of_sizes(2, 1, fracs["endpoint"], fracs["torque"])
    spec = parse_fault({"kind": "drop", "at": [100, 101, 102], "frames": ["SENSOR_Q0"]})
    model = FaultModel.with_controller(wire.protocol, paper_scenario, plan, recover_after=5)
    seen = {}

    class Watch(ClosedLoopPlant):
        def inputs(self, i):
            got = super().inputs(i)
            seen.setdefault("p", {})[i] = list(got.p)
            return got

        def apply(self, i, torque_words):
            seen[i] = (model.state.last_step, list(model.state.setpoint_1),
                       list(model.state.setpoint_2), [list(r) for r in model.state.theta_e])
            return super().apply(i, torque_words)

    source = Watch(paper_scenario, wire, 200)
    words = run_offline(source, wire.protocol, Injector(spec, wire.protocol, 200, model), model)
    assert not any(not words[i].any() for i in range(200))  # never a step to zero torque
    assert [a.expected.step for a in model.answers if a.expected.recovered] == [109]
    assert seen[99][0] == 99 and seen[104][0] == 104     # nothing computed from 100 to 103
    # after step 104: p^d history = the setpoint received at 104, then step 103's interpolated
    assert seen[104][1] == seen["p"][104]
    assert seen[104][2] == [a + int(4 * (b - a) / 5)    # |4 (b - a)| < 2^53: exact, truncated
                            for a, b in zip(seen["p"][99], seen["p"][104], strict=True)]
    assert seen[104][3] == seen[99][3]                   # the estimate kept, no update yet
    assert seen[105][3] == seen[99][3]
    assert seen[106][3] != seen[99][3]                   # updates again from step 106


def test_simulate_lose_option_gives_the_samples_and_names_a_bad_value():
    from hil.cli.main import UserError
    from hil.cli.simulate import lost_samples

    assert lost_samples(["1.0:2", "0.25"], 0.005, 1201) == [50, 200, 201]
    for bad in ("1.0:x", "0:1", "5.999:3", "1.0:0"):
        with pytest.raises(UserError, match="--lose"):
            lost_samples([bad], 0.005, 1201)


@pytest.mark.parametrize("target", ["host", "i386"])
def test_the_c_guard_is_bit_exact_over_lost_steps_a_resume_and_a_restart(tmp_path, paper_scenario,
                                                                         proposed_plan, target):
    """verify's gap run, then a run restarted in mid-path (ctrl_init, first index 400), on
    the generated C (host also under ASan and UBSan) against the model, word for word."""
    from codegen.build import build
    from codegen.generate import generate
    from codegen.targets import TARGETS
    from codegen.verify import CONTROL_INIT, check_binary, gap_run, model_trace, recorded_inputs
    from reference.fixed.controller import scenario_constants

    gapped = fixed_controller(paper_scenario, proposed_plan)
    gap_run(paper_scenario, gapped)
    q, delta, p, control = recorded_inputs([gapped.io, gapped.io])
    second = len(gapped.io.step)
    # the second copy restarts at its step 400: ctrl_init there, nothing before it
    q, delta, p = (v[:second] + v[second + 400:] for v in (q, delta, p))
    control = control[:second] + [control[second + 400] | CONTROL_INIT] + control[second + 401:]
    assert control[second] & 0xFFFF != 0
    intermediate = generate("paper-two-link", target, tmp_path, proposed_plan, adaptation="paper")
    harness = build(tmp_path, ("all", "sanitize") if target == "host" else ("all",))
    trace = model_trace(scenario_constants(paper_scenario), proposed_plan.fracs(), intermediate,
                        q, delta, p, control)
    binaries = [harness] + ([tmp_path / "build" / "verify-sanitize"] if target == "host" else [])
    for binary in binaries:
        result = check_binary(TARGETS[target], binary, trace, intermediate, tmp_path)
        assert result.ok, result.line()
        assert result.compared == len(control)


@pytest.mark.parametrize("target", ["host", "i386", "cortex-m4"])
def test_a_restart_with_the_retained_state_is_bit_exact(tmp_path, target):
    """The shipped law with a 2 kg payload, restarted in mid-path at step 60 keeping its
    retained state (verify's CONTROL_RETAIN: ctrl_retained_words, ctrl_init, ctrl_restore,
    as a firmware restart with a valid record), then again at step 60 without it
    (CONTROL_INIT: the prior): the generated C (host also under ASan and UBSan) against the
    model, word for word; the restored estimate changes the torques after the restart."""
    from codegen.build import build
    from codegen.generate import generate
    from codegen.targets import TARGETS
    from codegen.verify import (
        CONTROL_INIT,
        CONTROL_RETAIN,
        check_binary,
        model_trace,
        recorded_inputs,
    )
    from reference.cases import Scenario
    from reference.fixed.backend import FixedBackend
    from reference.fixed.physical.controller import LearningProgramController
    from reference.fixed.plan import ScalingPlan

    if target == "cortex-m4":
        needed_tools.program("arm-none-eabi-gcc")
        needed_tools.program("qemu-system-arm")
    plan = ScalingPlan.load(ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json")
    scenario = Scenario.load(duration=0.6, payload=2.0)
    controller = LearningProgramController(scenario, FixedBackend(plan.fracs()))
    assert scenario.run(controller).error is None
    q, delta, p, control = recorded_inputs([controller.io])
    restart, steps = 60, len(control)
    # the run to step 59, then steps 60.. after a restart with the record, then without it
    q, delta, p = (v[:restart] + v[restart:] + v[restart:] for v in (q, delta, p))
    control = (control[:restart] + [control[restart] | CONTROL_RETAIN] + control[restart + 1:]
               + [control[restart] | CONTROL_INIT] + control[restart + 1:])
    intermediate = generate("paper-two-link", target, tmp_path, plan, adaptation="physical")
    harness = build(tmp_path, ("all", "sanitize") if target == "host" else ("all",))
    trace = model_trace(controller.constants, plan.fracs(), intermediate, q, delta, p, control)
    kept, fresh = trace.torque[restart:steps], trace.torque[steps:]
    assert len(kept) == len(fresh) == steps - restart
    assert not np.array_equal(kept, fresh)    # the restored estimate is applied
    binaries = [harness] + ([tmp_path / "build" / "verify-sanitize"] if target == "host" else [])
    for binary in binaries:
        result = check_binary(TARGETS[target], binary, trace, intermediate, tmp_path)
        assert result.ok, result.line()
        assert result.compared == len(control)
