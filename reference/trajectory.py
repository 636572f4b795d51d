"""Desired end-point paths: the paper's circle (Fig. 2-3) under a choice of speed profiles.

The path angle s(t) runs from 0 to 2 pi over ``duration`` seconds, then the end-point is held at
the start point. ``trapezoidal`` is the paper's (Fig. 3(a): 1 s accelerating, 2 s cruising, 1 s
decelerating; its acceleration jumps at the end, which excites the paper's "long lasting
oscillations"); ``quintic`` and ``cycloidal`` are smooth alternatives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm import PathSpec

PROFILES = ("trapezoidal", "quintic", "cycloidal")


def path_fraction(tau: np.ndarray, profile: str, ramp: float = 0.25) -> np.ndarray:
    """Normalised path angle s/s_max in [0, 1] at normalised time tau = t / duration.

    ``ramp`` is the trapezoid's accelerating (and decelerating) share of the duration.
    """
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    if profile == "trapezoidal":
        v = 1.0 / (1.0 - ramp)                      # cruise speed in units of s_max / duration
        a = v / ramp
        up = 0.5 * a * tau**2
        cruise = 0.5 * a * ramp**2 + v * (tau - ramp)
        down = 1.0 - 0.5 * a * (1.0 - tau) ** 2
        return np.where(tau < ramp, up, np.where(tau <= 1.0 - ramp, cruise, down))
    if profile == "quintic":
        return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    if profile == "cycloidal":
        return tau - np.sin(2.0 * np.pi * tau) / (2.0 * np.pi)
    raise ValueError(f"profile: {profile!r} is not one of {', '.join(PROFILES)}")


@dataclass(frozen=True)
class CirclePath:
    """The end-point circle of an arm's path spec, traced once in ``duration`` seconds."""

    path: PathSpec
    endpoint_dim: int
    profile: str = "trapezoidal"
    duration: float = 4.0

    def __post_init__(self):
        if self.profile not in PROFILES:
            raise ValueError(f"profile: {self.profile!r} is not one of {', '.join(PROFILES)}")
        if not self.duration > 0:
            raise ValueError(f"duration: must be > 0, got {self.duration}")

    def angle(self, t) -> np.ndarray:
        """Path angle s(t) (rad), counter-clockwise from the start point."""
        return 2.0 * np.pi * path_fraction(np.asarray(t) / self.duration, self.profile)

    def __call__(self, t) -> np.ndarray:
        """Desired end-point p_d(t); an array of times gives one row per time."""
        t = np.asarray(t, dtype=float)
        s = self.angle(t)
        cx, cy = self.path.centre
        columns = [cx + self.path.radius * np.cos(s), cy + self.path.radius * np.sin(s)]
        if self.endpoint_dim == 3:
            columns.append(np.full_like(s, self.path.orientation))
        return np.stack(columns, axis=-1)

    @property
    def start(self) -> np.ndarray:
        return self(0.0)
