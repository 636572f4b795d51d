"""The simulated arm: classical RK4 (h = 1 ms) under a zero-order hold over T = 5 ms, and sensors.

The state is x = [q; delta] and its rate. Between samples the actuator torque is held
constant (zero-order hold); each sampling period is integrated with T / h classical RK4 steps of
(2.1)-(2.2). Sensors return the joint encoder angles q, the fictitious-joint deflections delta
(strain gauges) and the end-point p = f(q, delta) computed from them; ideal by default, with
quantisation and Gaussian noise as options.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import ArmDynamics


@dataclass(frozen=True)
class Measurement:
    """One sensor sample: q and delta as measured, p computed from them (2.3)."""

    q: np.ndarray
    delta: np.ndarray
    p: np.ndarray


@dataclass(frozen=True)
class SensorModel:
    """Ideal sensors by default; ``angle_quantum`` (rad per count) and ``noise_std`` (rad)."""

    angle_quantum: float = 0.0
    noise_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if self.angle_quantum < 0 or self.noise_std < 0:
            raise ValueError("sensor: angle_quantum and noise_std must be >= 0")


class Plant:
    """The arm integrated in simulated time, one sampling period at a time."""

    def __init__(self, dyn: ArmDynamics, x0: np.ndarray, period: float = 0.005,
                 step: float = 0.001, sensors: SensorModel | None = None):
        substeps = period / step
        if not (substeps > 0.5 and abs(substeps - round(substeps)) < 1e-9):
            raise ValueError(f"period {period} s is not a whole number of RK4 steps of {step} s")
        self.dyn = dyn
        self.period = period
        self.step_size = step
        self.substeps = int(round(substeps))
        self.x = np.array(x0, dtype=float)
        self.x_dot = np.zeros_like(self.x)
        self.time = 0.0
        self.sensors = sensors or SensorModel()
        self._rng = np.random.default_rng(self.sensors.seed)

    def _rate(self, x, x_dot, tau):
        return x_dot, self.dyn.acceleration(x, x_dot, tau)

    def advance(self, tau: np.ndarray) -> None:
        """Integrate one sampling period with tau held constant (ZOH), classical RK4."""
        tau = np.asarray(tau, dtype=float)
        h = self.step_size
        x, v = self.x, self.x_dot
        for _ in range(self.substeps):
            k1x, k1v = self._rate(x, v, tau)
            k2x, k2v = self._rate(x + 0.5 * h * k1x, v + 0.5 * h * k1v, tau)
            k3x, k3v = self._rate(x + 0.5 * h * k2x, v + 0.5 * h * k2v, tau)
            k4x, k4v = self._rate(x + h * k3x, v + h * k3v, tau)
            x = x + h / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
            v = v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        self.x, self.x_dot = x, v
        self.time += self.period

    def measure(self) -> Measurement:
        """The sensors' reading of the current state."""
        angles = self.x.copy()
        if self.sensors.noise_std:
            angles = angles + self._rng.normal(0.0, self.sensors.noise_std, angles.shape)
        if self.sensors.angle_quantum:
            angles = np.round(angles / self.sensors.angle_quantum) * self.sensors.angle_quantum
        n = self.dyn.n
        return Measurement(angles[:n], angles[n:], self.dyn.endpoint(angles))
