"""What every controller shares: its interface and the history of the last two samples.

Timing convention (paper-notes): the model (2.7) is implicit, tau_k drives p_k, and the feedback
uses e_{k-1} and e_{k-2}. The torque held over [t_{k-1}, t_k) is computed at t_{k-1} from the
latest measurement. In code a step at sample i receives the measurement at t_i and the setpoint
p_d at t_{i+1} and returns the torque held over [t_i, t_{i+1}) (the paper's tau_{i+1}).
Before t = 0 the arm is at rest: every history entry equals the first sample and the held torque
equals the static holding torque.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from ..dynamics import ArmDynamics
from ..plant import Measurement


@dataclass
class SampleHistory:
    """The latest samples, newest first: index 0 is t_i, index 1 is t_{i-1}, ..."""

    depth: int
    samples: list = field(default_factory=list)

    def fill(self, value) -> None:
        self.samples = [np.array(value, dtype=float)] * self.depth

    def push(self, value) -> None:
        self.samples = [np.array(value, dtype=float)] + self.samples[: self.depth - 1]

    def __getitem__(self, age: int) -> np.ndarray:
        return self.samples[age]


class Controller(ABC):
    """A discrete-time controller for one arm, stepped once per sampling period T."""

    #: name used in files and reports
    name: str = "controller"

    def __init__(self, dyn: ArmDynamics, period: float = 0.005):
        self.dyn = dyn
        self.period = period
        self.step_index = 0

    def check_measurement(self, meas: Measurement, setpoint: np.ndarray) -> None:
        """Reject inputs whose sizes do not match the arm, naming the quantity."""
        n, m = self.dyn.n, self.dyn.m
        for label, value, size in (("q", meas.q, n), ("delta", meas.delta, m), ("p", meas.p, n),
                                   ("setpoint p_d", setpoint, n)):
            if np.shape(value) != (size,):
                raise ValueError(
                    f"{self.name}: {label} has shape {np.shape(value)}, expected ({size},) for an "
                    f"arm with n = {n} actual and m = {m} fictitious joints"
                )

    @abstractmethod
    def reset(self, meas: Measurement, setpoint: np.ndarray, holding_torque: np.ndarray) -> None:
        """Start at rest: the arm was at ``meas`` with ``holding_torque`` for all t < 0."""

    @abstractmethod
    def step(self, meas: Measurement, setpoint_next: np.ndarray) -> np.ndarray:
        """Torque held over [t_i, t_{i+1}) from the measurement at t_i and p_d(t_{i+1})."""

    def lost_steps(self, periods: int) -> None:
        """``periods`` sampling periods passed without a call (their inputs were lost; the
        plant held the last torque over them). By default nothing: the next call is taken as
        the next sample (a controller without a gap guard)."""
        return None

    def record(self) -> dict[str, np.ndarray]:
        """Extra per-sample signals to record (e.g. the estimate); empty by default."""
        return {}
