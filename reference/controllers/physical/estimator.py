"""A slow estimator of the physical parameters theta from filtered signals, with projection.

Filtered regression (Slotine and Li 1989, composite adaptation; Middleton and Goodwin 1988;
Ioannou and Sun 1996, ch. 4.3): the joint-space model (model.py) is evaluated every sample on
the raw central differences of the measured angles at t_{k-1},

    r_k = [tau_mean; 0] - (A0 x_dd + B0 x_dot + c0 + [0; Ks0 delta + Kd0 delta_dot]),
    Phi_k = Phi(x, x_dot, x_dd),               r_k = Phi_k theta  (+ noise)

and both sides pass through the same critically damped second-order low-pass filter

    F(z) = (1 - a)^2 / (1 - a z^-1)^2,     a = exp(-w_f T),

so F[r] = F[Phi] theta holds exactly for a constant theta (a linear filter commutes with the
constant parameters, not with A(x)), and the quantum's noise, which the second difference puts
near the Nyquist frequency, is cut by F (gain 0.006 there for w_f = 30 rad/s). Under a
zero-order hold the second difference at t_{k-1} is driven by the mean of the torques held
before and after t_{k-1} (erratum 6): that mean is tau_mean. The quadratic velocity terms take
the raw rate; the bias this leaves (the rate noise squared) is below 0.1 N m at 12 bits.
The same F on the angles gives the smooth deflection and its rate that the law's model uses.

Estimation: recursive least squares over the rows of the joint-space model (model.py), one
scalar update per row weighted by that row's noise level, with exponential forgetting, a
covariance kept below its prior (no wind-up when the path does not excite a parameter) and
a projection of theta onto a box after every update (Ioannou and Sun 1996, ch. 4.11 and 8.5):
what the estimate may become is bounded whatever the noise.

Spike gate: a sample whose raw second difference passes ``SPIKE_ACCELERATION`` on some angle
(a sensor outlier: far beyond the arm's motion and the quantum) makes the regression wait as
after a gap, so none of the three central differences that contain it reaches the filters.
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
    #: N m; with 5 N m a 2 kg payload at 12 bits was taken for a 14 N m bias (sample 44)
    prior_std_bias: float = 1.0
    row_noise_actual: float = 5.0       # N m, residual noise of an actual joint's row
    row_noise_fictitious: float = 2.0   # N m, residual noise of a fictitious joint's row
    payload_range: tuple[float, float] = (0.0, 6.0)
    stiffness_range: tuple[float, float] = (-0.7, 1.5)
    damping_range: float = 5.0          # dKd <= this (and Kd0 + dKd >= 0)
    bias_range: float = 20.0            # |b| <= this
    warmup: int = 8                     # samples before the filter states are trusted


#: the largest |x_k - 2 x_{k-1} + x_{k-2}| / T^2 (rad/s^2) of a measured angle that the
#: estimator learns from; a sample beyond it is a sensor outlier (a spike), taken as a gap
#: before it (``PhysicalEstimator.update``). The plan's envelope peaks at 123 rad/s^2 (12-bit
#: encoders: two quanta per T^2; ideal sensors far less); a 10 mrad spike shows 400 (800 on
#: the sample after it). Without the gate eight 10 mrad spikes in 2 s (faults-small's spike
#: case) took the bias estimate to 7-9 N m and the end-point 44 mm off the path.
SPIKE_ACCELERATION = 250.0
#: the law's input gate (``outlier``): at most this many samples running are held as lost
#: (the torque held, the gap guard bridging them); the next one is taken whatever it is, so a
#: genuine jump (a stuck word that moves again) costs at most this many held periods
SPIKE_HOLD_MAX = 2


def outlier(x: np.ndarray, x1: np.ndarray, x2: np.ndarray, periods: int,
            period: float) -> bool:
    """Whether the sample x, ``periods`` = s periods after x1 (x2 one period before x1), is a
    sensor outlier for the law: some angle off the straight line through x2, x1 by more than
    s SPIKE_ACCELERATION T^2, i.e. |x - (s + 1) x1 + s x2| beyond it. For s = 1 it is the
    estimator's gate (``PhysicalEstimator.spiked``). The bound grows as s, not as the
    s (s + 1) / 2 of a constant acceleration, so that a sample taken after a gap leaves the
    bridged history (the gap guard's straight line to it) a kink of at most its own bound:
    a jump J taken after s periods steps the bridged slope by J / s, which the next sample's
    one-period test would otherwise hold again. A constant acceleration passes it up to
    2 SPIKE_ACCELERATION / (s + 1) (167 rad/s^2 after one lost period, 125 after two)."""
    s = periods
    limit = SPIKE_ACCELERATION * period**2 * s
    return bool(np.any(np.abs(np.asarray(x) - (s + 1) * np.asarray(x1) + s * np.asarray(x2))
                       > limit))


def start_rows(residual: np.ndarray, phi: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The start's static rows: the actual joints' rows (the first n) set to 0, so the fit at
    rest learns from the fictitious joints' statics alone. With the nominal model's holding
    torque those rows say "no payload" whatever the plant carries (measured, float, nominal
    start, robustness-full samples 2 and 8, 12 bits, 3.8-4.0 kg: 2.50 / 3.23 and 2.86 / 4.04 %
    with them, 1.95 / 2.49 and 1.87 / 2.43 % without)."""
    residual, phi = np.array(residual, dtype=float), np.array(phi, dtype=float)
    residual[:n], phi[:n] = 0.0, 0.0
    return residual, phi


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
        # damping: Kd0 + dKd >= 0 (a physical damper)
        lower[lay.damping] = -model.damping0
        upper[lay.damping] = s.damping_range
        lower[lay.bias], upper[lay.bias] = -s.bias_range, s.bias_range
        self.lower, self.upper = lower, upper
        n, m = model.dyn.n, model.dyn.m
        self.row_noise = np.array([s.row_noise_actual] * n + [s.row_noise_fictitious] * m)
        self.pole = float(np.exp(-s.filter_rate * period))
        self.theta = np.zeros(lay.size)
        self.covariance = self.prior_covariance.copy()
        self.updates = 0
        self.angles: SecondOrderFilter | None = None
        self.residual_filter: SecondOrderFilter | None = None
        self.regressor_filter: SecondOrderFilter | None = None
        self.raw_angles: list[np.ndarray] = []
        self.samples = 0
        self.measured_run = 3           # consecutive measured samples in raw_angles (up to 3)
        #: a priori filtered residual of the last update: nominal model, and with theta (supervisor)
        self.last_residual_nominal = np.zeros(model.dyn.size)
        self.last_residual_estimate = np.zeros(model.dyn.size)

    def start(self, x: np.ndarray, holding_torque: np.ndarray) -> None:
        """At rest at x for all t < 0: filters in steady state (so no warm-up), and one update
        from the static equations of (2.1)-(2.2) at rest of the fictitious joints, where the
        payload and the stiffness show in gravity and deflection (``start_rows``: the actual
        joints' rows would need the torque held before t = 0, which the firmware does not
        know; ``holding_torque`` is its nominal model's, the torque history's start)."""
        rest = np.zeros_like(x)
        residual = self.model.nominal_residual(x, rest, rest, np.asarray(holding_torque))
        phi = self.model.regressor(x, rest, rest)
        residual, phi = start_rows(residual, phi, self.model.dyn.n)
        self._start_filters(x, residual, phi)
        self.samples = self.settings.warmup
        self.measured_run = 3
        self._least_squares(phi, residual)
        self.last_residual_nominal = residual
        self.last_residual_estimate = residual - phi @ self.theta          # a posteriori

    def _start_filters(self, x: np.ndarray, residual: np.ndarray, phi: np.ndarray) -> None:
        self.raw_angles = [np.array(x, dtype=float)] * 3
        self.angles = SecondOrderFilter(self.pole, x)
        self.residual_filter = SecondOrderFilter(self.pole, residual)
        self.regressor_filter = SecondOrderFilter(self.pole, phi)

    def bridge(self, x_now: np.ndarray, periods: int) -> None:
        """``periods`` samples were lost before ``x_now``: the angle filter and the raw history
        get the samples on the straight line from the last one (the model's deflection stays
        smooth); the regression waits for three measured consecutive samples, restarts its
        filters from zero (F[r] = F[Phi] theta holds from any start when both start at zero) and
        learns again ``warmup`` samples later. theta and P are kept."""
        x_last = self.raw_angles[0]
        x_now = np.asarray(x_now, dtype=float)
        for j in range(1, periods + 1):
            sample = x_last + (x_now - x_last) * j / (periods + 1)
            self.raw_angles = [sample] + self.raw_angles[:2]
            self.angles.push(sample)
        self.measured_run = 0

    def reseed(self, x: np.ndarray) -> None:
        """Resuming from a safe state: the histories start again at rest at x (as ``bridge``,
        without the straight line)."""
        self.raw_angles = [np.array(x, dtype=float)] * 3
        self.angles = SecondOrderFilter(self.pole, x)
        self.measured_run = 0

    @property
    def learning(self) -> bool:
        """Whether the last update used a filtered sample (not waiting after a gap)."""
        return self.measured_run >= 3 and self.samples >= self.settings.warmup

    def raw_sample(self, x: np.ndarray, torque_mean: np.ndarray):
        """Push one sample; the model's raw residual r_k and regressor Phi_k at t_{k-1}."""
        T = self.period
        self.raw_angles = [np.asarray(x, dtype=float)] + self.raw_angles[:2]
        self.angles.push(x)
        x0, x1, x2 = self.raw_angles
        rate, accel = (x0 - x2) / (2.0 * T), (x0 - 2.0 * x1 + x2) / T**2
        return (self.model.nominal_residual(x1, rate, accel, torque_mean),
                self.model.regressor(x1, rate, accel))

    def spiked(self) -> bool:
        """Whether the last sample's second difference passes ``SPIKE_ACCELERATION`` on some
        angle: a spike, which the three central differences around it would feed to the
        regression (400-800 rad/s^2 for 10 mrad); the regression then waits as after a gap."""
        x0, x1, x2 = self.raw_angles
        return outlier(x0, x1, x2, 1, self.period)

    def update(self, x: np.ndarray, torque_mean: np.ndarray, learn: bool = True) -> np.ndarray:
        """One sample: x measured at t_k, torque_mean the mean torque over [t_{k-2}, t_k)."""
        raw_residual, raw_phi = self.raw_sample(x, torque_mean)
        if self.spiked():                                  # an outlier: a gap before it
            self.measured_run = 0
        if self.measured_run < 3:                          # after a gap: three measured samples
            self.measured_run += 1
            if self.measured_run < 3:
                return self.theta
            self.residual_filter = SecondOrderFilter(self.pole, np.zeros_like(raw_residual))
            self.regressor_filter = SecondOrderFilter(self.pole, np.zeros_like(raw_phi))
            self.samples = 0
        residual = self.residual_filter.push(raw_residual)
        phi = self.regressor_filter.push(raw_phi)
        self.samples += 1
        if self.samples < self.settings.warmup:
            return self.theta
        self.last_residual_nominal = residual
        self.last_residual_estimate = residual - phi @ self.theta          # a priori
        if learn:
            self._least_squares(phi, residual)
        return self.theta

    def project(self, theta: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """theta onto the box in the metric of P^-1: a bound that becomes active moves the
        parameters correlated with it too (moving the clipped one alone would push the others
        along their correlation, sample after sample: a drift)."""
        for _ in range(len(theta)):
            bound = np.clip(theta, self.lower, self.upper)
            outside = np.flatnonzero(bound != theta)
            if not outside.size:
                break
            i = outside[np.argmax(np.abs(bound - theta)[outside] / np.sqrt(np.diag(cov))[outside])]
            theta = theta + cov[:, i] / cov[i, i] * (bound[i] - theta[i])
            theta[i] = bound[i]
        return np.clip(theta, self.lower, self.upper)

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
        self.theta = self.project(theta, cov)
        self.covariance = cov
        self.updates += 1
