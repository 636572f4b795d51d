"""Tests for reference.dynamics, reference.cartesian and reference.inverse_kinematics.

The oracle for the mass matrix, the bias and the full equations of motion is an independent
Lagrangian derivation with sympy, built directly from the Body list (it never calls
``ArmDynamics``); energy conservation, finite differences and the cartesian identities check the
rest.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sympy as sp

from reference.arm import ArmSpec, load_arm
from reference.cartesian import cartesian_model, task_jacobian
from reference.dynamics import ArmDynamics
from reference.inverse_kinematics import static_equilibrium
from reference.plant import Plant

ARMS = ("paper-two-link", "three-link-two-flexible")


@pytest.fixture(scope="module", params=ARMS)
def arm(request) -> ArmSpec:
    return load_arm(request.param)


@pytest.fixture(scope="module")
def dyn(arm) -> ArmDynamics:
    return ArmDynamics(arm)


def random_state(rng: np.random.Generator, size: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A random [q; delta] (large joint angles, small deflections) and a random rate."""
    x = np.concatenate([rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.3, 0.3, size - n)])
    x_dot = rng.uniform(-3.0, 3.0, size)
    return x, x_dot


# -- independent Lagrangian derivation --------------------------------------------------------
class Lagrangian:
    """Planar chain from the Body list, chain order, relative angles theta_1..theta_N."""

    def __init__(self, arm: ArmSpec):
        bodies = arm.bodies
        count = len(bodies)
        th = sp.symbols(f"th0:{count}", real=True)
        w = sp.symbols(f"w0:{count}", real=True)
        acc = sp.symbols(f"a0:{count}", real=True)
        g = sp.Float(arm.gravity)

        kinetic = sp.Integer(0)
        gravity_potential = sp.Integer(0)
        spring_potential = sp.Integer(0)
        joint = sp.Matrix([0, 0])
        phi = sp.Integer(0)
        for i, body in enumerate(bodies):
            phi = phi + th[i]
            direction = sp.Matrix([sp.cos(phi), sp.sin(phi)])
            com = joint + sp.Float(body.com_distance) * direction
            velocity = com.jacobian(sp.Matrix(th)) * sp.Matrix(w)
            omega = sum(w[: i + 1])
            kinetic += sp.Rational(1, 2) * sp.Float(body.mass) * (velocity.T * velocity)[0]
            kinetic += sp.Rational(1, 2) * sp.Float(body.inertia) * omega**2
            if body.actuated:
                kinetic += sp.Rational(1, 2) * sp.Float(body.actuator_inertia) * w[i] ** 2
            else:
                spring_potential += (sp.Rational(1, 2) * sp.Float(body.fictitious_stiffness)
                                     * th[i] ** 2)
            gravity_potential += sp.Float(body.mass) * g * com[1]
            joint = joint + sp.Float(body.length) * direction

        def euler_lagrange(lagrangian, with_acceleration: bool) -> list:
            """d/dt dL/dw_i - dL/dth_i, time derivative by the chain rule."""
            rows = []
            for i in range(count):
                momentum = sp.diff(lagrangian, w[i])
                row = sum(sp.diff(momentum, th[j]) * w[j] for j in range(count))
                if with_acceleration:
                    row += sum(sp.diff(momentum, w[j]) * acc[j] for j in range(count))
                rows.append(row - sp.diff(lagrangian, th[i]))
            return rows

        mass = sp.hessian(kinetic, w)
        bias = euler_lagrange(kinetic - gravity_potential, with_acceleration=False)
        full = euler_lagrange(kinetic - gravity_potential - spring_potential,
                              with_acceleration=True)
        self._mass = sp.lambdify([th], mass, "numpy", cse=True)
        self._bias = sp.lambdify([th, w], bias, "numpy", cse=True)
        self._full = sp.lambdify([th, w, acc], full, "numpy", cse=True)
        self.order = np.array(arm.actual_index + arm.fictitious_index)

    def _chain(self, x):
        theta = np.empty(len(self.order))
        theta[self.order] = x
        return theta

    def mass_matrix(self, x):
        """Hessian of T in theta_dot, permuted to [q; delta] order."""
        chain = np.array(self._mass(self._chain(x)), dtype=float)
        return chain[np.ix_(self.order, self.order)]

    def bias(self, x, x_dot):
        """The Euler-Lagrange terms not multiplying theta_dd, spring excluded ([q; delta])."""
        chain = np.array(self._bias(self._chain(x), self._chain(x_dot)), dtype=float)
        return chain[self.order]

    def residual(self, x, x_dot, x_dd):
        """d/dt dL/dqdot - dL/dq with the spring in L, [q; delta] order."""
        chain = np.array(self._full(self._chain(x), self._chain(x_dot), self._chain(x_dd)),
                         dtype=float)
        return chain[self.order]


@pytest.fixture(scope="module")
def lagrangian(arm) -> Lagrangian:
    return Lagrangian(arm)


# -- mass matrix ------------------------------------------------------------------------------
def test_mass_matrix_symmetric_positive_definite(dyn):
    rng = np.random.default_rng(1)
    for _ in range(50):
        x, _ = random_state(rng, dyn.size, dyn.n)
        a = dyn.mass_matrix(x)
        assert a.shape == (dyn.size, dyn.size)
        np.testing.assert_allclose(a, a.T, rtol=0, atol=1e-13)
        assert np.min(np.linalg.eigvalsh(a)) > 0


def test_mass_matrix_matches_lagrangian(dyn, lagrangian):
    rng = np.random.default_rng(2)
    for _ in range(20):
        x, _ = random_state(rng, dyn.size, dyn.n)
        np.testing.assert_allclose(dyn.mass_matrix(x), lagrangian.mass_matrix(x),
                                   rtol=1e-10, atol=1e-10)


def test_bias_matches_lagrangian(dyn, lagrangian):
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, x_dot = random_state(rng, dyn.size, dyn.n)
        np.testing.assert_allclose(dyn.bias(x, x_dot), lagrangian.bias(x, x_dot),
                                   rtol=1e-10, atol=1e-10)


def test_gravity_torque_is_bias_at_rest(dyn, lagrangian):
    rng = np.random.default_rng(4)
    x, _ = random_state(rng, dyn.size, dyn.n)
    zero = np.zeros(dyn.size)
    np.testing.assert_allclose(dyn.gravity_torque(x), lagrangian.bias(x, zero),
                               rtol=1e-10, atol=1e-10)


def test_acceleration_satisfies_euler_lagrange(dyn, lagrangian):
    """Forward dynamics solves the full equations with Q = [tau; -Kd delta_dot] - B x_dot."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        x, x_dot = random_state(rng, dyn.size, dyn.n)
        tau = rng.uniform(-50.0, 50.0, dyn.n)
        x_dd = dyn.acceleration(x, x_dot, tau)
        force = np.concatenate([tau, -dyn.fictitious_damping @ x_dot[dyn.n:]])
        force -= dyn.damping_matrix @ x_dot
        np.testing.assert_allclose(lagrangian.residual(x, x_dot, x_dd), force,
                                   rtol=1e-10, atol=1e-9)


def test_damping_and_spring_terms(dyn, arm):
    """B acts on the actual joint rates only; tau_delta = -Ks delta - Kd delta_dot (2.2)."""
    n, size = dyn.n, dyn.size
    expected_b = np.zeros((size, size))
    expected_b[:n, :n] = np.diag([arm.bodies[i].actuator_damping for i in arm.actual_index])
    np.testing.assert_array_equal(dyn.damping_matrix, expected_b)
    rng = np.random.default_rng(6)
    x, x_dot = random_state(rng, size, n)
    tau = rng.normal(size=n)
    ks = np.array([arm.bodies[i].fictitious_stiffness for i in arm.fictitious_index])
    kd = np.array([arm.bodies[i].fictitious_damping for i in arm.fictitious_index])
    np.testing.assert_allclose(dyn.generalized_force(x, x_dot, tau),
                               np.concatenate([tau, -ks * x[n:] - kd * x_dot[n:]]))


# -- energy -----------------------------------------------------------------------------------
def conservative(arm: ArmSpec) -> ArmSpec:
    bodies = tuple(dataclasses.replace(b, fictitious_damping=0.0, actuator_damping=0.0)
                   for b in arm.bodies)
    return dataclasses.replace(arm, bodies=bodies)


def test_energy_conserved_without_damping(arm):
    dyn = ArmDynamics(conservative(arm))
    assert not np.any(dyn.damping_matrix) and not np.any(dyn.fictitious_damping)
    # swinging about the hanging pose: regular (not chaotic) motion, so the RK4 truncation error
    # (~h^4, the only energy error of a correct model) stays ~1e-8 J, far below the tolerance,
    # while kinetic and potential energy exchange several joules
    x0 = np.concatenate([[-np.pi / 2 + 0.4], np.full(dyn.n - 1, 0.3), np.full(dyn.m, 0.01)])
    plant = Plant(dyn, x0, period=0.005, step=0.001)
    plant.x_dot = np.concatenate([np.linspace(0.8, -0.8, dyn.n), np.full(dyn.m, -0.1)])
    e0 = dyn.energy(plant.x, plant.x_dot)
    energies, kinetic = [], []
    tau = np.zeros(dyn.n)
    while plant.time < 6.0 - 1e-9:
        plant.advance(tau)
        energies.append(dyn.energy(plant.x, plant.x_dot))
        kinetic.append(0.5 * plant.x_dot @ dyn.mass_matrix(plant.x) @ plant.x_dot)
    assert len(energies) == 1200
    # the motion is not trivial: kinetic energy exchanges with potential energy
    assert max(kinetic) - min(kinetic) > 1.0
    assert np.max(np.abs(np.array(energies) - e0)) < 1e-6


def test_energy_decreases_with_damping(arm):
    """With the shipped damping (B > 0) and zero torque, energy is non-increasing."""
    dyn = ArmDynamics(arm)
    x0 = np.concatenate([np.linspace(0.3, -0.6, dyn.n), np.full(dyn.m, 0.02)])
    plant = Plant(dyn, x0)
    plant.x_dot = np.concatenate([np.linspace(1.0, -1.5, dyn.n), np.full(dyn.m, -0.5)])
    energies = [dyn.energy(plant.x, plant.x_dot)]
    for _ in range(200):
        plant.advance(np.zeros(dyn.n))
        energies.append(dyn.energy(plant.x, plant.x_dot))
    assert np.all(np.diff(energies) < 1e-9)
    assert energies[-1] < energies[0] - 0.1


# -- kinematics -------------------------------------------------------------------------------
def test_jacobian_matches_finite_differences(dyn):
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(10):
        x, _ = random_state(rng, dyn.size, dyn.n)
        jac = dyn.jacobian(x)
        assert jac.shape == (dyn.n, dyn.size)
        numeric = np.column_stack([
            (dyn.endpoint(x + h * e) - dyn.endpoint(x - h * e)) / (2 * h)
            for e in np.eye(dyn.size)
        ])
        np.testing.assert_allclose(jac, numeric, rtol=0, atol=1e-8)


def test_jacobian_rate_matches_finite_differences(dyn):
    rng = np.random.default_rng(8)
    h = 1e-6
    for _ in range(10):
        x, x_dot = random_state(rng, dyn.size, dyn.n)
        numeric = (dyn.jacobian(x + h * x_dot) - dyn.jacobian(x - h * x_dot)) / (2 * h)
        np.testing.assert_allclose(dyn.jacobian_rate(x, x_dot), numeric, rtol=0, atol=1e-7)


def test_straight_arm_endpoint(dyn, arm):
    total = sum(b.length for b in arm.bodies)
    expected = [total, 0.0] + ([0.0] if dyn.n == 3 else [])
    np.testing.assert_allclose(dyn.endpoint(np.zeros(dyn.size)), expected, atol=1e-15)
    points = dyn.body_points(np.zeros(dyn.size))
    np.testing.assert_allclose(points[-1], [total, 0.0], atol=1e-15)


def test_endpoint_of_bent_arm(dyn, arm):
    """Tip = sum L_i (cos phi_i, sin phi_i) with phi_i absolute (chain order); angle for n = 3."""
    rng = np.random.default_rng(9)
    x, _ = random_state(rng, dyn.size, dyn.n)
    theta = np.empty(dyn.size)
    theta[arm.actual_index + arm.fictitious_index] = x
    phi = np.cumsum(theta)
    lengths = np.array([b.length for b in arm.bodies])
    tip = [lengths @ np.cos(phi), lengths @ np.sin(phi)]
    expected = tip + ([phi[-1]] if dyn.n == 3 else [])
    np.testing.assert_allclose(dyn.endpoint(x), expected, atol=1e-14)


# -- cartesian model --------------------------------------------------------------------------
def test_cartesian_model_reproduces_joint_accelerations(dyn):
    rng = np.random.default_rng(10)
    n = dyn.n
    for _ in range(10):
        x, x_dot = random_state(rng, dyn.size, n)
        tau = rng.uniform(-50.0, 50.0, n)
        x_dd = dyn.acceleration(x, x_dot, tau)
        jz = task_jacobian(dyn, x)
        np.testing.assert_array_equal(jz[n:, :n], 0.0)
        np.testing.assert_array_equal(jz[n:, n:], np.eye(dyn.m))
        z_dot = jz @ x_dot
        z_dd = jz @ x_dd + np.concatenate([dyn.jacobian_rate(x, x_dot) @ x_dot, np.zeros(dyn.m)])
        model = cartesian_model(dyn, x, x_dot)
        eps, eps_dot = x[n:], x_dot[n:]
        rhs = np.concatenate([tau, -dyn.fictitious_stiffness @ eps
                              - dyn.fictitious_damping @ eps_dot])
        np.testing.assert_allclose(model.A @ z_dd + model.B @ z_dot + model.c, rhs,
                                   rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(model.E, np.linalg.inv(model.A), rtol=1e-9, atol=1e-10)
        np.testing.assert_array_equal(model.B[n:, :], 0.0)


def test_b_pe_nonzero_for_paper_arm():
    dyn = ArmDynamics(load_arm("paper-two-link"))
    x = np.array([0.4, 1.2, 0.05])
    n = dyn.n
    np.testing.assert_array_equal(dyn.damping_matrix[:n, n:], 0.0)
    np.testing.assert_array_equal(dyn.damping_matrix[n:, :], 0.0)
    model = cartesian_model(dyn, x, np.zeros(dyn.size))
    assert np.max(np.abs(model.B_pe)) > 1e-3
    # B_c = B Jz^-1
    np.testing.assert_allclose(model.B, dyn.damping_matrix @ np.linalg.inv(task_jacobian(dyn, x)),
                               atol=1e-12)


# -- static equilibrium -----------------------------------------------------------------------
def _path_points(arm: ArmSpec, count: int = 6) -> list[np.ndarray]:
    centre, radius = np.array(arm.path.centre), arm.path.radius
    points = []
    for angle in np.linspace(0.0, 2 * np.pi, count, endpoint=False):
        p = centre + radius * np.array([np.cos(angle), np.sin(angle)])
        points.append(p if arm.n == 2 else np.append(p, arm.path.orientation))
    return points


def _elbow_side(dyn: ArmDynamics, arm: ArmSpec, x: np.ndarray) -> float:
    """Cross product (base->wrist) x (base->elbow): > 0 when the elbow is above the line."""
    points = dyn.body_points(x)
    elbow = points[arm.actual_index[1]]
    wrist = points[arm.actual_index[2]] if dyn.n == 3 else points[-1]
    return float(wrist[0] * elbow[1] - wrist[1] * elbow[0])


def test_static_equilibrium(dyn, arm):
    n = dyn.n
    for p in _path_points(arm):
        for elbow, sign in (("up", 1.0), ("down", -1.0)):
            x0 = static_equilibrium(dyn, p, elbow=elbow)
            np.testing.assert_allclose(dyn.endpoint(x0), p, atol=1e-10)
            hold = dyn.gravity_torque(x0)[:n]
            np.testing.assert_allclose(dyn.acceleration(x0, np.zeros(dyn.size), hold), 0.0,
                                       atol=1e-9)
            # the deflection is the static one, not zero: the arm sags under gravity
            assert np.all(np.abs(x0[n:]) > 1e-6)
            assert sign * _elbow_side(dyn, arm, x0) > 0


def test_solve_spd_solves_and_its_written_out_3x3_case_equals_the_loops_to_the_bit():
    from reference.dynamics import _solve_spd_3, _solve_spd_loops, solve_spd

    rng = np.random.default_rng(7)
    for size in (1, 2, 3, 4, 6):
        for _ in range(200):
            root = rng.normal(size=(size, size))
            matrix = root @ root.T + 0.1 * np.eye(size)
            rhs = rng.normal(size=size)
            lower = [list(matrix[i, : i + 1]) for i in range(size)]
            np.testing.assert_allclose(solve_spd(lower, list(rhs)),
                                       np.linalg.solve(matrix, rhs), rtol=1e-9, atol=1e-9)
            if size == 3:
                assert _solve_spd_3(lower, list(rhs)) == _solve_spd_loops(lower, list(rhs))
