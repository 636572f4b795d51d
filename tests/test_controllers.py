"""Tests for reference.controllers: input checking, the gain formulas (3.8), (3.11)-(3.12), pole
choice, the excitation signal, and the torque every controller applies at rest."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from reference.arm import load_arm
from reference.controllers.adaptive import (
    AdaptiveController,
    initial_estimate,
    triangle_excitation,
)
from reference.controllers.collocated import CollocatedController
from reference.controllers.composite import CompositeController
from reference.controllers.gains import (
    PolePlacement,
    discrete_pole,
    fast_gains,
    minimum_norm_solve,
    slow_gains,
)
from reference.controllers.physical.controller import PhysicalAdaptiveController
from reference.dynamics import ArmDynamics
from reference.inverse_kinematics import static_equilibrium
from reference.plant import Measurement

ARMS = ("paper-two-link", "three-link-two-flexible")
T = 0.005
KINDS = ("collocated", "collocated-static", "composite", "adaptive", "physical")


@dataclasses.dataclass
class Setup:
    dyn: ArmDynamics
    x0: np.ndarray
    p0: np.ndarray
    meas: Measurement
    holding: np.ndarray


@pytest.fixture(scope="module", params=ARMS)
def setup(request) -> Setup:
    arm = load_arm(request.param)
    dyn = ArmDynamics(arm)
    p0 = np.array([arm.path.centre[0] + arm.path.radius, arm.path.centre[1]])
    if dyn.n == 3:
        p0 = np.append(p0, arm.path.orientation)
    x0 = static_equilibrium(dyn, p0, elbow=arm.path.elbow)
    meas = Measurement(x0[: dyn.n].copy(), x0[dyn.n:].copy(), dyn.endpoint(x0))
    return Setup(dyn, x0, p0, meas, dyn.gravity_torque(x0)[: dyn.n])


def make(kind: str, s: Setup):
    if kind == "collocated":
        return CollocatedController(s.dyn, T)
    if kind == "collocated-static":
        return CollocatedController(s.dyn, T, static_compensation=True)
    if kind == "composite":
        return CompositeController(s.dyn, T)
    if kind == "physical":
        return PhysicalAdaptiveController(s.dyn, T)
    return AdaptiveController(s.dyn, initial_estimate(s.dyn, s.x0, T), T)


# -- input checking ---------------------------------------------------------------------------
def _bad_inputs(s: Setup):
    """(label, measurement, setpoint) with exactly one quantity of the wrong dimension."""
    meas, p = s.meas, s.p0
    yield "q", dataclasses.replace(meas, q=np.append(meas.q, 0.0)), p
    yield "q", dataclasses.replace(meas, q=meas.q[:-1]), p
    yield "delta", dataclasses.replace(meas, delta=np.append(meas.delta, 0.0)), p
    yield "delta", dataclasses.replace(meas, delta=np.zeros(0)), p
    yield "p", dataclasses.replace(meas, p=meas.p[:-1]), p
    yield "p", dataclasses.replace(meas, p=np.append(meas.p, 0.0)), p
    yield "setpoint p_d", meas, np.append(p, 0.0)
    yield "setpoint p_d", meas, p[:-1]
    yield "setpoint p_d", meas, p[:, None]


@pytest.mark.parametrize("kind", KINDS)
def test_wrong_dimension_rejected_in_reset_and_step(kind, setup):
    controller = make(kind, setup)
    for label, meas, setpoint in _bad_inputs(setup):
        with pytest.raises(ValueError) as info:
            controller.reset(meas, setpoint, setup.holding)
        assert f"{label} has shape" in str(info.value)
    controller.reset(setup.meas, setup.p0, setup.holding)
    for label, meas, setpoint in _bad_inputs(setup):
        with pytest.raises(ValueError) as info:
            controller.step(meas, setpoint)
        assert f"{label} has shape" in str(info.value)
    # still usable after the rejected inputs
    assert np.shape(controller.step(setup.meas, setup.p0)) == (setup.dyn.n,)


@pytest.mark.parametrize("kind", KINDS)
def test_holding_torque_at_rest(kind, setup):
    """At rest in static equilibrium with p_d = p, every controller except the rigid collocated
    one (whose rigid set-point differs from the sagging arm) applies the holding torque."""
    controller = make(kind, setup)
    controller.reset(setup.meas, setup.p0, setup.holding)
    tau = controller.step(setup.meas, setup.p0)
    assert tau.shape == (setup.dyn.n,)
    assert np.all(np.isfinite(tau))
    if kind == "collocated":
        assert not np.allclose(tau, setup.holding, atol=1e-3)
    else:
        np.testing.assert_allclose(tau, setup.holding, rtol=1e-7, atol=1e-7)


def test_adaptive_estimate_unchanged_at_rest(setup):
    """Theta_0 explains the rest state exactly (y = Theta_0 phi = 0), so the RLSE keeps it."""
    theta0 = initial_estimate(setup.dyn, setup.x0, T)
    controller = AdaptiveController(setup.dyn, theta0, T)
    controller.reset(setup.meas, setup.p0, setup.holding)
    phi, y = controller.regression_sample()
    np.testing.assert_allclose(y, 0.0, atol=1e-15)
    np.testing.assert_allclose(theta0 @ phi, 0.0, atol=1e-9)
    controller.step(setup.meas, setup.p0)
    np.testing.assert_allclose(controller.rlse.theta, theta0, rtol=0, atol=1e-9)


@pytest.mark.parametrize("shape_change", [(0, 1), (1, 0), (0, -1), (-1, -1)])
def test_adaptive_rejects_theta0_of_wrong_shape(setup, shape_change):
    size = setup.dyn.size
    theta0 = np.zeros((size + shape_change[0], size + 1 + shape_change[1]))
    with pytest.raises(ValueError, match="theta0"):
        AdaptiveController(setup.dyn, theta0, T)


def test_adaptive_rejects_flat_theta0(setup):
    theta0 = initial_estimate(setup.dyn, setup.x0, T)
    with pytest.raises(ValueError, match="theta0"):
        AdaptiveController(setup.dyn, theta0.ravel(), T)


def test_initial_estimate_shape(setup):
    size = setup.dyn.size
    theta0 = initial_estimate(setup.dyn, setup.x0, T)
    assert theta0.shape == (size, size + 1)


def test_bad_choices_rejected(setup):
    with pytest.raises(ValueError, match="poles"):
        CollocatedController(setup.dyn, T, poles="nonsense")
    with pytest.raises(ValueError, match="eps_bar"):
        CompositeController(setup.dyn, T, eps_bar="nonsense")
    theta0 = initial_estimate(setup.dyn, setup.x0, T)
    with pytest.raises(ValueError, match="regressor"):
        AdaptiveController(setup.dyn, theta0, T, regressor="nonsense")


# -- fast gains (3.8) -------------------------------------------------------------------------
def _random_fast_problem(rng, m, n):
    e_ep = rng.normal(size=(m, n))
    e_ee = rng.normal(size=(m, m))
    e_ee = e_ee @ e_ee.T + np.eye(m)
    stiffness = np.diag(rng.uniform(50.0, 500.0, m))
    z1, z2 = PolePlacement.choose("formula", T).fast_z(m)
    return e_ep, e_ee, stiffness, z1, z2


@pytest.mark.parametrize(("m", "n"), [(1, 1), (2, 2), (3, 3), (1, 2), (1, 3), (2, 3)])
def test_fast_gains_satisfy_3_8(m, n):
    rng = np.random.default_rng(100 + 10 * m + n)
    e_ep, e_ee, stiffness, z1, z2 = _random_fast_problem(rng, m, n)
    k1, k2 = fast_gains(e_ep, e_ee, stiffness, z1, z2, T)
    assert k1.shape == (n, m) and k2.shape == (n, m)
    identity = np.eye(m)
    spring = identity + e_ee @ (T**2 * stiffness)
    rhs1 = -(spring @ z1 + 2 * identity) / T**2
    rhs2 = -(spring @ z2 - identity) / T**2
    scale = np.max(np.abs(rhs1))
    np.testing.assert_allclose(e_ep @ k1, rhs1, rtol=1e-10, atol=1e-10 * scale)
    np.testing.assert_allclose(e_ep @ k2, rhs2, rtol=1e-10, atol=1e-10 * scale)
    if m < n:   # minimum-norm solution (erratum 3)
        pinv = np.linalg.pinv(e_ep)
        np.testing.assert_allclose(k1, pinv @ rhs1, rtol=1e-9, atol=1e-9 * scale)
        np.testing.assert_allclose(k2, pinv @ rhs2, rtol=1e-9, atol=1e-9 * scale)


def test_fast_gains_close_the_fast_loop():
    """The fast error recursion D2 eps_k = T^2 [E_ee (-Ks eps_k) + E_ep (K1 eps_{k-1} + K2
    eps_{k-2})] becomes (I + T^2 E_ee Ks)(eps_k + Z1 eps_{k-1} + Z2 eps_{k-2}) = 0 (3.9): all
    its roots sit at the fast double pole, also for m < n."""
    rng = np.random.default_rng(7)
    for m, n in ((1, 2), (2, 3), (2, 2)):
        e_ep, e_ee, stiffness, z1, z2 = _random_fast_problem(rng, m, n)
        k1, k2 = fast_gains(e_ep, e_ee, stiffness, z1, z2, T)
        lead = np.eye(m) + T**2 * e_ee @ stiffness
        c1 = np.linalg.solve(lead, -2 * np.eye(m) - T**2 * e_ep @ k1)
        c2 = np.linalg.solve(lead, np.eye(m) - T**2 * e_ep @ k2)
        np.testing.assert_allclose(c1, z1, atol=1e-9)
        np.testing.assert_allclose(c2, z2, atol=1e-9)
        companion = np.block([[-c1, -c2], [np.eye(m), np.zeros((m, m))]])
        fast = PolePlacement.choose("formula", T).fast
        np.testing.assert_allclose(np.linalg.eigvals(companion), fast, atol=1e-6)


def test_minimum_norm_solve_rejects_m_greater_than_n():
    with pytest.raises(ValueError):
        minimum_norm_solve(np.ones((3, 2)), np.ones((3, 3)))


# -- slow gains (3.11)-(3.12) -----------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("poles", ["formula", "printed"])
def test_slow_gains_place_the_double_pole(n, poles):
    rng = np.random.default_rng(200 + n)
    root = rng.normal(size=(n, n))
    a = root @ root.T + n * np.eye(n)
    b = np.diag(rng.uniform(0.1, 5.0, n))
    placement = PolePlacement.choose(poles, T)
    z1, z2 = placement.slow_z(n)
    k1, k2 = slow_gains(a, b, z1, z2, T)
    lead = a + T * b
    c1 = -2 * a - T * b + T**2 * k1
    c2 = a + T**2 * k2
    # (3.11) = (A + T B)(e_k + Z1 e_{k-1} + Z2 e_{k-2}): compare the polynomial coefficients
    z0 = placement.slow
    np.testing.assert_allclose(np.linalg.solve(lead, c1), -2 * z0 * np.eye(n), atol=1e-9)
    np.testing.assert_allclose(np.linalg.solve(lead, c2), z0**2 * np.eye(n), atol=1e-9)
    # and the companion matrix of the recursion has every root at z0
    companion = np.block([[-np.linalg.solve(lead, c1), -np.linalg.solve(lead, c2)],
                          [np.eye(n), np.zeros((n, n))]])
    roots = np.linalg.eigvals(companion)
    np.testing.assert_allclose(roots, z0, atol=1e-6)


def test_collocated_gains_follow_the_mass_matrix(setup):
    """K_q1, K_q2 (5.4) are slow_gains at the arm's A_qq, B_qq."""
    dyn, x = setup.dyn, setup.x0
    n = dyn.n
    z1, z2 = PolePlacement.choose("formula", T).slow_z(n)
    a_qq = dyn.mass_matrix(x)[:n, :n]
    k1, k2 = slow_gains(a_qq, dyn.damping_matrix[:n, :n], z1, z2, T)
    identity = np.eye(n)
    lead = a_qq + T * dyn.damping_matrix[:n, :n]
    np.testing.assert_allclose(T**2 * k1, a_qq + lead @ (z1 + identity), rtol=1e-12)
    np.testing.assert_allclose(T**2 * k2, T * dyn.damping_matrix[:n, :n] + lead @ (z2 - identity),
                               rtol=1e-12, atol=1e-12)


# -- poles, excitation ------------------------------------------------------------------------
def test_pole_placement_formula():
    placement = PolePlacement.choose("formula", 0.005)
    assert placement.slow == 1 / (1 + 20 * 0.005)
    assert placement.fast == pytest.approx(1 / (1 + 60 * 0.005), rel=1e-15)
    assert discrete_pole(-20.0, 0.01) == pytest.approx(0.8333, abs=5e-5)
    assert discrete_pole(-60.0, 0.01) == pytest.approx(0.6250, abs=1e-12)


def test_pole_placement_printed():
    placement = PolePlacement.choose("printed", 0.005)
    assert (placement.slow, placement.fast) == (0.8333, 0.6250)
    z1, z2 = placement.fast_z(2)
    np.testing.assert_array_equal(z1, -2 * 0.625 * np.eye(2))
    np.testing.assert_array_equal(z2, 0.625**2 * np.eye(2))


def test_pole_placement_rejects_unknown():
    with pytest.raises(ValueError, match="poles"):
        PolePlacement.choose("nonsense", 0.005)


@pytest.mark.parametrize(
    ("period", "expected"),
    [(3, [0.0, 100 / 3, -100 / 3]), (5, [0.0, 40.0, 20.0, -20.0, -40.0])],
)
def test_triangle_excitation_samples(period, expected):
    samples = [triangle_excitation(k, period, 50.0) for k in range(3 * period)]
    np.testing.assert_allclose(samples, expected * 3, rtol=1e-12, atol=1e-12)
    assert sum(samples[:period]) == pytest.approx(0.0, abs=1e-12)     # zero mean


def test_adaptive_excitation_uses_default_periods(setup):
    controller = AdaptiveController(setup.dyn, initial_estimate(setup.dyn, setup.x0, T), T)
    periods = (3, 5, 7)[: setup.dyn.n]
    for k in range(12):
        expected = [triangle_excitation(k, p, 50.0) for p in periods]
        np.testing.assert_allclose(controller.excitation(k), expected)


# -- the actuator clamp ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["composite", "physical"])
def test_the_float_laws_clamp_at_the_arms_torque_limits_and_count_it(setup, kind):
    """An end-point measured 1 cm off the path asks more than the actuators give (the slow
    part alone: A_pp (2 - 2z) / T^2 times 1 cm is thousands of N m): each joint's torque is held at
    the arm spec's torque_limit, as the firmware's integers hold it, and every clamped joint
    torque is counted."""
    s = setup
    limits = np.array(s.dyn.arm.torque_limits)
    controller = make(kind, s)
    controller.reset(s.meas, s.p0, s.holding)
    off = dataclasses.replace(s.meas, p=s.meas.p + np.eye(len(s.p0))[1] * 0.01)
    torques = [controller.step(off, s.p0) for _ in range(3)]
    assert all(np.all(np.abs(tau) <= limits) for tau in torques)
    at_limit = sum(int(np.sum(np.isclose(np.abs(tau), limits))) for tau in torques)
    assert at_limit > 0 and controller.actuator.clamps == at_limit
    controller.reset(s.meas, s.p0, s.holding)
    assert controller.actuator.clamps == 0
    controller.step(s.meas, s.p0)                  # at rest on the path: no clamp
    assert controller.actuator.clamps == 0
