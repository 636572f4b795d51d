"""A slow estimator of the physical parameters theta from filtered signals, with projection.

Filtered regressor (Slotine and Li 1989, composite adaptation; Middleton and Goodwin 1988,
state-variable filters): every measured angle and the torque pass through the same
critically damped second-order low-pass filter

    F(z) = (1 - a)^2 / (1 - a z^-1)^2,     a = exp(-w_f T)

and the rates and accelerations are the differences of the filtered angles, so no raw
difference of a quantised signal enters the regression. The linear terms of the model commute
with F exactly; the configuration-dependent ones (A(x), c(x, x_dot)) are taken at the filtered
state, an error of second order in the slow motion. Under a zero-order hold the second
difference of x at t_k is driven by the mean of the torques held before and after t_{k-1}
(erratum 6), so that mean is the filtered input.

Estimation: recursive least squares over the rows of the joint-space model (model.py), one
scalar update per row weighted by that row's noise level, with exponential forgetting, a
covariance kept below its prior (no wind-up when the path does not excite a parameter) and
a projection of theta onto a box after every update (Ioannou and Sun 1996, ch. 4.11 and 8.5):
what the estimate may become is bounded whatever the noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import CorrectedModel


@dataclass(frozen=True)
class EstimatorSettings:
    """Tuning of the estimator (defaults measured on the paper arm, see README.md)."""

    filter_rate: float = 30.0           # w_f, rad/s
    forgetting: float = 0.998           # per sample: a memory of about T / (1 - gamma) = 2.5 s
    prior_std_payload: float = 3.0      # kg
    prior_std_stiffness: float = 0.5    # relative
    prior_std_damping: float = 2.0      # N m s/rad
    prior_std_bias: float = 5.0         # N m
    row_noise_actual: float = 5.0       # N m, residual noise of an actual joint's row
    row_noise_fictitious: float = 2.0   # N m, residual noise of a fictitious joint's row
    payload_range: tuple[float, float] = (0.0, 6.0)
    stiffness_range: tuple[float, float] = (-0.7, 1.5)
    damping_range: float = 5.0          # |dKd| <= this
    bias_range: float = 20.0            # |b| <= this
    warmup: int = 8                     # samples before the filter states are trusted


class SecondOrderFilter:
    """F(z) of the module docstring applied to a vector signal; keeps its last three outputs."""

    def __init__(self, pole: float, initial: np.ndarray):
        self.pole = pole
        self.gain = (1.0 - pole) ** 2
        self.outputs = [np.array(initial, dtype=float)] * 3

    def push(self, value: np.ndarray) -> np.ndarray:
        a = self.pole
        y1, y2 = self.outputs[0], self.outputs[1]
        y = 2.0 * a * y1 - a * a * y2 + self.gain * np.asarray(value, dtype=float)
        self.outputs = [y, y1, y2]
        return y


class PhysicalEstimator:
    """theta and its covariance P; ``update`` once per sample."""

    def __init__(self, model: CorrectedModel, period: float,
                 settings: EstimatorSettings | None = None):
        self.model = model
        self.period = period
        self.settings = s = settings or EstimatorSettings()
        lay = model.layout
        prior = np.empty(lay.size)
        prior[lay.payload] = s.prior_std_payload
        prior[lay.stiffness] = s.prior_std_stiffness
        prior[lay.damping] = s.prior_std_damping
        prior[lay.bias] = s.prior_std_bias
        self.prior_covariance = np.diag(prior**2)
        lower, upper = np.empty(lay.size), np.empty(lay.size)
        lower[lay.payload], upper[lay.payload] = s.payload_range
        lower[lay.stiffness], upper[lay.stiffness] = s.stiffness_range
        lower[lay.damping], upper[lay.damping] = -s.damping_range, s.damping_range
        lower[lay.bias], upper[lay.bias] = -s.bias_range, s.bias_range
        self.lower, self.upper = lower, upper
        n, m = model.dyn.n, model.dyn.m
        self.row_noise = np.array([s.row_noise_actual] * n + [s.row_noise_fictitious] * m)
        self.pole = float(np.exp(-s.filter_rate * period))
        self.theta = np.zeros(lay.size)
        self.covariance = self.prior_covariance.copy()
        self.updates = 0
        self.angles: SecondOrderFilter | None = None
        self.torque: SecondOrderFilter | None = None
        self.samples = 0
        #: a priori filtered residual of the last update: nominal model, and with theta (supervisor)
        self.last_residual_nominal = np.zeros(model.dyn.size)
        self.last_residual_estimate = np.zeros(model.dyn.size)

    def start(self, x: np.ndarray, holding_torque: np.ndarray) -> None:
        """At rest at x with the holding torque for all t < 0: filters in steady state."""
        self.angles = SecondOrderFilter(self.pole, x)
        self.torque = SecondOrderFilter(self.pole, holding_torque)
        self.samples = 0

    def restart_filters(self, x: np.ndarray, torque: np.ndarray) -> None:
        """After a gap in the samples: the filters restart from the current sample, and the
        estimate waits ``warmup`` samples before it learns again (theta and P are kept)."""
        self.start(x, torque)

    def filtered_sample(self, x: np.ndarray, torque_mean: np.ndarray):
        """Push one sample; (x, x_dot, x_dd, tau) filtered, all at t_{k-1}."""
        T = self.period
        self.angles.push(x)
        tau_f = self.torque.push(torque_mean)
        x0, x1, x2 = self.angles.outputs
        return x1, (x0 - x2) / (2.0 * T), (x0 - 2.0 * x1 + x2) / T**2, tau_f

    def update(self, x: np.ndarray, torque_mean: np.ndarray, learn: bool = True) -> np.ndarray:
        """One sample: x measured at t_k, torque_mean the mean torque over [t_{k-2}, t_k)."""
        x_f, xd_f, xdd_f, tau_f = self.filtered_sample(x, torque_mean)
        self.samples += 1
        if self.samples < self.settings.warmup:
            return self.theta
        residual = self.model.nominal_residual(x_f, xd_f, xdd_f, tau_f)
        phi = self.model.regressor(x_f, xd_f, xdd_f)
        self.last_residual_nominal = residual
        self.last_residual_estimate = residual - phi @ self.theta          # a priori
        if learn:
            self._least_squares(phi, residual)
        return self.theta

    def _least_squares(self, phi: np.ndarray, residual: np.ndarray) -> None:
        """Weighted RLS, one row at a time; forgetting; P kept below the prior; projection."""
        theta, cov = self.theta, self.covariance
        for row, target, noise in zip(phi, residual, self.row_noise, strict=True):
            cov_row = cov @ row
            gain = cov_row / (noise**2 + row @ cov_row)
            theta = theta + gain * (target - row @ theta)
            cov = cov - np.outer(gain, cov_row)
        cov = cov / self.settings.forgetting
        cov = 0.5 * (cov + cov.T)
        # bounded covariance: no direction may grow past the prior (no wind-up)
        scale = np.max(np.diag(cov) / np.diag(self.prior_covariance))
        if scale > 1.0:
            cov = cov / scale
        self.theta = np.clip(theta, self.lower, self.upper)                 # projection
        self.covariance = cov
        self.updates += 1
