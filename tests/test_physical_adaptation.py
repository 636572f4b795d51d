"""The shipped adaptive mode (reference/controllers/physical): its corrected model against the
bulk model of the perturbed arm built independently (``with_payload``, scaled Ks), its
estimator on data of a perturbed arm, its projection, and its closed loop against issue 12."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from reference.arm import load_arm, with_payload
from reference.cartesian import cartesian_model
from reference.cases import Options, Scenario
from reference.controllers.physical.controller import PhysicalAdaptiveController
from reference.controllers.physical.estimator import PhysicalEstimator
from reference.controllers.physical.model import CorrectedModel
from reference.dynamics import ArmDynamics
from reference.loop import run_closed_loop
from reference.metrics import tracking_error_percent

ARMS = ("paper-two-link", "three-link-two-flexible")


def scaled_stiffness(arm, scale: float, damping: float | None = None):
    """The arm with every Ks multiplied by ``scale`` (and Kd set to ``damping``)."""
    bodies = tuple(b if b.actuated else replace(
        b, fictitious_stiffness=b.fictitious_stiffness * scale,
        fictitious_damping=b.fictitious_damping if damping is None else damping)
        for b in arm.bodies)
    return replace(arm, bodies=bodies)


def true_theta(model: CorrectedModel, payload: float, scale: float, damping_change: float,
               bias: np.ndarray | None = None) -> np.ndarray:
    lay = model.layout
    theta = np.zeros(lay.size)
    theta[lay.payload] = payload
    theta[lay.stiffness] = scale - 1.0
    theta[lay.damping] = damping_change
    if bias is not None:
        theta[lay.bias] = bias
    return theta


@pytest.mark.parametrize("arm_name", ARMS)
def test_regressor_explains_the_perturbed_arm_exactly(arm_name):
    """r = Phi theta when (x, x_dot, x_dd) obey the perturbed arm's own dynamics (2.1)-(2.2)."""
    arm = load_arm(arm_name)
    model = CorrectedModel(ArmDynamics(arm))
    plant = ArmDynamics(with_payload(scaled_stiffness(arm, 1.4, damping=0.7), 2.5))
    rng = np.random.default_rng(3)
    bias = rng.normal(0.0, 3.0, arm.n)
    for _ in range(5):
        x = rng.normal(0.0, 0.6, plant.size)
        x_dot = rng.normal(0.0, 1.0, plant.size)
        tau = rng.normal(0.0, 40.0, arm.n)
        x_dd = plant.acceleration(x, x_dot, tau - bias)      # the bias torque is lost on the arm
        theta = true_theta(model, 2.5, 1.4, 0.7 - model.damping0, bias)
        residual = model.nominal_residual(x, x_dot, x_dd, tau)
        np.testing.assert_allclose(model.regressor(x, x_dot, x_dd) @ theta, residual,
                                   atol=1e-9 * (1 + np.abs(residual).max()))


@pytest.mark.parametrize("arm_name", ARMS)
def test_corrected_cartesian_model_is_the_payload_arms_model(arm_name):
    arm = load_arm(arm_name)
    model = CorrectedModel(ArmDynamics(arm))
    heavy = ArmDynamics(with_payload(arm, 3.0))
    rng = np.random.default_rng(4)
    x, x_dot = rng.normal(0.0, 0.5, heavy.size), rng.normal(0.0, 1.0, heavy.size)
    expected = cartesian_model(heavy, x, x_dot)
    got = model.cartesian(x, x_dot, true_theta(model, 3.0, 1.0, 0.0))
    for name in ("A", "B", "c", "E"):
        np.testing.assert_allclose(getattr(got, name), getattr(expected, name),
                                   rtol=1e-10, atol=1e-10)


def test_estimator_recovers_payload_and_stiffness_from_a_moving_arm():
    """Open loop (torques not from the estimate): a 3 kg payload and Ks x0.6 are found."""
    arm = load_arm("paper-two-link")
    model = CorrectedModel(ArmDynamics(arm))
    plant = ArmDynamics(with_payload(scaled_stiffness(arm, 0.6), 3.0))
    estimator = PhysicalEstimator(model, 0.005)
    period, substeps = 0.005, 5
    x, v = np.array([-0.3, 0.9, -0.05]), np.zeros(3)
    x[2] = -plant.gravity_torque(x)[2] / plant.fictitious_stiffness[0, 0]   # near rest
    hold = plant.gravity_torque(x)[:2]
    estimator.start(x, hold)
    torques = [hold, hold]
    for k in range(400):
        tau = hold + np.array([30.0 * math.sin(3.0 * k * period), 12.0 * math.sin(5.0 * k
                                                                                  * period)])
        for _ in range(substeps):                                          # RK4, h = 1 ms
            h = period / substeps
            a1 = plant.acceleration(x, v, tau)
            a2 = plant.acceleration(x + h / 2 * v, v + h / 2 * a1, tau)
            a3 = plant.acceleration(x + h / 2 * (v + h / 2 * a1), v + h / 2 * a2, tau)
            a4 = plant.acceleration(x + h * (v + h / 2 * a2), v + h * a3, tau)
            x = x + h / 6 * (v + 2 * (v + h / 2 * a1) + 2 * (v + h / 2 * a2) + (v + h * a3))
            v = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        torques = [tau, torques[0]]
        estimator.update(x, 0.5 * (torques[0] + torques[1]))
    theta = estimator.theta
    assert theta[model.layout.payload] == pytest.approx(3.0, rel=0.05)
    assert theta[model.layout.stiffness][0] == pytest.approx(-0.4, abs=0.02)


def test_estimate_stays_in_its_box_whatever_the_data():
    model = CorrectedModel(ArmDynamics(load_arm("paper-two-link")))
    estimator = PhysicalEstimator(model, 0.005)
    x = np.array([-0.3, 0.9, -0.1])
    estimator.start(x, np.zeros(2))
    rng = np.random.default_rng(5)
    for _ in range(300):
        estimator.update(x + rng.normal(0.0, 0.05, 3), rng.normal(0.0, 500.0, 2))
        assert np.all(estimator.theta >= estimator.lower - 1e-12)
        assert np.all(estimator.theta <= estimator.upper + 1e-12)
    # a physical damper: Kd0 + dKd never negative
    assert np.all(model.damping0 + estimator.theta[model.layout.damping] >= -1e-12)


def closed_loop(payload: float = 0.0, scale: float = 1.0, quantum: float = 0.0,
                duration: float = 4.0):
    from reference.plant import SensorModel

    sensors = SensorModel(quantum)
    scenario = Scenario.load("paper-two-link", sensors=sensors, duration=duration)
    controller = scenario.make_controller("adaptive")
    plant = ArmDynamics(with_payload(scaled_stiffness(scenario.arm, scale), payload)
                        if payload else scaled_stiffness(scenario.arm, scale))
    record = run_closed_loop(plant, controller, scenario.path, duration, sensors=sensors)
    arrays = record.arrays()
    assert record.error is None
    return controller, tracking_error_percent(arrays["t"], arrays["p"], arrays["pd"], 0.2,
                                              stop=duration)


def test_shipped_mode_is_the_default_adaptive_case():
    assert Options().adaptation == "physical"
    assert isinstance(Scenario.load().make_controller("adaptive"), PhysicalAdaptiveController)
    with pytest.raises(ValueError, match="adaptation: 'rls' is not one of physical, paper"):
        Options(adaptation="rls")


def test_heavy_payload_is_learnt_and_tracked():
    """Issue 12: with 4 kg at the tip the shipped mode adapts (the estimate is applied and
    near 4 kg) and tracks within the 1.3 % nominal bound over the first 2 s."""
    controller, (ex, ey) = closed_loop(payload=4.0, duration=2.0)
    theta = controller.estimator.theta
    assert theta[controller.model.layout.payload] == pytest.approx(4.0, rel=0.05)
    assert controller.supervisor.using_estimate
    assert ex <= 1.3 and ey <= 1.3


def test_twelve_bit_encoders_track_within_five_percent():
    """Issue 12: a 12-bit encoder on the nominal arm tracks within 5 % of the radius."""
    _, (ex, ey) = closed_loop(quantum=2 * math.pi / 2**12, duration=2.0)
    assert ex <= 5.0 and ey <= 5.0


def test_lost_steps_are_bridged():
    """Two lost periods at eight times along the path (what one dropped CAN frame costs):
    the gap guard keeps the nominal bound of issue 12 with ideal sensors."""
    scenario = Scenario.load("paper-two-link", duration=4.0)
    lost = [i + j for i in range(50, 800, 100) for j in (0, 1)]
    controller = scenario.make_controller("adaptive")
    record = run_closed_loop(scenario.dyn, controller, scenario.path, 4.0, lost_steps=lost)
    arrays = record.arrays()
    assert record.error is None
    ex, ey = tracking_error_percent(arrays["t"], arrays["p"], arrays["pd"], 0.2)
    assert ex <= 1.3 and ey <= 1.3


@pytest.mark.parametrize(("arm_name", "starts", "duration"),
                         [("paper-two-link", (100, 600), 3.2),
                          ("three-link-two-flexible", (200,), 1.3)])
@pytest.mark.parametrize("periods", [1, 2])
def test_lost_periods_ask_for_no_torque_beyond_the_actuators(arm_name, starts, duration,
                                                            periods):
    """Issue 12: one or two lost periods never ask for more than the arm's torque limits (the
    requirement: the actuators' saturation, 400 / 200 N m on the paper arm, 400 / 200 / 50 on
    the three-link one). Where: the straight-line bridge of the setpoints asked 250-342 N m of
    the paper arm's joint 2 (lost at 0.5 and 3 s) and 53 N m of the three-link arm's joint 3
    (two lost at 1 s)."""
    scenario = Scenario.load(arm_name, duration=duration)
    limits = np.array(scenario.dyn.arm.torque_limits)
    lost = [i + j for i in starts for j in range(periods)]
    controller = scenario.make_controller("adaptive")
    record = run_closed_loop(scenario.dyn, controller, scenario.path, duration,
                             lost_steps=lost)
    assert record.error is None
    peak = np.max(np.abs(record.arrays()["tau"]), axis=0)
    assert controller.actuator.clamps == 0          # the law asked for it, not the clamp
    assert np.all(peak < limits), f"peak torque {peak} N m against limits {limits} N m"


def test_a_gap_makes_the_estimator_wait_for_three_measured_samples():
    scenario = Scenario.load("paper-two-link")
    controller = scenario.make_controller("adaptive")
    x0, hold = scenario.initial_state()
    from reference.plant import Plant

    plant = Plant(scenario.dyn, x0)
    controller.reset(plant.measure(), scenario.path(0.0), hold)
    for i in range(20):
        controller.step(plant.measure(), scenario.path((i + 1) * 0.005))
        plant.advance(hold)
    assert controller.estimator.learning
    controller.lost_steps(2)
    learning = []
    for i in range(20, 32):
        controller.step(plant.measure(), scenario.path((i + 1) * 0.005))
        learning.append(controller.estimator.learning)
        plant.advance(hold)
    # the third call after the gap has the first three measured samples and restarts the
    # filters; the estimate learns again at their 8th sample (warmup = 8), the 10th call
    assert controller.estimator.settings.warmup == 8
    assert learning == [False] * 9 + [True] * 3


def test_resume_seeds_from_the_measurement_without_an_acceleration_spike():
    """Leaving a safe state on a moving path: the first step has no feedforward (histories at
    the present setpoint), the second takes the path's rate from its two setpoints, so
    D2 p^d = 0 there instead of a jump from rest to the path's speed in one period."""
    scenario = Scenario.load("paper-two-link")
    controller = scenario.make_controller("adaptive")
    x0, hold = scenario.initial_state()
    from reference.plant import Plant

    plant = Plant(scenario.dyn, x0)
    controller.reset(plant.measure(), scenario.path(0.0), hold)
    controller.resume()
    t = 1.5                                                  # cruising: the path moves
    controller.step(plant.measure(), scenario.path(t))
    first = controller.setpoints.samples
    np.testing.assert_array_equal(first[0], first[2])
    controller.step(plant.measure(), scenario.path(t + 0.005))
    pd_k, pd_k1, pd_k2 = controller.setpoints.samples
    np.testing.assert_allclose(pd_k - 2 * pd_k1 + pd_k2, 0.0, atol=1e-15)
    np.testing.assert_allclose(pd_k - pd_k1, scenario.path(t + 0.005) - scenario.path(t))
