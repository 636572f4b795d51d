"""Pole placement for the error equations: Z matrices, slow gains (3.12)/(5.4), fast gains (3.8).

Both loops are placed as double real poles z0 = 1 / (1 - s T), i.e. the error equation
e_k + Z1 e_{k-1} + Z2 e_{k-2} = 0 (3.13), (3.9), (5.5) has the characteristic polynomial
(z - z0)^2, so Z1 = -2 z0 I and Z2 = z0^2 I.

The paper prints z = 0.8333 (slow) and 0.6250 (fast), which equal 1/(1 + 20T) and 1/(1 + 60T)
only for T = 10 ms, not the T = 5 ms it simulates (erratum 1). ``poles="formula"`` (default)
uses s = -20 and s = -60 with the actual T; ``poles="printed"`` uses the printed decimals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POLE_CHOICES = ("formula", "printed")
PRINTED_SLOW_POLE = 0.8333
PRINTED_FAST_POLE = 0.6250


def discrete_pole(s: float, period: float) -> float:
    """z = 1 / (1 - s T): the backward-difference image of a continuous pole s."""
    return 1.0 / (1.0 - s * period)


@dataclass(frozen=True)
class PolePlacement:
    """Double poles of the slow (tracking) and fast (vibration) error equations."""

    slow: float
    fast: float

    @classmethod
    def choose(cls, poles: str, period: float, slow_rate: float = -20.0,
               fast_rate: float = -60.0) -> PolePlacement:
        if poles == "formula":
            return cls(discrete_pole(slow_rate, period), discrete_pole(fast_rate, period))
        if poles == "printed":
            return cls(PRINTED_SLOW_POLE, PRINTED_FAST_POLE)
        raise ValueError(f"poles: {poles!r} is not one of {', '.join(POLE_CHOICES)}")

    def slow_z(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """(Z1_bar, Z2_bar) of (3.13) / (5.5)."""
        return -2.0 * self.slow * np.eye(size), self.slow**2 * np.eye(size)

    def fast_z(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """(Z1_hat, Z2_hat) of (3.9)."""
        return -2.0 * self.fast * np.eye(size), self.fast**2 * np.eye(size)


def slow_gains(a: np.ndarray, b: np.ndarray, z1: np.ndarray, z2: np.ndarray,
               period: float) -> tuple[np.ndarray, np.ndarray]:
    """K1_bar, K2_bar (3.12) (the same form as K_q1, K_q2 in (5.4))."""
    identity = np.eye(len(a))
    a_plus_tb = a + period * b
    k1 = (a + a_plus_tb @ (z1 + identity)) / period**2
    k2 = b / period + a_plus_tb @ (z2 - identity) / period**2
    return k1, k2


def minimum_norm_solve(e_ep: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """K with E_ep K = rhs: exact for m = n, minimum-norm E_ep^T (E_ep E_ep^T)^-1 rhs for m < n
    (erratum 3)."""
    m, n = e_ep.shape
    if m > n:
        raise ValueError(f"E_ep is {m} x {n}: (3.8) has no solution for m > n")
    if m == n:
        return np.linalg.solve(e_ep, rhs)
    return e_ep.T @ np.linalg.solve(e_ep @ e_ep.T, rhs)


def fast_gains(e_ep: np.ndarray, e_ee: np.ndarray, stiffness: np.ndarray, z1: np.ndarray,
               z2: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """K1_hat, K2_hat (n x m) solving (3.8) with K's = T^2 Ks."""
    identity = np.eye(len(e_ee))
    spring = identity + e_ee @ (period**2 * stiffness)          # I + E_ee K's
    k1 = minimum_norm_solve(e_ep, -(spring @ z1 + 2.0 * identity)) / period**2
    k2 = minimum_norm_solve(e_ep, -(spring @ z2 - identity)) / period**2
    return k1, k2
