"""Non-collocated two-time-scale composite control with parameters computed along the desired
path (3.5)-(3.15).

Slow part, computed torque in cartesian coordinates with pole placement (3.10), (3.12):

    tau_bar_k = T^-2 A_pp D2 p^d_k + T^-1 B_pp D p^d_k + c_p + K1_bar e_{k-1} + K2_bar e_{k-2}

Fast part, feedback from the deflections about their quasi-static value (3.14) with eps_bar
from (3.5) and the gains K1_hat, K2_hat of (3.8):

    eps_bar_k = -Ks^-1 [A_ep A_pp^-1 (tau_bar_k - T^-1 B_pp D p_bar_k - c_p) + c_eps]     (3.5)
    tau_hat_k = K1_hat eps_{k-1} + K2_hat eps_{k-2} - (K1_hat + K2_hat) eps_bar_k         (3.14)

The torque is clamped at each joint's ``torque_limit`` (the arm spec's actuator; ``actuator``
counts the clamps), as the shipped law and the firmware's integers are, so that the two laws
are compared on the same actuator.

D p_bar_k needs p_k before it is measured: p^d_k - p_{k-1} is used (erratum 4). ``eps_bar``
selects (3.14) as printed (eps_bar held constant over three samples, default) or the variant
that keeps the stored eps_bar_{k-1}, eps_bar_{k-2} (not the paper's scheme; erratum 5).

The parameters A_pp, ..., c_eps are computed from the bulk model along the desired path
(Section 4, first paragraph): p_k = p^d_k, eps_k = -Ks^-1 (T^-2 A_ep D2 p^d_k + c_eps), the
joint state solved by inverse kinematics and its rate by backward differences.
"""

from __future__ import annotations

import numpy as np

from ..cartesian import CartesianModel, cartesian_inertia_and_bias, cartesian_model
from ..dynamics import ArmDynamics
from ..inverse_kinematics import solve_joints, static_equilibrium
from ..plant import Measurement
from .actuator import ActuatorClamp
from .base import Controller, SampleHistory
from .gains import PolePlacement, fast_gains, slow_gains

EPS_BAR_CHOICES = ("printed", "stored")


class DesiredPathModel:
    """The cartesian model (2.5)-(2.6) at successive points of the desired path."""

    def __init__(self, dyn: ArmDynamics, period: float, elbow: str = "up",
                 iterations: int = 6):
        self.dyn = dyn
        self.period = period
        self.elbow = elbow
        self.iterations = iterations
        self.x_prev: np.ndarray | None = None

    def start(self, setpoint: np.ndarray) -> None:
        self.x_prev = static_equilibrium(self.dyn, setpoint, elbow=self.elbow)

    def next(self, setpoint: np.ndarray, second_difference: np.ndarray) -> CartesianModel:
        """Model at p^d_k given D2 p^d_k; advances along the path."""
        dyn, T = self.dyn, self.period
        stiffness = np.diag(dyn.fictitious_stiffness)
        x = self.x_prev.copy()
        n = dyn.n
        for _ in range(self.iterations):      # only A_ep and c_eps here: B_c and E are not formed
            x = solve_joints(dyn, setpoint, x[n:], x)
            a_cart, c_cart = cartesian_inertia_and_bias(dyn, x, (x - self.x_prev) / T)
            deflection = -(a_cart[n:, :n] @ second_difference / T**2 + c_cart[n:]) / stiffness
            x = np.concatenate([x[: dyn.n], deflection])
        x = solve_joints(dyn, setpoint, x[dyn.n:], x)
        model = cartesian_model(dyn, x, (x - self.x_prev) / T)
        self.x_prev = x
        return model


class CompositeController(Controller):
    """(3.5)-(3.15) with the model computed along the desired path."""

    name = "composite"

    def __init__(self, dyn: ArmDynamics, period: float = 0.005, poles: str = "formula",
                 eps_bar: str = "printed", elbow: str = "up"):
        super().__init__(dyn, period)
        if eps_bar not in EPS_BAR_CHOICES:
            raise ValueError(f"eps_bar: {eps_bar!r} is not one of {', '.join(EPS_BAR_CHOICES)}")
        if dyn.m > dyn.n:
            raise ValueError(f"composite: m = {dyn.m} > n = {dyn.n}, (3.8) has no solution")
        self.eps_bar_mode = eps_bar
        placement = PolePlacement.choose(poles, period)
        self.z1_bar, self.z2_bar = placement.slow_z(dyn.n)
        self.z1_hat, self.z2_hat = placement.fast_z(dyn.m)
        self.path_model = DesiredPathModel(dyn, period, elbow)
        self.setpoints = SampleHistory(3)
        self.endpoints = SampleHistory(2)
        self.deflections = SampleHistory(2)
        self.eps_bar_history = SampleHistory(2)
        self.actuator = ActuatorClamp(dyn.arm.torque_limits)

    def reset(self, meas: Measurement, setpoint: np.ndarray, holding_torque: np.ndarray) -> None:
        self.check_measurement(meas, setpoint)
        self.actuator.reset()
        self.path_model.start(setpoint)
        self.setpoints.fill(setpoint)
        self.endpoints.fill(meas.p)
        self.deflections.fill(meas.delta)
        self.eps_bar_history.fill(meas.delta)
        self.step_index = 0

    def step(self, meas: Measurement, setpoint_next: np.ndarray) -> np.ndarray:
        self.check_measurement(meas, setpoint_next)
        dyn, T = self.dyn, self.period
        self.setpoints.push(setpoint_next)
        self.endpoints.push(meas.p)
        self.deflections.push(meas.delta)
        pd_k, pd_k1, pd_k2 = self.setpoints[0], self.setpoints[1], self.setpoints[2]
        second_difference = pd_k - 2 * pd_k1 + pd_k2
        model = self.path_model.next(pd_k, second_difference)
        k1_bar, k2_bar = slow_gains(model.A_pp, model.B_pp, self.z1_bar, self.z2_bar, T)
        error_1 = pd_k1 - self.endpoints[0]                                  # e_{k-1}
        error_2 = pd_k2 - self.endpoints[1]                                  # e_{k-2}
        tau_bar = (model.A_pp @ second_difference / T**2 + model.B_pp @ (pd_k - pd_k1) / T
                   + model.c_p + k1_bar @ error_1 + k2_bar @ error_2)        # (3.10)
        if dyn.m == 0:
            self.step_index += 1
            return self.actuator.apply(tau_bar)
        stiffness = dyn.fictitious_stiffness
        k1_hat, k2_hat = fast_gains(model.E_ep, model.E_ee, stiffness,
                                    self.z1_hat, self.z2_hat, T)             # (3.8)
        slow_rate = (pd_k - self.endpoints[0]) / T                           # erratum 4
        eps_bar = -np.linalg.solve(stiffness, model.A_ep @ np.linalg.solve(
            model.A_pp, tau_bar - model.B_pp @ slow_rate - model.c_p) + model.c_e)   # (3.5)
        if self.eps_bar_mode == "printed":
            reference_1 = reference_2 = eps_bar                              # (3.14)
        else:
            reference_1, reference_2 = self.eps_bar_history[0], self.eps_bar_history[1]
        self.eps_bar_history.push(eps_bar)
        tau_hat = (k1_hat @ (self.deflections[0] - reference_1)
                   + k2_hat @ (self.deflections[1] - reference_2))
        self.step_index += 1
        return self.actuator.apply(tau_bar + tau_hat)
