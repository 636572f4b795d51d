"""Collocated computed-torque control in joint space (5.1)-(5.4), with optional static compensation.

    tau_k = T^-2 A_qq D2 q^d_k + T^-1 B_qq D q^d_k + c_q + K_q1 e^q_{k-1} + K_q2 e^q_{k-2}   (5.3)

with K_q1, K_q2 from (5.4) placing the poles of (5.5). The parameters come from the rigid model
(5.1) at the measured joint state, q_dot ~ D q_k / T.

- ``static_compensation=False`` (Section 5.2, first simulation): links assumed rigid, so
  q^d comes from inverse kinematics of p^d with delta = 0 and the model is taken at delta = 0.
- ``static_compensation=True`` (second simulation): q^d comes from p^d assuming quasi-static
  deflections delta_bar = -Ks^-1 c_delta (erratum 2: the paper prints +Ks^-1), and the model is
  taken at the measured q_k, delta_k with D delta_k = 0.
"""

from __future__ import annotations

import numpy as np

from ..dynamics import ArmDynamics
from ..inverse_kinematics import solve_joints, static_equilibrium
from ..plant import Measurement
from .base import Controller, SampleHistory
from .gains import PolePlacement, slow_gains


class CollocatedController(Controller):
    """(5.3)-(5.4); see the module docstring for the two variants."""

    def __init__(self, dyn: ArmDynamics, period: float = 0.005, poles: str = "formula",
                 static_compensation: bool = False, elbow: str = "up"):
        super().__init__(dyn, period)
        self.name = "collocated-static" if static_compensation else "collocated"
        self.static_compensation = static_compensation
        self.elbow = elbow
        self.z1, self.z2 = PolePlacement.choose(poles, period).slow_z(dyn.n)
        self.q_desired = SampleHistory(3)
        self.q_measured = SampleHistory(2)
        self._last_x_desired: np.ndarray | None = None

    def desired_joints(self, setpoint: np.ndarray) -> np.ndarray:
        """q^d for p^d: rigid inverse kinematics, or quasi-static with deflection."""
        guess = self._last_x_desired
        if self.static_compensation:
            x = static_equilibrium(self.dyn, setpoint, guess, elbow=self.elbow)
        else:
            if guess is None:
                guess = static_equilibrium(self.dyn, setpoint, elbow=self.elbow)
            x = solve_joints(self.dyn, setpoint, np.zeros(self.dyn.m), guess)
        self._last_x_desired = x
        return x[: self.dyn.n]

    def reset(self, meas: Measurement, setpoint: np.ndarray, holding_torque: np.ndarray) -> None:
        self.check_measurement(meas, setpoint)
        self._last_x_desired = None
        self.q_desired.fill(self.desired_joints(setpoint))
        self.q_measured.fill(meas.q)
        self.step_index = 0

    def step(self, meas: Measurement, setpoint_next: np.ndarray) -> np.ndarray:
        self.check_measurement(meas, setpoint_next)
        n, T = self.dyn.n, self.period
        self.q_measured.push(meas.q)
        self.q_desired.push(self.desired_joints(setpoint_next))
        qd_next, qd_now, qd_prev = self.q_desired[0], self.q_desired[1], self.q_desired[2]
        delta = meas.delta if self.static_compensation else np.zeros(self.dyn.m)
        x = np.concatenate([meas.q, delta])
        q_rate = (self.q_measured[0] - self.q_measured[1]) / T
        x_dot = np.concatenate([q_rate, np.zeros(self.dyn.m)])
        a_qq = self.dyn.mass_matrix(x)[:n, :n]
        b_qq = self.dyn.damping_matrix[:n, :n]
        c_q = self.dyn.bias(x, x_dot)[:n]
        k1, k2 = slow_gains(a_qq, b_qq, self.z1, self.z2, T)               # (5.4)
        error_now = qd_now - self.q_measured[0]                             # e^q_{k-1}
        error_prev = qd_prev - self.q_measured[1]                           # e^q_{k-2}
        tau = (a_qq @ (qd_next - 2 * qd_now + qd_prev) / T**2              # (5.3)
               + b_qq @ (qd_next - qd_now) / T + c_q + k1 @ error_now + k2 @ error_prev)
        self.step_index += 1
        return tau
