"""The physical law's integer program: its model equals reference/dynamics.py, its float twin
equals the float PhysicalAdaptiveController(learn=False), and 32-bit integers track float."""

from __future__ import annotations

import numpy as np
import pytest

from reference.arm import load_arm
from reference.cases import Scenario
from reference.controllers.physical.controller import PhysicalAdaptiveController
from reference.controllers.physical.model import CorrectedModel
from reference.dynamics import ArmDynamics
from reference.fixed.backend import FixedBackend, FloatBackend
from reference.fixed.physical.controller import (
    LearningProgramController,
    PhysicalProgramController,
)
from reference.fixed.physical.model import BulkModel, model_constants
from reference.fixed.plan import PlanError, ScalingPlan, propose_plan
from reference.metrics import paper_metrics

#: short closed loops (the suite's time): the path's first 1.5 s
DURATION = 1.5
GAPS = (100, 150, 151, 200, 201, 202)        # one, two and three lost periods


@pytest.fixture(scope="module")
def scenario():
    return Scenario.load(duration=DURATION)


def float_law(scenario):
    o = scenario.options
    return PhysicalAdaptiveController(scenario.dyn, o.period, o.poles, learn=False)  # clamps


@pytest.mark.parametrize("arm", ["paper-two-link", "three-link-two-flexible"])
def test_model_pieces_equal_the_float_dynamics_on_random_states(arm):
    spec = load_arm(arm)
    dyn = ArmDynamics(spec)
    corrected = CorrectedModel(dyn)
    lay = corrected.layout
    model = BulkModel(FloatBackend(), model_constants(spec))
    rng = np.random.default_rng(12)
    for _ in range(5):
        x, x_dot = rng.uniform(-1.5, 1.5, dyn.size), rng.uniform(-2, 2, dyn.size)
        x_dd, tau = rng.uniform(-5, 5, dyn.size), rng.uniform(-10, 10, dyn.n)
        theta = rng.uniform(-1, 1, lay.size)
        theta[lay.payload] = abs(theta[lay.payload])
        geometry = model.geometry(list(x))
        rates = model.rates(geometry, list(x_dot), None)
        endpoint = np.array(model.endpoint(*model.chain(list(x))))
        expected = dyn.endpoint(x)
        if dyn.n == 3:          # the orientation comes back wrapped into [-pi, pi)
            endpoint[2] = expected[2] + np.angle(np.exp(1j * (endpoint[2] - expected[2])))
        np.testing.assert_allclose(endpoint, expected, atol=1e-12)
        np.testing.assert_allclose(geometry.jacobian, dyn.jacobian(x), atol=1e-12)
        np.testing.assert_allclose(rates.jdot_xdot, dyn.jacobian_rate(x, x_dot) @ x_dot,
                                   atol=1e-12)
        mass0, bias0 = model.mass_and_bias(geometry, rates, 0.0, [0.0] * dyn.n, None)
        mass_ref, bias_ref = dyn.mass_matrix_and_bias(x, x_dot)
        np.testing.assert_allclose(mass0, mass_ref, atol=1e-12)
        np.testing.assert_allclose(bias0, bias_ref, atol=1e-11)
        mass, bias = model.mass_and_bias(geometry, rates, theta[lay.payload],
                                         list(theta[lay.bias]), None)
        cart = model.cartesian(geometry, rates, mass, bias)
        ref = corrected.cartesian(x, x_dot, theta)
        for mine, theirs in ((cart.a_pp, ref.A_pp), (cart.a_ep, ref.A_ep), (cart.b_pp, ref.B_pp),
                             (cart.c_p, ref.c_p), (cart.c_e, ref.c_e), (cart.e_ep, ref.E_ep),
                             (cart.e_ee, ref.E_ee)):
            np.testing.assert_allclose(mine, theirs, rtol=1e-9, atol=1e-9)
        residual = model.nominal_residual(geometry, rates, list(x_dot), None, list(x_dd), None,
                                          list(x), None, list(tau), None)
        np.testing.assert_allclose(residual, corrected.nominal_residual(x, x_dot, x_dd, tau),
                                   atol=1e-11)
        phi = model.regressor(geometry, rates, list(x_dot), None, list(x_dd), None, list(x), None)
        np.testing.assert_allclose(phi, corrected.regressor(x, x_dot, x_dd), atol=1e-12)


@pytest.mark.parametrize("lost", [(), GAPS], ids=["nominal", "gaps"])
def test_float_program_equals_the_float_nominal_law(scenario, lost):
    reference = scenario.run(float_law(scenario), lost_steps=lost).arrays()
    record = scenario.run(PhysicalProgramController(scenario, FloatBackend()), lost_steps=lost)
    run = record.arrays()
    assert record.error is None and len(run["t"]) == len(reference["t"])
    assert np.max(np.abs(run["tau"] - reference["tau"])) < 1e-7      # measured 2e-9 N m
    assert np.max(np.abs(run["p"] - reference["p"])) < 1e-12


def test_resume_seeds_from_the_measurement_as_the_float_law(scenario):
    from reference.loop import initial_state
    from reference.plant import Plant

    def torques(controller):
        x0, hold = initial_state(scenario.dyn, scenario.path(0.0), "up", "endpoint")
        plant = Plant(scenario.dyn, x0, 0.005, 0.001, scenario.options.sensors)
        meas = plant.measure()
        controller.reset(meas, scenario.path(0.0), hold)
        out = []
        for i in range(160):
            if i:
                meas = plant.measure()
            if i == 120:
                controller.resume()
            out.append(controller.step(meas, scenario.path((i + 1) * 0.005)))
            plant.advance(out[-1])
        return np.array(out)

    ref = torques(float_law(scenario))
    mine = torques(PhysicalProgramController(scenario, FloatBackend()))
    assert np.max(np.abs(mine - ref)) < 1e-7
    assert np.max(np.abs(mine[121] - mine[119])) > 0.0      # the seed changed something


@pytest.fixture(scope="module")
def nominal_plan():
    # the planner's own machinery over short runs of its nominal and payload scenarios
    scenarios = (("paper path, trapezoidal", {"duration": DURATION}),
                 ("payload 2 kg at the tip", {"duration": DURATION, "payload": 2.0}))
    return propose_plan(adaptation="nominal", scenarios=scenarios)


def test_nominal_plan_records_its_program(nominal_plan, tmp_path):
    assert nominal_plan.adaptation == "nominal"
    assert nominal_plan.entries["phys.model_angle"].frac_bits == 31
    assert nominal_plan.entries["est.theta_applied"].source == "held"
    loaded = ScalingPlan.load(nominal_plan.save(tmp_path / "plan.json"))
    assert loaded.adaptation == "nominal" and loaded.fracs() == nominal_plan.fracs()
    with pytest.raises(PlanError, match="adaptation"):
        ScalingPlan.from_json({**nominal_plan.to_json(), "adaptation": "rlse"}, "p.json")


@pytest.mark.parametrize("lost", [(), GAPS], ids=["nominal", "gaps"])
def test_32_bit_program_tracks_like_float(scenario, nominal_plan, lost):
    reference = scenario.run(PhysicalProgramController(scenario, FloatBackend()),
                             lost_steps=lost).arrays()
    controller = PhysicalProgramController(scenario, FixedBackend(nominal_plan.fracs()))
    record = scenario.run(controller, lost_steps=lost)
    run = record.arrays()
    assert record.error is None and len(run["t"]) == len(reference["t"])
    deviation_mm = 1000 * np.max(np.abs(run["p"] - reference["p"]))
    assert deviation_mm <= 0.001                    # the bound (measured 3e-5 mm)
    # nothing saturates, the torque clamp included: one, two and three lost periods ask for
    # no more than the arm's torque limits (issue 12; the straight-line bridge of the
    # setpoints clamped joint 2's 200 N m four times here, the parabola: peak 125 / 113 N m)
    assert controller.backend.sat.as_dict() == {}
    assert controller.state.model_faults == 0 and controller.state.gain_faults == 0
    for name, words in controller.state.words().items():
        for word in words:
            assert type(word) is int and -2**31 <= word < 2**31, name
    if not lost:
        m = paper_metrics(run["t"], run["p"], run["pd"], run["eps"], scenario.arm.path.radius)
        assert m["max_ex_percent"] < 1.3 and m["max_ey_percent"] < 1.3     # the goal


@pytest.fixture(scope="module")
def payload_scenario():
    return Scenario.load(duration=DURATION, payload=2.0)


def test_float_program_with_the_estimator_equals_the_float_shipped_mode(payload_scenario):
    o = payload_scenario.options
    # the loop passes the plant's holding torque; the law, as the program, starts from its
    # nominal model's (the firmware is not told the plant's)
    law = PhysicalAdaptiveController(payload_scenario.dyn, o.period, o.poles, learn=True)
    reference = payload_scenario.run(law, lost_steps=GAPS).arrays()
    record = payload_scenario.run(LearningProgramController(payload_scenario, FloatBackend()),
                                  lost_steps=GAPS)
    run = record.arrays()
    assert record.error is None and len(run["t"]) == len(reference["t"])
    assert np.max(np.abs(run["tau"] - reference["tau"])) < 1e-7    # measured 2e-9 N m (3 s)
    np.testing.assert_allclose(run["theta"], reference["theta_applied"], atol=1e-9)
    assert reference["theta_applied"][-1][0] > 1.0      # the payload estimate is applied


def test_32_bit_program_with_the_estimator_tracks_like_float(payload_scenario):
    from reference.plant import SensorModel

    scenarios = (("paper path, trapezoidal", {"duration": DURATION}),
                 ("payload 2 kg at the tip", {"duration": DURATION, "payload": 2.0}),
                 ("12-bit encoders", {"duration": DURATION,
                                      "sensors": SensorModel(2 * np.pi / 2**12)}))
    plan = propose_plan(adaptation="physical", scenarios=scenarios)
    assert plan.adaptation == "physical" and "est.covariance" in plan.entries
    reference = payload_scenario.run(LearningProgramController(payload_scenario,
                                                               FloatBackend())).arrays()
    controller = LearningProgramController(payload_scenario, FixedBackend(plan.fracs()))
    run = payload_scenario.run(controller).arrays()
    assert 1000 * np.max(np.abs(run["p"] - reference["p"])) <= 0.001   # measured 4e-5 mm
    assert controller.backend.sat.as_dict() == {}
    est = controller.constants.estimator        # its box, normalised by the prior scale
    box = (np.array(est.upper) - np.array(est.lower)) * np.array(est.scale)
    off = np.max(np.abs(run["theta"] - reference["theta"]) / box)
    assert off < 1e-4, off        # of each parameter's range (measured 3.9e-5, this plan)
