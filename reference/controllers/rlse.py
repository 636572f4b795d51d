"""Recursive least-squares estimation (4.6) with exponential forgetting and covariance reset.

Estimates Theta in y_k = Theta phi_k (4.4):

    alpha_k = 1 / (1 + phi^T P_{k-1} phi)
    Theta_k = Theta_{k-1} + alpha_k (y_k - Theta_{k-1} phi_k) phi_k^T P_{k-1}
    P_k     = gamma^-1 (P_{k-1} - alpha_k P_{k-1} phi_k phi_k^T P_{k-1})              # (4.6)

The weighted cost is (4.5) with gamma^(k-l) (erratum 7: printed gamma^(k-1)). P is reset to P0
whenever one of its diagonal elements exceeds ``reset_threshold`` (Section 5.3: gamma = 0.8,
P0 = 20 I, reset above 50).
"""

from __future__ import annotations

import numpy as np


class RecursiveLeastSquares:
    """Theta (rows: outputs, columns: regressors) and its covariance P."""

    def __init__(self, theta0: np.ndarray, forgetting: float = 0.8, p0: float = 20.0,
                 reset_threshold: float = 50.0):
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting: must be in (0, 1], got {forgetting}")
        if not p0 > 0 or not reset_threshold > p0:
            raise ValueError("rlse: need 0 < p0 < reset_threshold")
        self.theta = np.array(theta0, dtype=float)
        self.forgetting = forgetting
        self.p0 = p0
        self.reset_threshold = reset_threshold
        self.covariance = p0 * np.eye(self.theta.shape[1])
        self.resets = 0

    def update(self, phi: np.ndarray, y: np.ndarray) -> None:
        """One step of (4.6) with regressor phi and observation y, then the reset rule."""
        phi = np.asarray(phi, dtype=float)
        y = np.asarray(y, dtype=float)
        if phi.shape != (self.theta.shape[1],) or y.shape != (self.theta.shape[0],):
            raise ValueError(
                f"rlse: expected phi of length {self.theta.shape[1]} and y of length "
                f"{self.theta.shape[0]}, got {phi.shape} and {y.shape}"
            )
        p_phi = self.covariance @ phi
        alpha = 1.0 / (1.0 + phi @ p_phi)
        self.theta = self.theta + alpha * np.outer(y - self.theta @ phi, p_phi)
        self.covariance = (self.covariance - alpha * np.outer(p_phi, p_phi)) / self.forgetting
        if np.max(np.diag(self.covariance)) > self.reset_threshold:
            self.covariance = self.p0 * np.eye(len(phi))
            self.resets += 1
