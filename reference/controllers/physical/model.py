"""The bulk model (2.1)-(2.2) corrected by a few physical parameters, and its linear regressor.

The controller knows the nominal arm (``ArmDynamics``); the real arm differs from it by

    theta = [m_p, sigma_1..sigma_m, dKd_1..dKd_m, b_1..b_n]

- ``m_p``     a point payload at the tip (kg);
- ``sigma_j`` the stiffness scale of fictitious joint j: Ks_j = Ks0_j (1 + sigma_j);
- ``dKd_j``   the change of its damping: Kd_j = Kd0_j + dKd_j (N m s/rad);
- ``b_i``     a constant torque bias on actual joint i (N m): friction offset, cable, unmodelled.

A point mass at the tip adds m_p J_t^T J_t to A and m_p J_t^T (J_t_dot x_dot + g e_y) to c, with
J_t the tip-position rows of J (2.4), so the joint-space model (2.1)-(2.2) is linear in theta
(Slotine and Li 1987; Craig, Hsu and Sastry 1987: adaptive computed torque on a physical
parameter vector):

    A0 x_dd + B0 x_dot + c0 + [0; Ks0 delta + Kd0 delta_dot] + Phi(x, x_dot, x_dd) theta = [tau; 0]

    Phi = [ J_t^T (J_t x_dd + J_t_dot x_dot + g e_y) | [0; Ks0_j delta_j e_j] | [0; delta_dot_j e_j]
            | [I_n; 0] ]

``cartesian`` gives the corrected cartesian model (2.5)-(2.6) and E (3.4) that the composite
law uses, at the measured state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...cartesian import CartesianModel, task_jacobian
from ...dynamics import ArmDynamics


@dataclass(frozen=True)
class ParameterLayout:
    """Where each physical parameter sits in theta, and its name for reports."""

    n: int
    m: int

    @property
    def size(self) -> int:
        return 1 + 2 * self.m + self.n

    @property
    def payload(self) -> int:
        return 0

    @property
    def stiffness(self) -> slice:
        return slice(1, 1 + self.m)

    @property
    def damping(self) -> slice:
        return slice(1 + self.m, 1 + 2 * self.m)

    @property
    def bias(self) -> slice:
        return slice(1 + 2 * self.m, self.size)

    def names(self) -> list[str]:
        return (["payload_kg"] + [f"stiffness_scale_{j}" for j in range(self.m)]
                + [f"damping_change_{j}" for j in range(self.m)]
                + [f"bias_{i}_Nm" for i in range(self.n)])


class CorrectedModel:
    """The nominal bulk model plus theta: joint-space terms, the regressor Phi, cartesian form."""

    def __init__(self, dyn: ArmDynamics):
        self.dyn = dyn
        self.layout = ParameterLayout(dyn.n, dyn.m)
        self.stiffness0 = np.diag(dyn.fictitious_stiffness).copy()
        self.damping0 = np.diag(dyn.fictitious_damping).copy()

    def stiffness(self, theta: np.ndarray) -> np.ndarray:
        """Ks = Ks0 (1 + sigma), diagonal m x m."""
        return np.diag(self.stiffness0 * (1.0 + theta[self.layout.stiffness]))

    def _tip(self, x: np.ndarray, x_dot: np.ndarray):
        """J_t (2 x (n+m)) and J_t_dot x_dot (2) of the tip position."""
        dyn = self.dyn
        tip_jacobian = dyn.jacobian(x)[:2]
        tip_bias = dyn.jacobian_rate(x, x_dot)[:2] @ x_dot
        return tip_jacobian, tip_bias

    def nominal_residual(self, x, x_dot, x_dd, tau) -> np.ndarray:
        """[tau; 0] - (A0 x_dd + B0 x_dot + c0 + [0; Ks0 delta + Kd0 delta_dot]) = Phi theta."""
        dyn, n = self.dyn, self.dyn.n
        mass, bias = dyn.mass_matrix_and_bias(x, x_dot)
        force = np.concatenate([tau, -self.stiffness0 * x[n:] - self.damping0 * x_dot[n:]])
        return force - (mass @ x_dd + dyn.damping_matrix @ x_dot + bias)

    def regressor(self, x, x_dot, x_dd) -> np.ndarray:
        """Phi (n+m) x size, the model's sensitivity to theta at (x, x_dot, x_dd)."""
        dyn, lay, n = self.dyn, self.layout, self.dyn.n
        phi = np.zeros((dyn.size, lay.size))
        tip_jacobian, tip_bias = self._tip(x, x_dot)
        tip_force = tip_jacobian @ x_dd + tip_bias
        tip_force[1] += dyn.gravity
        phi[:, lay.payload] = tip_jacobian.T @ tip_force
        for j in range(dyn.m):
            phi[n + j, lay.stiffness.start + j] = self.stiffness0[j] * x[n + j]
            phi[n + j, lay.damping.start + j] = x_dot[n + j]
        phi[:n, lay.bias] = np.eye(n)
        return phi

    def cartesian(self, x: np.ndarray, x_dot: np.ndarray, theta: np.ndarray,
                  jacobian: np.ndarray | None = None) -> CartesianModel:
        """(2.5)-(2.6) and E (3.4) of the corrected arm at (x, x_dot). ``jacobian``:
        ``dyn.jacobian(x)`` when the caller has it. The Jacobian and its rate are formed once
        and serve the tip terms and Jz alike (the same arrays ``_tip`` and ``task_jacobian``
        form)."""
        dyn, lay, n = self.dyn, self.layout, self.dyn.n
        mass, bias = dyn.mass_matrix_and_bias(x, x_dot)
        jacobian = dyn.jacobian(x) if jacobian is None else jacobian
        rate = dyn.jacobian_rate(x, x_dot)
        payload = theta[lay.payload]
        if payload:
            tip_jacobian, tip_bias = jacobian[:2], rate[:2] @ x_dot        # as _tip
            tip_force = tip_bias.copy()
            tip_force[1] += dyn.gravity
            mass = mass + payload * tip_jacobian.T @ tip_jacobian
            bias = bias + payload * tip_jacobian.T @ tip_force
        bias = bias.copy()
        bias[:n] += theta[lay.bias]
        jz = task_jacobian(dyn, x, jacobian)
        jz_inv = np.linalg.inv(jz)
        a_cart = mass @ jz_inv
        b_cart = dyn.damping_matrix @ jz_inv
        jdot_xdot = np.zeros(dyn.size)
        jdot_xdot[:n] = rate @ x_dot
        c_cart = bias - a_cart @ jdot_xdot
        return CartesianModel(n, a_cart, b_cart, c_cart, jz @ np.linalg.inv(mass))
