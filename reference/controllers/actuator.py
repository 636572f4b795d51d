"""The actuator clamp of the float laws: each joint's torque limited to the arm spec's
``torque_limit`` (reference/arms/*.toml), as the integer program and its FloatBackend twin do
(``torque.limit``), and how often it bit.

Without it a float law's figures are those of an unlimited actuator, which the firmware's
integers never are; with it a float, a fixed-point and a composite column of a campaign compare
the same actuator. ``clamps`` counts the joint torques that were clamped (one per joint and
step), the integer program's ``torque.limit`` saturation count.
"""

from __future__ import annotations

import numpy as np


class ActuatorClamp:
    """tau -> clip(tau, -limit, limit) per joint; ``clamps``: how many joint torques it cut."""

    def __init__(self, limits):
        self.limits = np.asarray(limits, dtype=float)
        self.clamps = 0

    def reset(self) -> None:
        self.clamps = 0

    def apply(self, tau: np.ndarray) -> np.ndarray:
        over = np.abs(tau) > self.limits
        if not over.any():
            return tau
        self.clamps += int(over.sum())
        return np.clip(tau, -self.limits, self.limits)
