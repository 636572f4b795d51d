"""The gap guard and the seeded resume of the adaptive program (issue 12, lost steps).

The nominal run is compared with the torques recorded on main at cef3e62, before the guard
existed (tests/data/nominal-torques-cef3e62.npz): the guard must change nothing without a gap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from reference.cases import Scenario
from reference.fixed.backend import FixedBackend, FloatBackend
from reference.fixed.controller import ProgramController
from reference.fixed.plan import propose_plan
from reference.fixed.program import AdaptiveProgram
from reference.metrics import paper_metrics

BEFORE = Path(__file__).parent / "data" / "nominal-torques-cef3e62.npz"
#: lost periods cost little with the guard: the issue's notes measured 1.1-1.5 % of the radius
#: for two lost periods at seven times (the nominal run: 1.15 / 1.23 %)
LOST_BOUND_PERCENT = 1.6


@pytest.fixture(scope="module")
def scenario():
    # the integer program is the paper's law: its float twin is --adaptation paper
    return Scenario.load(adaptation="paper")


@pytest.fixture(scope="module")
def plan():
    return propose_plan()


@pytest.fixture(scope="module")
def before():
    return np.load(BEFORE)


def fixed_controller(scenario, plan):
    return ProgramController(scenario, FixedBackend(plan.fracs(), bits=plan.bits))


def worst_percent(record) -> float:
    run = record.arrays()
    m = paper_metrics(run["t"], run["p"], run["pd"], run["eps"], 0.2)
    return max(m["max_ex_percent"], m["max_ey_percent"])


def test_without_a_gap_the_torques_are_those_from_before_the_guard(scenario, plan, before):
    controller = fixed_controller(scenario, plan)
    scenario.run(controller)
    np.testing.assert_array_equal(controller.io.arrays()["torque"],
                                  before["fixed_torque_words"])
    assert controller.io.step == list(range(1201))
    float_program = scenario.run(ProgramController(scenario, FloatBackend())).arrays()["tau"]
    np.testing.assert_array_equal(float_program, before["float_program_torque"])
    np.testing.assert_array_equal(scenario.run("adaptive").arrays()["tau"],
                                  before["float_torque"])


def test_integer_interpolation_truncates_toward_zero_as_c_does():
    # C: -7 * 1 / 2 == -3 (toward zero), not floor's -4; 7 * 1 / 2 == 3
    assert FixedBackend.interpolate(0, -7, 1, 2) == -3
    assert FixedBackend.interpolate(0, 7, 1, 2) == 3
    assert FixedBackend.interpolate(10, 3, 2, 3) == 10 + (-14 // 3 + 1)     # 10 - 4
    # the widest difference (2^32 - 1 = 65535 * 65537) over the longest gap: exact, in range
    assert FixedBackend.interpolate(-2**31, 2**31 - 1, 65534, 65535) == 2**31 - 1 - 65537
    assert FixedBackend.interpolate(5, 9, 0, 2) == 5                        # the last sample


def run_program(program, state, inputs, indices):
    return [program.step(state, q, d, p, i) for (q, d, p), i in zip(inputs, indices,
                                                                     strict=True)]


def test_a_gap_interpolates_the_history_and_holds_the_estimate_two_steps(scenario, plan):
    controller = fixed_controller(scenario, plan)
    scenario.run(controller)
    inputs = controller.inputs
    program = AdaptiveProgram(FixedBackend(plan.fracs(), bits=plan.bits), controller.constants)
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
def test_lost_periods_cost_little(scenario, plan, arith, lost):
    controller = (fixed_controller(scenario, plan) if arith == "fixed"
                  else ProgramController(scenario, FloatBackend()))
    record = scenario.run(controller, lost_steps=lost)
    assert record.error is None
    assert worst_percent(record) < LOST_BOUND_PERCENT
    if arith == "fixed":
        assert controller.backend.sat.total() == 0
        assert controller.io.step[lost[0]] == lost[-1] + 1


def test_the_float_controller_follows_the_same_gap_rule(scenario):
    lost = (300, 301)
    float_law = scenario.run("adaptive", lost_steps=lost).arrays()
    program = scenario.run(ProgramController(scenario, FloatBackend()), lost_steps=lost).arrays()
    assert np.max(np.abs(float_law["tau"] - program["tau"])) < 1e-6
    assert np.max(np.abs(float_law["p"] - program["p"])) < 1e-9


def test_resume_and_restart_seed_from_the_measurement_not_the_path_start(scenario, plan):
    controller = fixed_controller(scenario, plan)
    scenario.run(controller)
    inputs = controller.inputs
    program = AdaptiveProgram(FixedBackend(plan.fracs(), bits=plan.bits), controller.constants)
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
