"""The cartesian model (2.5)-(2.6) and its inverse E (3.4), from the joint-space model.

With z = [p; eps], eps = delta, and the transformation (2.4) z_dot = Jz x_dot,
Jz = [[J_q, J_delta], [0, I]], the joint-space model (2.1) becomes

    A_c z_dd + B_c z_dot + c_c = [tau; -Ks eps - Kd eps_dot]                            # (2.5)
    A_c = A Jz^-1,  B_c = B Jz^-1 = [[B_pp, B_pe], [0, 0]]                               # (2.6)
    c_c = c - A Jz^-1 [J_dot x_dot; 0]      (the J_dot terms "included in c_p and c_eps")

Note that A_c is not symmetric and B_pe != 0 although B_q,delta = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import ArmDynamics


@dataclass(frozen=True)
class CartesianModel:
    """The blocks of (2.5)-(2.6) and E = A_c^-1 (3.4) at one state."""

    n: int
    A: np.ndarray     # A_c, (n+m) x (n+m)
    B: np.ndarray     # B_c, (n+m) x (n+m), zero bottom rows
    c: np.ndarray     # [c_p; c_eps]
    E: np.ndarray     # (3.4)

    @property
    def A_pp(self):
        return self.A[: self.n, : self.n]

    @property
    def A_pe(self):
        return self.A[: self.n, self.n:]

    @property
    def A_ep(self):
        return self.A[self.n:, : self.n]

    @property
    def A_ee(self):
        return self.A[self.n:, self.n:]

    @property
    def B_pp(self):
        return self.B[: self.n, : self.n]

    @property
    def B_pe(self):
        return self.B[: self.n, self.n:]

    @property
    def c_p(self):
        return self.c[: self.n]

    @property
    def c_e(self):
        return self.c[self.n:]

    @property
    def E_pp(self):
        return self.E[: self.n, : self.n]

    @property
    def E_pe(self):
        return self.E[: self.n, self.n:]

    @property
    def E_ep(self):
        return self.E[self.n:, : self.n]

    @property
    def E_ee(self):
        return self.E[self.n:, self.n:]


def task_jacobian(dyn: ArmDynamics, x: np.ndarray,
                  jacobian: np.ndarray | None = None) -> np.ndarray:
    """Jz = [[J_q, J_delta], [0, I]] (2.4); ``jacobian``: ``dyn.jacobian(x)`` when the caller
    has it."""
    jz = np.eye(dyn.size)
    jz[: dyn.n, :] = dyn.jacobian(x) if jacobian is None else jacobian
    return jz


def cartesian_model(dyn: ArmDynamics, x: np.ndarray, x_dot: np.ndarray) -> CartesianModel:
    """(2.5)-(2.6) and (3.4) at joint state (x, x_dot)."""
    jz, jz_inv, a_joint, a_cart, c_cart = _cartesian_blocks(dyn, x, x_dot)
    b_cart = dyn.damping_matrix @ jz_inv
    e = jz @ np.linalg.inv(a_joint)
    return CartesianModel(dyn.n, a_cart, b_cart, c_cart, e)


def cartesian_inertia_and_bias(dyn: ArmDynamics, x: np.ndarray,
                               x_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A_c, c_c) of (2.5)-(2.6) alone, the same arrays as ``cartesian_model``'s ``A`` and
    ``c`` (the same operations), without B_c and E."""
    _, _, _, a_cart, c_cart = _cartesian_blocks(dyn, x, x_dot)
    return a_cart, c_cart


def _cartesian_blocks(dyn: ArmDynamics, x: np.ndarray, x_dot: np.ndarray):
    """Jz, Jz^-1, A, A_c and c_c at (x, x_dot): A and c from one pass over the chain."""
    jz = task_jacobian(dyn, x)
    jz_inv = np.linalg.inv(jz)
    a_joint, bias = dyn.mass_matrix_and_bias(x, x_dot)
    a_cart = a_joint @ jz_inv
    jdot_xdot = np.zeros(dyn.size)
    jdot_xdot[: dyn.n] = dyn.jacobian_rate(x, x_dot) @ x_dot
    c_cart = bias - a_cart @ jdot_xdot
    return jz, jz_inv, a_joint, a_cart, c_cart
