"""The supervisor: what the estimate may do to the control law.

The law uses the estimate only while it predicts the arm better than the nominal model does
(estimator-based supervision with hysteresis, Morse 1996; Hespanha, Liberzon and Morse 2003):
two forgetting averages of the weighted a priori prediction errors of the filtered model,

    J_nom = avg |W r_nom|^2,      J_est = avg |W (r_nom - Phi theta_{k-1})|^2,

select the estimate when J_est < engage J_nom and the nominal model when J_est > release J_nom.
The parameters the law applies follow the selected ones through a first-order lag (no step in
the model, so no torque jump), and the estimate itself is bounded by the estimator's projection.
A run in which the estimate never pays (noise-dominated sensors, nominal plant) therefore runs
the nominal computed law.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SupervisorSettings:
    """Thresholds of the supervisor (defaults measured on the paper arm, see README.md)."""

    averaging: float = 0.99          # per sample, about 0.5 s of memory
    engage: float = 0.7              # use the estimate below this ratio J_est / J_nom
    release: float = 1.05            # back to the nominal model above it
    blend_rate: float = 0.05         # per sample: the applied theta's lag, about 0.1 s


class Supervisor:
    """Chooses between theta = 0 (nominal model) and the estimate; ``applied`` is what the law
    uses."""

    def __init__(self, size: int, row_noise: np.ndarray,
                 settings: SupervisorSettings | None = None):
        self.settings = settings or SupervisorSettings()
        self.weight = 1.0 / np.asarray(row_noise, dtype=float)
        self.applied = np.zeros(size)
        self.cost_nominal = 0.0
        self.cost_estimate = 0.0
        self.using_estimate = False
        self.switches = 0
        self.samples_on_estimate = 0

    def seed(self, theta: np.ndarray, residual_nominal: np.ndarray,
             residual_estimate: np.ndarray) -> None:
        """Start from the static fit at rest: its costs, and theta applied at once when it
        explains the rest state better (engage)."""
        self.cost_nominal = float(np.sum((self.weight * residual_nominal) ** 2))
        self.cost_estimate = float(np.sum((self.weight * residual_estimate) ** 2))
        if self.cost_nominal > 0 and self.cost_estimate < self.settings.engage * self.cost_nominal:
            self.using_estimate = True
            self.applied = np.array(theta, dtype=float)

    def update(self, theta: np.ndarray, residual_nominal: np.ndarray,
               residual_estimate: np.ndarray) -> np.ndarray:
        s = self.settings
        a = s.averaging
        self.cost_nominal = a * self.cost_nominal + (1 - a) * float(
            np.sum((self.weight * residual_nominal) ** 2))
        self.cost_estimate = a * self.cost_estimate + (1 - a) * float(
            np.sum((self.weight * residual_estimate) ** 2))
        ratio = self.cost_estimate / self.cost_nominal if self.cost_nominal > 0 else 1.0
        if self.using_estimate and ratio > s.release:
            self.using_estimate = False
            self.switches += 1
        elif not self.using_estimate and ratio < s.engage:
            self.using_estimate = True
            self.switches += 1
        target = theta if self.using_estimate else np.zeros_like(theta)
        self.applied = self.applied + s.blend_rate * (target - self.applied)
        self.samples_on_estimate += int(self.using_estimate)
        return self.applied
