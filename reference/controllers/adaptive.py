"""Adaptive self-tuning composite control (4.1)-(4.8): the RLSE (4.6) estimates the model online.

Regression (4.1)-(4.4), with z = [p; eps] measured at every sample:

    y_k   = D2 z_k / T                          (D v_k, D w_k of (4.1))
    u_k   = [T tau_k; -T Ks eps_k - Kd D eps_k]                                          (4.3)
    phi_k = [u_k; 1],   Theta = [E, -T E c]     so that y_k = Theta phi_k                (4.4)

``regressor="zoh"`` (default) uses T (tau_k + tau_{k-1}) / 2 in place of T tau_k: under a
zero-order hold D2 p_k is driven equally by the torques of the two intervals it spans, and the
printed form (``regressor="printed"``) biases E and makes the loop diverge (erratum 6).

From the estimate, A^e = E^-1 and c^e = -A^e Theta[:, -1] / T; the fast gains (3.8) are
recomputed every step from E_ep, E_ee (minimum-norm for m < n, erratum 3) and the control is

    tau_bar_k = T^-2 A^e_pp [D2 p^d_k + (Z1_bar + 2I) e_{k-1} + (Z2_bar - I) e_{k-2}] + c^e_p (4.7)
    tau_hat_k = K1_hat eps_{k-1} + K2_hat eps_{k-2} + (K1_hat + K2_hat) Ks^-1 c^e_eps
                + T^-2 (K1_hat + K2_hat) Ks^-1 A^e_ep [same bracket]                      (4.8)

plus zero-mean sampled triangular excitation on every joint (Section 5.3: amplitude 50 N m,
periods 3T and 5T). Theta starts from the model at the initial static equilibrium.

Gap guard (``lost_steps``): after g lost periods the missing samples of z and p^d are taken on
the straight line between the last sample and the next one, the held torque is the torque
history, and the RLSE update waits until three consecutive samples exist again (the same rule
as the firmware's, ``reference.fixed.program``). ``resume`` re-seeds the histories from the
next measurement and setpoint (leaving a safe state); the estimate is kept.
"""

from __future__ import annotations

import numpy as np

from ..cartesian import cartesian_model
from ..dynamics import ArmDynamics
from ..plant import Measurement
from .base import Controller, SampleHistory
from .gains import PolePlacement, fast_gains
from .rlse import RecursiveLeastSquares

REGRESSOR_CHOICES = ("zoh", "printed")
DEFAULT_EXCITATION_PERIODS = (3, 5, 7, 11, 13, 17)


def triangle_excitation(step: int, period_samples: int, amplitude: float) -> float:
    """Zero-mean triangle of the given period sampled at integer steps (0 at step 0, rising)."""
    phase = (step % period_samples) / period_samples
    if phase < 0.25:
        return amplitude * 4.0 * phase
    if phase < 0.75:
        return amplitude * (2.0 - 4.0 * phase)
    return amplitude * (4.0 * phase - 4.0)


def initial_estimate(dyn: ArmDynamics, x0: np.ndarray, period: float) -> np.ndarray:
    """Theta_0 = [E, -T E c] from the bulk model at rest at x0 (static deflection included)."""
    model = cartesian_model(dyn, x0, np.zeros(dyn.size))
    return np.hstack([model.E, (-period * model.E @ model.c)[:, None]])


class AdaptiveController(Controller):
    """(4.1)-(4.8) with the RLSE (4.6)."""

    name = "adaptive"

    def __init__(self, dyn: ArmDynamics, theta0: np.ndarray, period: float = 0.005,
                 poles: str = "formula", regressor: str = "zoh", forgetting: float = 0.8,
                 p0: float = 20.0, reset_threshold: float = 50.0,
                 excitation_amplitude: float = 50.0,
                 excitation_periods: tuple[int, ...] | None = None):
        super().__init__(dyn, period)
        if regressor not in REGRESSOR_CHOICES:
            raise ValueError(
                f"regressor: {regressor!r} is not one of {', '.join(REGRESSOR_CHOICES)}"
            )
        size = dyn.size
        if np.shape(theta0) != (size, size + 1):
            raise ValueError(f"adaptive: theta0 has shape {np.shape(theta0)}, expected "
                             f"({size}, {size + 1}) for n + m = {size}")
        if dyn.m > dyn.n:
            raise ValueError(f"adaptive: m = {dyn.m} > n = {dyn.n}, (3.8) has no solution")
        self.regressor = regressor
        self.theta0 = np.array(theta0, dtype=float)
        self.rlse_options = dict(forgetting=forgetting, p0=p0, reset_threshold=reset_threshold)
        self.rlse = RecursiveLeastSquares(self.theta0, **self.rlse_options)
        placement = PolePlacement.choose(poles, period)
        z1_bar, z2_bar = placement.slow_z(dyn.n)
        self.error_gain_1 = z1_bar + 2.0 * np.eye(dyn.n)     # Z1_bar + 2I
        self.error_gain_2 = z2_bar - np.eye(dyn.n)           # Z2_bar - I
        self.z1_hat, self.z2_hat = placement.fast_z(dyn.m)
        self.excitation_amplitude = excitation_amplitude
        self.excitation_periods = tuple(excitation_periods or DEFAULT_EXCITATION_PERIODS[: dyn.n])
        if len(self.excitation_periods) != dyn.n:
            raise ValueError(f"adaptive: need {dyn.n} excitation periods, "
                             f"got {len(self.excitation_periods)}")
        self.stiffness = dyn.fictitious_stiffness
        self.setpoints = SampleHistory(3)
        self.task = SampleHistory(3)         # z = [p; eps]
        self.torques = SampleHistory(2)      # held over the last two intervals
        self.theta_log: list[np.ndarray] = []
        self.gap = 0                         # periods lost before the next call
        self.consecutive = 2                 # consecutive past samples held (0..2)
        self.resuming = False

    def excitation(self, step: int) -> np.ndarray:
        return np.array([triangle_excitation(step, period, self.excitation_amplitude)
                         for period in self.excitation_periods])

    def reset(self, meas: Measurement, setpoint: np.ndarray, holding_torque: np.ndarray) -> None:
        self.check_measurement(meas, setpoint)
        self.rlse = RecursiveLeastSquares(self.theta0, **self.rlse_options)
        self.setpoints.fill(setpoint)
        self.task.fill(np.concatenate([meas.p, meas.delta]))
        self.torques.fill(holding_torque)
        self.theta_log = []
        self.step_index = 0
        self.gap, self.consecutive, self.resuming = 0, 2, False

    def lost_steps(self, periods: int) -> None:
        self.gap += periods

    def resume(self) -> None:
        """The next step seeds the histories from its measurement and setpoint."""
        self.resuming = True

    def _bridge(self, z_now: np.ndarray, setpoint_next: np.ndarray) -> None:
        """The samples lost over ``self.gap`` periods, on the line to the current ones."""
        g = self.gap
        z_last, pd_last = self.task[0], self.setpoints[0]
        self.task.samples = [z_last + (z_now - z_last) * g / (g + 1),
                             z_last + (z_now - z_last) * (g - 1) / (g + 1), z_last]
        self.setpoints.samples = [pd_last + (setpoint_next - pd_last) * g / (g + 1),
                                  pd_last + (setpoint_next - pd_last) * (g - 1) / (g + 1),
                                  pd_last]
        self.torques.fill(self.torques[0])
        self.consecutive = 0

    def regression_sample(self) -> tuple[np.ndarray, np.ndarray]:
        """(phi_k, y_k) of (4.3)-(4.4) from the latest three samples and held torques."""
        n, T = self.dyn.n, self.period
        z0, z1, z2 = self.task[0], self.task[1], self.task[2]
        y = (z0 - 2 * z1 + z2) / T
        if self.regressor == "zoh":
            torque_term = T * (self.torques[0] + self.torques[1]) / 2.0
        else:
            torque_term = T * self.torques[0]
        eps, eps_prev = z0[n:], z1[n:]
        spring_term = -T * self.stiffness @ eps - self.dyn.fictitious_damping @ (eps - eps_prev)
        return np.concatenate([torque_term, spring_term, [1.0]]), y

    def step(self, meas: Measurement, setpoint_next: np.ndarray) -> np.ndarray:
        self.check_measurement(meas, setpoint_next)
        n, T = self.dyn.n, self.period
        z_now = np.concatenate([meas.p, meas.delta])
        if self.resuming:
            self.setpoints.fill(setpoint_next)
            self.task.fill(z_now)
            self.consecutive, self.resuming = 0, False
        elif self.gap:
            self._bridge(z_now, np.asarray(setpoint_next, dtype=float))
        self.gap = 0
        self.setpoints.push(setpoint_next)
        self.task.push(z_now)
        if self.consecutive >= 2:
            phi, y = self.regression_sample()
            self.rlse.update(phi, y)                                         # (4.6)
        self.consecutive = min(self.consecutive + 1, 2)
        theta = self.rlse.theta
        self.theta_log.append(theta.copy())
        estimate = theta[:, :-1]                                             # E^e
        inertia = np.linalg.inv(estimate)                                    # A^e = (E^e)^-1
        bias = -inertia @ theta[:, -1] / T                                   # c^e
        pd_k, pd_k1, pd_k2 = self.setpoints[0], self.setpoints[1], self.setpoints[2]
        bracket = (pd_k - 2 * pd_k1 + pd_k2
                   + self.error_gain_1 @ (pd_k1 - meas.p)                     # e_{k-1}
                   + self.error_gain_2 @ (pd_k2 - self.task[1][:n]))          # e_{k-2}
        tau = inertia[:n, :n] @ bracket / T**2 + bias[:n]                    # (4.7)
        if self.dyn.m:
            k1_hat, k2_hat = fast_gains(estimate[n:, :n], estimate[n:, n:], self.stiffness,
                                        self.z1_hat, self.z2_hat, T)         # (3.8)
            k_sum = k1_hat + k2_hat
            quasi_static = np.linalg.solve(
                self.stiffness, bias[n:] + inertia[n:, :n] @ bracket / T**2)
            tau = tau + (k1_hat @ meas.delta + k2_hat @ self.task[1][n:]
                         + k_sum @ quasi_static)                             # (4.8)
        tau = tau + self.excitation(self.step_index)
        self.torques.push(tau)
        self.step_index += 1
        return tau

    def record(self) -> dict[str, np.ndarray]:
        return {"theta": np.array(self.theta_log)}
