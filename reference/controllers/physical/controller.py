"""The shipped adaptive law: the composite law (3.5)-(3.14) on the corrected bulk model computed
on line from the measured state, fed by the slow physical estimator under the supervisor.

At every sample, from the measured x_k = [q_k; delta_k] (no table over time: the path may be any
path that arrives on the bus):

    model     = cartesian form (2.5)-(2.6), E (3.4) of the bulk model + theta_applied (model.py)
                at x = [q_k; delta_f,k] and x_dot = Jz^-1 [D p^d_k / T; delta_dot_f]
    tau_bar_k = T^-2 A_pp D2 p^d_k + T^-1 B_pp D p^d_k + c_p + K1_bar e_{k-1} + K2_bar e_{k-2}
                                                                                  (3.10), (3.12)
    eps_bar_k = -Ks^-1 [A_ep A_pp^-1 (tau_bar_k - T^-1 B_pp (p^d_k - p_{k-1}) - c_p) + c_eps]
                                                                                  (3.5), err. 4
    tau_hat_k = K1_hat (eps_{k-1} - eps_bar_{k-1}) + K2_hat (eps_{k-2} - eps_bar_{k-2})
                                                                       (3.14) stored, erratum 5
    tau_k     = tau_bar_k + tau_hat_k, each joint clamped at the arm's torque_limit

with K1_hat, K2_hat from (3.8) on the corrected E_ep, E_ee and Ks. The velocity the model needs
comes from the desired end-point rate, not a difference of quantised angles; the deflection
rate is the estimator's filtered one. No excitation is added: the payload and stiffness are
seen through gravity and the path's own accelerations.

Gap guard (``lost_steps``): after g lost periods the missing samples of p and eps are taken on
the straight line between the last sample and the present one, the missing setpoints on the
parabola through the two last setpoints and the present one (the path's own acceleration), the
held torque is the torque history, eps_bar is held, and the estimator waits for three measured
consecutive samples before it learns again (estimator.py). Why a parabola for p^d: on the
straight line D2 p^d is zero at the bridge step, so the stored eps_path (the quasi-static
reference, which carries A_ep D2 p^d / T^2) jumps by about 6 mrad, and through the 2-3e4 N m/rad
fast gains one lost period asked for 190-272 N m, two for 257-342 N m (joint 2's limit: 200 N m;
paper arm, lost at 0.5, 1 and 3 s). On the parabola the peak stays that of the run without a
loss (125 / 83 N m) but for 97 N m on joint 2 with two lost at 1 s, and max |e_x|, |e_y| stay
within 0.45 / 0.41 % (0.41 / 0.34 % without a loss). Holding eps_path over the bridge step
instead still asked for 274 N m (two lost at 1 s).

Input gate (``holds_outlier``): a sample some angle of which is off the straight line of the
two last raw samples by more than s SPIKE_ACCELERATION T^2 (s periods after the last;
``estimator.outlier``) is a sensor outlier: a lost step (the torque held, the gap guard bridges
it), at most SPIKE_HOLD_MAX running, then the law resumes from it (a jump that stays, such as
a stuck word moving again). faults-small's spike case: 39 saturations (``bracket``,
``phys.feedback_acc``, ``tau_fast`` on deflection spikes, the clamp on joint spikes) before it,
none after.

``resume`` (leaving a safe state) seeds every history from the next measurement and setpoint
(no feedforward on that step), and the step after it takes the setpoint history on the line
through its two setpoints (the path's own rate, no acceleration spike); the estimate and what
the supervisor applies are kept.
"""

from __future__ import annotations

import numpy as np

from ...dynamics import ArmDynamics
from ...inverse_kinematics import static_equilibrium
from ...plant import Measurement
from ..actuator import ActuatorClamp
from ..base import Controller, SampleHistory
from ..gains import PolePlacement, fast_gains, slow_gains
from .estimator import SPIKE_HOLD_MAX, EstimatorSettings, PhysicalEstimator, outlier
from .model import CorrectedModel
from .supervisor import Supervisor, SupervisorSettings

QUASI_STATIC_CHOICES = ("path", "printed", "stored")
#: the largest step of the stored quasi-static reference per period (rad), "path" variant
PATH_SLEW = 2e-3
#: the largest force of the present feedback offset, Ks |eps_bar - eps_path| (N m per
#: fictitious joint), "path" variant: 3 mrad on the paper arm's link (Ks 400 N m/rad), 15 mrad
#: on the three-link arm's forearm (80). With ideal sensors the offset stays within 3.7 mrad
#: (p99, paper arm, nominal plant); at 12 bits it is the quantum's noise (29 mrad rms nominal,
#: 95 mrad with a payload on soft links) fed to the fast loop as its reference
OFFSET_FORCE_LIMIT = 1.2


class PhysicalAdaptiveController(Controller):
    """The shipped adaptive mode (``adaptation = "physical"``); see the module docstring."""

    name = "adaptive"
    adaptation = "physical"

    def __init__(self, dyn: ArmDynamics, period: float = 0.005, poles: str = "formula",
                 estimator: EstimatorSettings | None = None,
                 supervisor: SupervisorSettings | None = None, learn: bool = True,
                 quasi_static: str = "path"):
        super().__init__(dyn, period)
        if dyn.m > dyn.n:
            raise ValueError(f"adaptive: m = {dyn.m} > n = {dyn.n}, (3.8) has no solution")
        placement = PolePlacement.choose(poles, period)
        self.z1_bar, self.z2_bar = placement.slow_z(dyn.n)
        self.z1_hat, self.z2_hat = placement.fast_z(dyn.m)
        self.model = CorrectedModel(dyn)
        self.estimator_settings = estimator
        self.supervisor_settings = supervisor
        self.learn = learn
        if quasi_static not in QUASI_STATIC_CHOICES:
            raise ValueError(f"quasi_static: {quasi_static!r} is not one of "
                             f"{', '.join(QUASI_STATIC_CHOICES)}")
        self.quasi_static = quasi_static
        self.setpoints = SampleHistory(3)
        self.endpoints = SampleHistory(2)
        self.deflections = SampleHistory(2)
        self.eps_bar_history = SampleHistory(2)
        self.torques = SampleHistory(2)
        self.theta_log: list[np.ndarray] = []
        self.applied_log: list[np.ndarray] = []
        self.gap = 0                         # periods lost before the next call
        #: each joint's torque within the arm spec's torque_limit (the integer program's
        #: ``torque.limit``); ``actuator.clamps`` counts how often it bit
        self.actuator = ActuatorClamp(dyn.arm.torque_limits)
        self.resuming = False
        self.seeded = False                  # the last step seeded the histories (resume)
        self.outliers = 0                    # samples the input gate held as lost
        self._new_estimator()

    def _new_estimator(self) -> None:
        self.estimator = PhysicalEstimator(self.model, self.period, self.estimator_settings)
        self.supervisor = Supervisor(self.model.layout.size, self.estimator.row_noise,
                                     self.supervisor_settings)

    def nominal_holding_torque(self, setpoint: np.ndarray) -> np.ndarray:
        """The nominal model's holding torque at rest with the end-point on ``setpoint``: what
        the firmware takes for the torque held before t = 0 (its HOLDING_TORQUE0)."""
        x0 = static_equilibrium(self.dyn, np.asarray(setpoint, dtype=float),
                                elbow=self.dyn.arm.path.elbow)
        return self.dyn.gravity_torque(x0)[: self.dyn.n]

    def reset(self, meas: Measurement, setpoint: np.ndarray, holding_torque: np.ndarray) -> None:
        """The path start. ``holding_torque`` (the plant's, from the loop) is not used: the law
        starts from its nominal model's (``nominal_holding_torque``), as the firmware, which is
        not told the plant's (measured: robustness-full sample 26, told the plant's 0.97 / 1.15
        %, the nominal 1.58 / 2.62 %, the integer program's figure)."""
        self.check_measurement(meas, setpoint)
        holding_torque = self.nominal_holding_torque(setpoint)
        self._new_estimator()
        x = np.concatenate([meas.q, meas.delta])
        self.estimator.start(x, holding_torque)
        if self.learn:
            self.supervisor.seed(self.estimator.theta, self.estimator.last_residual_nominal,
                                 self.estimator.last_residual_estimate)
        self.setpoints.fill(setpoint)
        self.endpoints.fill(meas.p)
        self.deflections.fill(meas.delta)
        self.eps_bar_history.fill(meas.delta)
        self.torques.fill(holding_torque)
        self.theta_log, self.applied_log = [], []
        self.step_index = 0
        self.gap, self.resuming, self.seeded = 0, False, False
        self.outliers = 0
        self.actuator.reset()

    def lost_steps(self, periods: int) -> None:
        self.gap += periods

    def resume(self) -> None:
        """The next step seeds the histories from its measurement and setpoint."""
        self.resuming = True

    def _bridge(self, meas: Measurement, setpoint_next: np.ndarray) -> None:
        """The samples lost over ``self.gap`` periods: p and eps on the line to the present
        ones, p^d on the parabola (``_parabola``)."""
        g = self.gap

        def line(history: SampleHistory, now: np.ndarray) -> None:
            last = history[0]
            lost = [last + (now - last) * j / (g + 1) for j in range(g, 0, -1)]
            history.samples = (lost + history.samples)[: history.depth]

        self.setpoints.samples = (self._parabola(np.asarray(setpoint_next, dtype=float))
                                  + self.setpoints.samples)[: self.setpoints.depth]
        line(self.endpoints, meas.p)
        line(self.deflections, meas.delta)
        self.eps_bar_history.fill(self.eps_bar_history[0])
        self.torques.fill(self.torques[0])
        self.estimator.bridge(np.concatenate([meas.q, meas.delta]), g)

    def _parabola(self, now: np.ndarray) -> list[np.ndarray]:
        """The setpoints lost over ``self.gap`` periods, newest first, on the parabola through
        p^d_{a-1}, p^d_a (the two last) and ``now`` = p^d_{a+s} (s = gap + 1): the line from
        p^d_a to now less j (s - j) / (s (s + 1)) times the curvature
        now - (s + 1) p^d_a + s p^d_{a-1}, so D2 p^d keeps the path's own acceleration."""
        span, last = self.gap + 1, self.setpoints[0]
        curvature = now - (span + 1) * last + span * self.setpoints[1]
        return [last + (now - last) * j / span
                - curvature * (j * (span - j)) / (span * (span + 1))
                for j in range(self.gap, 0, -1)]

    def _seed(self, meas: Measurement, setpoint_next: np.ndarray) -> None:
        """Leaving a safe state: every history at the present measurement and setpoint."""
        self.setpoints.fill(setpoint_next)
        self.endpoints.fill(meas.p)
        self.deflections.fill(meas.delta)
        self.eps_bar_history.fill(meas.delta)
        self.torques.fill(self.torques[0])
        self.estimator.reseed(np.concatenate([meas.q, meas.delta]))

    def estimate(self, x: np.ndarray) -> np.ndarray:
        """Estimator and supervisor for the sample x; the theta the law applies."""
        torque_mean = 0.5 * (self.torques[0] + self.torques[1])
        theta = self.estimator.update(x, torque_mean, learn=self.learn)
        if not self.learn:                      # the nominal computed law alone
            applied = np.zeros_like(theta)
        elif not self.estimator.learning:       # waiting after a gap: keep what is applied
            applied = self.supervisor.applied
        else:
            applied = self.supervisor.update(theta, self.estimator.last_residual_nominal,
                                             self.estimator.last_residual_estimate)
        self.theta_log.append(theta.copy())
        self.applied_log.append(applied.copy())
        return applied

    def model_state(self, meas: Measurement) -> np.ndarray:
        """x for the model: the measured q and the filtered deflection (the raw deflection
        would feed the vibration back through the model: 4.5 % against 0.67 % max |e_x|)."""
        return np.concatenate([meas.q, self.estimator.angles.outputs[0][self.dyn.n:]])

    def model_rate(self, x: np.ndarray, pd_k: np.ndarray, pd_k1: np.ndarray,
                   jacobian: np.ndarray | None = None) -> np.ndarray:
        """x_dot for the model: the desired end-point rate and the filtered deflection rate
        (``jacobian``: ``dyn.jacobian(x)`` when the caller has it)."""
        n, T = self.dyn.n, self.period
        outputs = self.estimator.angles.outputs
        deflection_rate = (outputs[0][n:] - outputs[1][n:]) / T
        jacobian = self.dyn.jacobian(x) if jacobian is None else jacobian
        rhs = (pd_k - pd_k1) / T - jacobian[:, n:] @ deflection_rate
        return np.concatenate([np.linalg.solve(jacobian[:, :n], rhs), deflection_rate])

    def _path_reference(self, eps_path: np.ndarray) -> np.ndarray:
        """The stored quasi-static reference: on the first step after the histories were
        filled from a measurement (the path start, a resume) its history is this first
        eps_path (not the measured deflection, which differs from the model's by the
        quantum and the estimate: 5 mrad, 180 N m through K1_hat at 12 bits, payload 3.8 kg,
        Ks x0.55); after that it moves at most ``PATH_SLEW`` per step, so the path's
        acceleration jumps (trapezoid at 0, 1, 3, 4 s) do not kick the fast loop."""
        if self.step_index == 0 or self.seeded:
            self.eps_bar_history.fill(eps_path)
            return eps_path
        last = self.eps_bar_history[0]
        return last + np.clip(eps_path - last, -PATH_SLEW, PATH_SLEW)

    def holds_outlier(self, meas: Measurement) -> bool:
        """The law's input gate: a sample some angle of which is off the straight line
        through the two last samples by more than the arm can move (``estimator.outlier``:
        SPIKE_ACCELERATION T^2 per period since the last sample) is a sensor outlier (a
        spike), taken as a lost step: the torque held, the next step bridges it (the gap
        guard), at most
        SPIKE_HOLD_MAX samples running; an outlier after SPIKE_HOLD_MAX lost periods is a
        jump that stays (a stuck word moving again): the law resumes from it (``resume``: the
        histories seeded, as after a safe state), since bridging to it would leave a kink that
        the gate would hold again. Not on the path start, a resume or the step after it (their
        history is the seed, not the arm's motion)."""
        if self.step_index == 0 or self.resuming or self.seeded or self.gap > SPIKE_HOLD_MAX:
            return False
        x = np.concatenate([meas.q, meas.delta])
        x1, x2 = self.estimator.raw_angles[0], self.estimator.raw_angles[1]
        if not outlier(x, x1, x2, self.gap + 1, self.period):
            return False
        if self.gap == SPIKE_HOLD_MAX:
            self.resuming = True
            return False
        self.gap += 1
        self.outliers += 1
        if self.theta_log:
            self.theta_log.append(self.theta_log[-1].copy())
            self.applied_log.append(self.applied_log[-1].copy())
        return True

    def step(self, meas: Measurement, setpoint_next: np.ndarray) -> np.ndarray:
        self.check_measurement(meas, setpoint_next)
        if self.holds_outlier(meas):
            return self.torques[0].copy()
        dyn, T = self.dyn, self.period
        extrapolate = self.seeded
        self.seeded = False
        if self.resuming:
            self._seed(meas, setpoint_next)
            self.resuming, self.seeded = False, True
        elif self.gap:
            self._bridge(meas, setpoint_next)
        self.gap = 0
        self.setpoints.push(setpoint_next)
        if extrapolate:              # second step after a resume: the path's own rate, D2 p^d = 0
            self.setpoints.samples[2] = 2.0 * self.setpoints[1] - self.setpoints[0]
        self.endpoints.push(meas.p)
        self.deflections.push(meas.delta)
        x = np.concatenate([meas.q, meas.delta])
        theta = self.estimate(x)
        pd_k, pd_k1, pd_k2 = self.setpoints[0], self.setpoints[1], self.setpoints[2]
        second_difference = pd_k - 2 * pd_k1 + pd_k2
        x_model = self.model_state(meas)
        jacobian = dyn.jacobian(x_model)                  # the model rate's and the model's
        model = self.model.cartesian(x_model, self.model_rate(x_model, pd_k, pd_k1, jacobian),
                                     theta, jacobian)
        k1_bar, k2_bar = slow_gains(model.A_pp, model.B_pp, self.z1_bar, self.z2_bar, T)
        error_1 = pd_k1 - self.endpoints[0]                                  # e_{k-1}
        error_2 = pd_k2 - self.endpoints[1]                                  # e_{k-2}
        tau_bar = (model.A_pp @ second_difference / T**2 + model.B_pp @ (pd_k - pd_k1) / T
                   + model.c_p + k1_bar @ error_1 + k2_bar @ error_2)        # (3.10)
        tau = tau_bar
        if dyn.m:
            stiffness = self.model.stiffness(theta)
            k1_hat, k2_hat = fast_gains(model.E_ep, model.E_ee, stiffness,
                                        self.z1_hat, self.z2_hat, T)         # (3.8)
            slow_rate = (pd_k - self.endpoints[0]) / T                       # erratum 4
            eps_bar = -np.linalg.solve(stiffness, model.A_ep @ np.linalg.solve(
                model.A_pp, tau_bar - model.B_pp @ slow_rate - model.c_p) + model.c_e)  # (3.5)
            eps_path = -np.linalg.solve(
                stiffness, model.A_ep @ second_difference / T**2 + model.c_e)
            bound = OFFSET_FORCE_LIMIT / np.diag(stiffness)
            offset = np.clip(eps_bar - eps_path, -bound, bound)
            if self.quasi_static == "path":
                eps_path = self._path_reference(eps_path)
            if self.quasi_static == "printed":                               # (3.14)
                reference_1 = reference_2 = eps_bar
            elif self.quasi_static == "stored":                              # erratum 5
                reference_1, reference_2 = self.eps_bar_history[0], self.eps_bar_history[1]
            else:
                reference_1 = self.eps_bar_history[0] + offset
                reference_2 = self.eps_bar_history[1] + offset
            tau = tau + (k1_hat @ (self.deflections[0] - reference_1)
                         + k2_hat @ (self.deflections[1] - reference_2))     # (3.14)
            self.eps_bar_history.push(eps_path if self.quasi_static == "path" else eps_bar)
        tau = self.actuator.apply(tau)          # the actuator's limit, as the firmware's
        self.torques.push(tau)
        self.step_index += 1
        return tau

    def record(self) -> dict[str, np.ndarray]:
        return {"theta": np.array(self.theta_log), "theta_applied": np.array(self.applied_log)}
