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

import math
from dataclasses import dataclass

import numpy as np

from .arm import ArmSpec


def solve_spd(lower_a: list[list[float]], rhs: list[float]) -> list[float]:
    """Solve A x = rhs for a small symmetric positive-definite A by Cholesky (no pivoting
    needed); ``lower_a[i]`` is row i of A up to its diagonal (i + 1 entries).

    Plain loops on Python floats: for the plant's 3-5 unknowns several times faster than
    numpy.  Size 3 (the paper arm) takes :func:`_solve_spd_3`, the same operations in the same
    order written out, so the result is the same to the bit."""
    if len(rhs) == 3:
        return _solve_spd_3(lower_a, rhs)
    return _solve_spd_loops(lower_a, rhs)


def _solve_spd_loops(lower_a: list[list[float]], rhs: list[float]) -> list[float]:
    """:func:`solve_spd` for any size."""
    size = len(rhs)
    lower: list[list[float]] = []
    for i in range(size):
        row_a = lower_a[i]
        row = [0.0] * (i + 1)
        for j in range(i + 1):
            other = row if j == i else lower[j]
            total = row_a[j]
            if j:
                acc = row[0] * other[0]
                for k in range(1, j):
                    acc += row[k] * other[k]
                total -= acc
            row[j] = math.sqrt(total) if j == i else total / other[j]
        lower.append(row)
    y = [0.0] * size                                     # L y = rhs
    for i in range(size):
        row = lower[i]
        total = rhs[i]
        if i:
            acc = row[0] * y[0]
            for k in range(1, i):
                acc += row[k] * y[k]
            total -= acc
        y[i] = total / row[i]
    x = [0.0] * size                                     # L^T x = y
    for i in reversed(range(size)):
        total = y[i]
        if i + 1 < size:
            acc = lower[i + 1][i] * x[i + 1]
            for k in range(i + 2, size):
                acc += lower[k][i] * x[k]
            total -= acc
        x[i] = total / lower[i][i]
    return x


def _solve_spd_3(lower_a: list[list[float]], rhs: list[float]) -> list[float]:
    """:func:`solve_spd` for 3 unknowns, written out."""
    (a00,), (a10, a11), (a20, a21, a22) = lower_a
    l00 = math.sqrt(a00)
    l10 = a10 / l00
    l11 = math.sqrt(a11 - l10 * l10)
    l20 = a20 / l00
    l21 = (a21 - l20 * l10) / l11
    l22 = math.sqrt(a22 - (l20 * l20 + l21 * l21))
    y0 = rhs[0] / l00
    y1 = (rhs[1] - l10 * y0) / l11
    y2 = (rhs[2] - (l20 * y0 + l21 * y1)) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - (l10 * x1 + l20 * x2)) / l00
    return [x0, x1, x2]


@dataclass(frozen=True)
class JointState:
    """Generalised displacements and rates in the paper's order, x = [q; delta]."""

    x: np.ndarray
    x_dot: np.ndarray


class ArmDynamics:
    """Model of one arm: A, B, c, f, J, J_dot in the paper's [q; delta] ordering."""

    def __init__(self, arm: ArmSpec):
        self.arm = arm
        self._chain_key: bytes | None = None        # _chain's last x (its bytes) and result
        self._chain_value = None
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
        # the same model as Python floats in chain order, for acceleration_list
        self._scalar_lengths = [float(v) for v in self.lengths]
        self._scalar_masses = [float(v) for v in self.masses]
        self._scalar_com = [float(v) for v in self.com_distance]
        self._scalar_chain_of = [int(v) for v in self._chain_of]
        self._scalar_rotational = rot.tolist()
        #: its lower triangle row by row (the mass matrix's start in acceleration_list)
        self._rotational_lower = tuple(v for j, row in enumerate(self._scalar_rotational)
                                       for v in row[:j + 1])
        self._scalar_damping = [float(v) for v in arm.actuator_damping]
        self._scalar_stiffness = [float(v) for v in arm.fictitious_stiffness]
        self._scalar_fict_damping = [float(v) for v in arm.fictitious_damping]

    # -- chain geometry ---------------------------------------------------------------------
    def _chain(self, x: np.ndarray):
        """Absolute angles, unit vectors and prefix sums of the link vectors along the chain.

        The last result is kept, its arrays read-only, and given again while x holds the same
        values: the models ask for it several times at one state (the Jacobian, its rate, the
        mass matrix and bias), so each of those gets the arrays it would have computed."""
        x = np.asarray(x, dtype=float)
        key = x.tobytes()
        if key == self._chain_key:
            return self._chain_value
        value = self._chain_arrays(x)
        for array in value:
            array.flags.writeable = False
        self._chain_key, self._chain_value = key, value
        return value

    def _chain_arrays(self, x: np.ndarray):
        """``_chain`` computed (x a float array)."""
        phi = x[self._chain_of].cumsum()        # ndarray.cumsum: np.cumsum without its wrapper
        cos, sin = np.cos(phi), np.sin(phi)
        u = np.empty((len(phi), 2))
        u[:, 0], u[:, 1] = cos, sin                 # body direction
        u_perp = np.empty((len(phi), 2))
        u_perp[:, 0], u_perp[:, 1] = -sin, cos      # d u / d phi
        prefix_perp = np.zeros((len(phi) + 1, 2))   # row k: sum_{l<k} L_l u_perp_l
        (self.lengths[:, None] * u_perp).cumsum(axis=0, out=prefix_perp[1:])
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
        omega = np.asarray(x_dot, dtype=float)[self._chain_of].cumsum()
        omega_sq = omega * omega
        link_centripetal = (self.lengths * omega_sq)[:, None] * u
        prefix_centripetal = link_centripetal.cumsum(axis=0) - link_centripetal  # sum_{l<i}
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
        return np.array(self.acceleration_list(list(x), list(x_dot), list(tau)))

    def acceleration_list(self, x: list, x_dot: list, tau: list) -> list:
        """``acceleration`` on Python floats: the same equations as ``mass_matrix_and_bias``
        (Kane's method), evaluated in chain order with scalar arithmetic, which for a chain of
        a few bodies is several times faster than numpy on 3-element arrays (the plant's hot
        path: four evaluations per RK4 step). A chain of three bodies (the paper arm) takes
        :meth:`_acceleration_3`, the same operations in the same order written out, so the
        result is the same to the bit."""
        if self.size == 3:
            return self._acceleration_3(x, x_dot, tau)
        return self._acceleration_loops(x, x_dot, tau)

    def _generalized_force_list(self, x: list, x_dot: list, tau: list) -> list:
        """(2.1)-(2.2)'s right-hand side before the bias, [tau - B q_dot; -Ks delta - Kd
        delta_dot], in the order of x."""
        n = self.n
        rhs_x = [0.0] * self.size
        for k in range(n):
            rhs_x[k] = tau[k] - self._scalar_damping[k] * x_dot[k]
        for k in range(n, self.size):
            j = k - n
            rhs_x[k] = -self._scalar_stiffness[j] * x[k] - self._scalar_fict_damping[j] * x_dot[k]
        return rhs_x

    def _acceleration_3(self, x: list, x_dot: list, tau: list) -> list:
        """:meth:`_acceleration_loops` for three bodies, written out: the same operations on
        the same floats in the same order (the loops' sums that start from 0.0 start from
        0.0 here too), so the result is the same to the bit."""
        l0, l1, l2 = self._scalar_lengths
        m0, m1, m2 = self._scalar_masses
        r0, r1, r2 = self._scalar_com
        j0, j1, j2 = self._scalar_chain_of
        cos, sin = math.cos, math.sin
        # absolute angles and rates; prefix sums of L u_perp and of L omega^2 u (sum_{l<i})
        phi0 = 0.0 + x[j0]
        phi1 = phi0 + x[j1]
        phi2 = phi1 + x[j2]
        w0 = 0.0 + x_dot[j0]
        w1 = w0 + x_dot[j1]
        w2 = w1 + x_dot[j2]
        c0, s0, q0 = cos(phi0), sin(phi0), w0 * w0
        c1, s1, q1 = cos(phi1), sin(phi1), w1 * w1
        c2, s2, q2 = cos(phi2), sin(phi2), w2 * w2
        px1, py1 = 0.0 - l0 * s0, 0.0 + l0 * c0
        qx1, qy1 = 0.0 + l0 * q0 * c0, 0.0 + l0 * q0 * s0
        px2, py2 = px1 - l1 * s1, py1 + l1 * c1
        qx2, qy2 = qx1 + l1 * q1 * c1, qy1 + l1 * q1 * s1
        a00, a10, a11, a20, a21, a22 = self._rotational_lower
        rhs_x = self._generalized_force_list(x, x_dot, tau)
        b0, b1, b2 = rhs_x[j0], rhs_x[j1], rhs_x[j2]
        gravity = self.gravity
        # body 0: its centre-of-mass Jacobian column jx0, jy0
        bx, by = 0.0 - r0 * s0, 0.0 + r0 * c0
        jx0, jy0 = bx - 0.0, by - 0.0
        ax = -(0.0 + r0 * q0 * c0)
        ay = -(0.0 + r0 * q0 * s0) + gravity
        mjx, mjy = m0 * jx0, m0 * jy0
        b0 -= mjx * ax + mjy * ay
        a00 = a00 + (mjx * jx0 + mjy * jy0)
        # body 1
        bx, by = px1 - r1 * s1, py1 + r1 * c1
        jx0, jx1 = bx - 0.0, bx - px1
        jy0, jy1 = by - 0.0, by - py1
        ax = -(qx1 + r1 * q1 * c1)
        ay = -(qy1 + r1 * q1 * s1) + gravity
        mjx, mjy = m1 * jx0, m1 * jy0
        b0 -= mjx * ax + mjy * ay
        a00 = a00 + (mjx * jx0 + mjy * jy0)
        mjx, mjy = m1 * jx1, m1 * jy1
        b1 -= mjx * ax + mjy * ay
        a10, a11 = a10 + (mjx * jx0 + mjy * jy0), a11 + (mjx * jx1 + mjy * jy1)
        # body 2
        bx, by = px2 - r2 * s2, py2 + r2 * c2
        jx0, jx1, jx2 = bx - 0.0, bx - px1, bx - px2
        jy0, jy1, jy2 = by - 0.0, by - py1, by - py2
        ax = -(qx2 + r2 * q2 * c2)
        ay = -(qy2 + r2 * q2 * s2) + gravity
        mjx, mjy = m2 * jx0, m2 * jy0
        b0 -= mjx * ax + mjy * ay
        a00 = a00 + (mjx * jx0 + mjy * jy0)
        mjx, mjy = m2 * jx1, m2 * jy1
        b1 -= mjx * ax + mjy * ay
        a10, a11 = a10 + (mjx * jx0 + mjy * jy0), a11 + (mjx * jx1 + mjy * jy1)
        mjx, mjy = m2 * jx2, m2 * jy2
        b2 -= mjx * ax + mjy * ay
        a20 = a20 + (mjx * jx0 + mjy * jy0)
        a21 = a21 + (mjx * jx1 + mjy * jy1)
        a22 = a22 + (mjx * jx2 + mjy * jy2)
        solution = _solve_spd_3([[a00], [a10, a11], [a20, a21, a22]], [b0, b1, b2])
        out = [0.0] * 3
        out[j0], out[j1], out[j2] = solution
        return out

    def _acceleration_loops(self, x: list, x_dot: list, tau: list) -> list:
        """:meth:`acceleration_list` for any chain, in loops."""
        size = self.size
        lengths, masses, com = self._scalar_lengths, self._scalar_masses, self._scalar_com
        chain_of = self._scalar_chain_of
        cos, sin = math.cos, math.sin
        # absolute angles and rates; prefix sums of L u_perp and of L omega^2 u (sum_{l<i})
        phi = omega = 0.0
        c, s, w2 = [], [], []
        px, py, qx, qy = [0.0], [0.0], [0.0], [0.0]
        for joint, length in zip(chain_of, lengths, strict=True):
            phi += x[joint]
            omega += x_dot[joint]
            ci, si, wi = cos(phi), sin(phi), omega * omega
            c.append(ci)
            s.append(si)
            w2.append(wi)
            px.append(px[-1] - length * si)
            py.append(py[-1] + length * ci)
            qx.append(qx[-1] + length * wi * ci)
            qy.append(qy[-1] + length * wi * si)
        mass = [row[:j + 1] for j, row in enumerate(self._scalar_rotational)]  # lower triangle
        rhs_x = self._generalized_force_list(x, x_dot, tau)
        rhs = [rhs_x[chain_of[j]] for j in range(size)]
        gravity = self.gravity
        for i in range(size):
            m_i, r_i = masses[i], com[i]
            bx, by = px[i] - r_i * s[i], py[i] + r_i * c[i]
            jx = [bx - p for p in px[:i + 1]]
            jy = [by - p for p in py[:i + 1]]
            ax = -(qx[i] + r_i * w2[i] * c[i])
            ay = -(qy[i] + r_i * w2[i] * s[i]) + gravity
            for j in range(i + 1):
                mjx, mjy = m_i * jx[j], m_i * jy[j]
                rhs[j] -= mjx * ax + mjy * ay
                # row j of the lower triangle has j + 1 entries: zip stops there
                mass[j] = [a + (mjx * u + mjy * v)
                           for a, u, v in zip(mass[j], jx, jy, strict=False)]
        solution = solve_spd(mass, rhs)
        out = [0.0] * size
        for j in range(size):
            out[chain_of[j]] = solution[j]
        return out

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
        phi = np.asarray(x, dtype=float)[self._chain_of].cumsum()   # as _chain computes them
        u = np.empty((len(phi), 2))
        u[:, 0], u[:, 1] = np.cos(phi), np.sin(phi)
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
        omega = np.asarray(x_dot, dtype=float)[self._chain_of].cumsum()
        link = -(self.lengths * omega)[:, None] * u
        suffix = link[::-1].cumsum(axis=0)[::-1]       # row j: sum_{l >= j}
        rate = suffix.T
        if self.n == 3:
            rate = np.vstack([rate, np.zeros(len(self.lengths))])
        return rate[:, self.order]

    def body_points(self, x: np.ndarray) -> np.ndarray:
        """Positions of the base, every joint and the tip (for drawing the arm)."""
        _, u, _, _ = self._chain(x)
        return np.vstack([np.zeros(2), np.cumsum(self.lengths[:, None] * u, axis=0)])
