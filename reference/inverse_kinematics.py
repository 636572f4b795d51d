"""Configurations from end-points: inverse kinematics, static equilibrium, quasi-static poses.

Newton iterations on the forward kinematics of ``ArmDynamics``, seeded by the rigid two-link
closed form (elbow up or down). Used for the plant's initial state (at rest in static
equilibrium), the collocated controllers' joint-space setpoints, and the composite controller's
parameters along the desired path.
"""

from __future__ import annotations

import numpy as np

from .dynamics import ArmDynamics
from .errors import BadInputError


class KinematicsError(BadInputError):
    """No configuration reaches the requested end-point."""


def rigid_guess(dyn: ArmDynamics, p: np.ndarray, elbow: str = "up") -> np.ndarray:
    """Closed-form joint angles treating every link as straight (delta = 0); x = [q; 0]."""
    link_lengths = _link_lengths(dyn)
    target = np.array(p[:2], dtype=float)
    if dyn.n == 3:
        target = target - link_lengths[2] * np.array([np.cos(p[2]), np.sin(p[2])])
    l1, l2 = link_lengths[0], link_lengths[1]
    cos_q2 = (target @ target - l1**2 - l2**2) / (2 * l1 * l2)
    if abs(cos_q2) > 1.0:
        raise KinematicsError(f"end-point {np.round(p, 4).tolist()} is out of reach")
    best = None
    for q2 in (np.arccos(cos_q2), -np.arccos(cos_q2)):
        q1 = np.arctan2(target[1], target[0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
        elbow_y = l1 * np.sin(q1)
        if best is None or (elbow_y > best[0]) == (elbow == "up"):
            best = (elbow_y, q1, q2)
    q = [best[1], best[2]]
    if dyn.n == 3:
        q.append(p[2] - best[1] - best[2])
    return np.concatenate([q, np.zeros(dyn.m)])


def _link_lengths(dyn: ArmDynamics) -> list[float]:
    """Length of each actual link (a flexible link's sublinks summed)."""
    lengths, current = [], 0.0
    for body in dyn.arm.bodies:
        if body.actuated and current:
            lengths.append(current)
            current = 0.0
        current += body.length
    lengths.append(current)
    return lengths


def solve_joints(dyn: ArmDynamics, p: np.ndarray, delta: np.ndarray, guess: np.ndarray,
                 tol: float = 1e-13, max_iter: int = 50) -> np.ndarray:
    """q such that f(q, delta) = p, by Newton from ``guess``; returns x = [q; delta]."""
    x = np.concatenate([np.asarray(guess, dtype=float)[: dyn.n], delta])
    for _ in range(max_iter):
        residual = dyn.endpoint(x) - p
        if np.abs(residual).max() < tol:
            return x
        x[: dyn.n] -= np.linalg.solve(dyn.jacobian(x)[:, : dyn.n], residual)
    raise KinematicsError(f"inverse kinematics did not converge for p = {np.round(p, 4).tolist()}")


def static_equilibrium(dyn: ArmDynamics, p: np.ndarray, guess: np.ndarray | None = None,
                       elbow: str = "up", tol: float = 1e-12, max_iter: int = 100) -> np.ndarray:
    """x = [q; delta] at rest at end-point p: f(x) = p and Ks delta + c_delta(x, 0) = 0 (2.1)."""
    x = rigid_guess(dyn, p, elbow) if guess is None else np.array(guess, dtype=float)
    for _ in range(max_iter):
        delta = quasi_static_deflection(dyn, x)
        x_new = solve_joints(dyn, p, delta, x)
        if np.max(np.abs(x_new - x)) < tol:
            return x_new
        x = x_new
    raise KinematicsError(f"static equilibrium not found at p = {np.round(p, 4).tolist()}")


def quasi_static_deflection(dyn: ArmDynamics, x: np.ndarray,
                            extra_torque: np.ndarray | None = None) -> np.ndarray:
    """delta_bar = -Ks^-1 (c_delta + extra): the static deflection (erratum 2: note the sign)."""
    c_delta = dyn.gravity_torque(x)[dyn.n:]
    if extra_torque is not None:
        c_delta = c_delta + extra_torque
    return -c_delta / np.diag(dyn.fictitious_stiffness)
