"""Joint-space dynamics (2.1)-(2.2) and kinematics (2.3)-(2.4) of a planar bulk-model arm.

Derived once for any planar serial chain of rigid bodies (Kane's method): with the chain's
relative joint angles ``theta`` and every body's centre-of-mass Jacobian ``Jc_i``,

    M(theta) = sum_i m_i Jc_i^T Jc_i + I_i a_i a_i^T     (+ actuator inertia on actual joints)
    h(theta, theta_dot) = sum_i m_i Jc_i^T (dJc_i/dt theta_dot)           (Coriolis/centrifugal)
    g(theta) = sum_i m_i g_0 Jc_i[y, :]^T                                 (gravity along -y)

where ``a_i`` selects the joints proximal to body ``i``. Externally everything is ordered as the
paper orders it: ``x = [q; delta]`` (actual joints first, then fictitious joints), so that

    A(x) [q_dd; delta_dd] + B [q_d; delta_d] + c(x, x_d) = [tau_q; tau_delta]          # (2.1)
    tau_delta = -Ks delta - Kd delta_d                                                  # (2.2)

and the end-point p = f(q, delta) is the tip of the last body, plus the last body's absolute
angle when the arm has three actual joints (2.3), with J = [J_q, J_delta] and its rate (2.4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm import ArmSpec


@dataclass(frozen=True)
class JointState:
    """Generalised displacements and rates in the paper's order, x = [q; delta]."""

    x: np.ndarray
    x_dot: np.ndarray


class ArmDynamics:
    """Model of one arm: A, B, c, f, J, J_dot in the paper's [q; delta] ordering."""

    def __init__(self, arm: ArmSpec):
        self.arm = arm
        self.n = arm.n
        self.m = arm.m
        self.size = arm.n + arm.m
        bodies = arm.bodies
        self.lengths = np.array([b.length for b in bodies])
        self.masses = np.array([b.mass for b in bodies])
        self.com_distance = np.array([b.com_distance for b in bodies])
        self.gravity = arm.gravity
        # chain index of each entry of x = [q; delta]
        self.order = np.array(arm.actual_index + arm.fictitious_index)
        self._chain_of = np.argsort(self.order)  # position in x of each chain joint
        n_bodies = len(bodies)
        # body i lies distal to joint j (j <= i)
        self._distal = np.tril(np.ones((n_bodies, n_bodies)))
        inertia = np.array([b.inertia for b in bodies])
        rot = np.zeros((n_bodies, n_bodies))
        for i in range(n_bodies):
            rot[: i + 1, : i + 1] += inertia[i]
        rot[np.diag_indices(n_bodies)] += [b.actuator_inertia for b in bodies]
        self._rotational = rot[np.ix_(self.order, self.order)]
        #: B (2.1): actuator damping on the actual joint rates only
        self.damping_matrix = np.zeros((self.size, self.size))
        self.damping_matrix[: self.n, : self.n] = np.diag(arm.actuator_damping)
        #: Ks, Kd (2.2)
        self.fictitious_stiffness = np.diag(arm.fictitious_stiffness)
        self.fictitious_damping = np.diag(arm.fictitious_damping)

    # -- chain geometry ---------------------------------------------------------------------
    def _chain(self, x: np.ndarray):
        """Absolute angles, unit vectors and prefix sums of the link vectors along the chain."""
        phi = np.cumsum(np.asarray(x, dtype=float)[self._chain_of])
        cos, sin = np.cos(phi), np.sin(phi)
        u = np.empty((len(phi), 2))
        u[:, 0], u[:, 1] = cos, sin                 # body direction
        u_perp = np.empty((len(phi), 2))
        u_perp[:, 0], u_perp[:, 1] = -sin, cos      # d u / d phi
        prefix_perp = np.zeros((len(phi) + 1, 2))   # row k: sum_{l<k} L_l u_perp_l
        np.cumsum(self.lengths[:, None] * u_perp, axis=0, out=prefix_perp[1:])
        return phi, u, u_perp, prefix_perp

    def _com_jacobians(self, u_perp, prefix_perp) -> np.ndarray:
        """Jc[i, j, :] = d c_i / d theta_j (chain order), zero for joints distal to body i."""
        body_term = prefix_perp[:-1][:, None, :] - prefix_perp[:-1][None, :, :]
        jc = body_term + (self.com_distance[:, None] * u_perp)[:, None, :]
        return jc * self._distal[:, :, None]

    # -- (2.1) -----------------------------------------------------------------------------
    def mass_matrix(self, x: np.ndarray) -> np.ndarray:
        """A(q, delta), (n+m) x (n+m), symmetric positive definite; actuator inertia included."""
        return self.mass_matrix_and_bias(x, None)[0]

    def bias(self, x: np.ndarray, x_dot: np.ndarray) -> np.ndarray:
        """c(q, delta, q_dot, delta_dot): Coriolis, centrifugal and gravitational torques."""
        return self.mass_matrix_and_bias(x, x_dot)[1]

    def mass_matrix_and_bias(self, x: np.ndarray, x_dot: np.ndarray | None):
        """(A, c) from one pass over the chain; c is None when x_dot is None."""
        _, u, u_perp, prefix_perp = self._chain(x)
        jc = self._com_jacobians(u_perp, prefix_perp)[:, self.order, :]
        weighted = self.masses[:, None, None] * jc
        mass = np.einsum("ijd,ikd->jk", weighted, jc) + self._rotational
        if x_dot is None:
            return mass, None
        omega = np.cumsum(np.asarray(x_dot, dtype=float)[self._chain_of])
        omega_sq = omega * omega
        link_centripetal = (self.lengths * omega_sq)[:, None] * u
        prefix_centripetal = np.cumsum(link_centripetal, axis=0) - link_centripetal  # sum_{l<i}
        com_acc = -(prefix_centripetal + (self.com_distance * omega_sq)[:, None] * u)
        com_acc[:, 1] += self.gravity          # gravity enters as an upward acceleration
        return mass, np.einsum("ijd,id->j", weighted, com_acc)

    def gravity_torque(self, x: np.ndarray) -> np.ndarray:
        """The gravitational part of c (the torques that hold the arm at rest)."""
        return self.bias(x, np.zeros(self.size))

    def generalized_force(self, x: np.ndarray, x_dot: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Right-hand side of (2.1): [tau_q; -Ks delta - Kd delta_dot]  (2.2)."""
        delta, delta_dot = x[self.n:], x_dot[self.n:]
        spring = -self.fictitious_stiffness @ delta - self.fictitious_damping @ delta_dot
        return np.concatenate([tau, spring])

    def acceleration(self, x: np.ndarray, x_dot: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Forward dynamics: [q_dd; delta_dd] from (2.1)-(2.2) under actuator torques tau."""
        mass, bias = self.mass_matrix_and_bias(x, x_dot)
        rhs = self.generalized_force(x, x_dot, tau) - self.damping_matrix @ x_dot - bias
        return np.linalg.solve(mass, rhs)

    def energy(self, x: np.ndarray, x_dot: np.ndarray) -> float:
        """Kinetic + gravitational + spring energy (J); constant when Kd = B = tau = 0."""
        kinetic = 0.5 * x_dot @ self.mass_matrix(x) @ x_dot
        phi, u, _, _ = self._chain(x)
        link = self.lengths[:, None] * u
        prefix = np.vstack([np.zeros(2), np.cumsum(link, axis=0)])
        com_y = prefix[:-1, 1] + self.com_distance * u[:, 1]
        delta = x[self.n:]
        spring = 0.5 * delta @ self.fictitious_stiffness @ delta
        return float(kinetic + self.gravity * self.masses @ com_y + spring)

    # -- (2.3)-(2.4) -----------------------------------------------------------------------
    def endpoint(self, x: np.ndarray) -> np.ndarray:
        """p = f(q, delta): tip position (x, y), plus the last body's angle phi for n = 3."""
        phi, u, _, _ = self._chain(x)
        tip = self.lengths @ u
        return tip if self.n == 2 else np.array([tip[0], tip[1], phi[-1]])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """[J_q, J_delta] = d f / d [q; delta], n x (n+m)."""
        _, _, u_perp, prefix_perp = self._chain(x)
        jac = (prefix_perp[-1] - prefix_perp[:-1]).T     # column j: sum_{l >= j} L_l u_perp_l
        if self.n == 3:
            jac = np.vstack([jac, np.ones(len(self.lengths))])
        return jac[:, self.order]

    def jacobian_rate(self, x: np.ndarray, x_dot: np.ndarray) -> np.ndarray:
        """[J_q_dot, J_delta_dot], the time derivative of the Jacobian along x_dot (2.4)."""
        _, u, _, _ = self._chain(x)
        omega = np.cumsum(np.asarray(x_dot, dtype=float)[self._chain_of])
        link = -(self.lengths * omega)[:, None] * u
        suffix = np.cumsum(link[::-1], axis=0)[::-1]       # row j: sum_{l >= j}
        rate = suffix.T
        if self.n == 3:
            rate = np.vstack([rate, np.zeros(len(self.lengths))])
        return rate[:, self.order]

    def body_points(self, x: np.ndarray) -> np.ndarray:
        """Positions of the base, every joint and the tip (for drawing the arm)."""
        _, u, _, _ = self._chain(x)
        return np.vstack([np.zeros(2), np.cumsum(self.lengths[:, None] * u, axis=0)])
