"""The firmware's control step as a closed-loop controller: sensors in, torques out.

``ProgramController`` adapts ``AdaptiveProgram`` to ``reference.loop``. On the fixed backend the
measurement reaches the program quantised exactly as the CAN frames carry it: joint and
fictitious-joint angles as 32-bit binary angles (2^32 per turn), the setpoint as int32 in the
plan's ``endpoint`` format; the torque comes back as int32 in the ``torque`` format. Every step's
integer inputs and outputs are kept (``io``) so that the generated C can be fed the same inputs
and compared word for word. Each step carries its 16-bit step index: ``lost_steps`` makes the
next index jump (the program's gap guard), ``resume`` makes the next step re-seed its histories
(the firmware's ctrl_resume after a safe state); both are recorded in ``io``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..cases import Scenario
from ..controllers.adaptive import initial_estimate
from ..controllers.base import Controller
from ..plant import Measurement
from . import trig
from .backend import FixedBackend, FloatBackend
from .program import STEP_MASK, AdaptiveProgram, ProgramConstants, program_constants
from .qformat import QFormat


def scenario_constants(scenario: Scenario) -> ProgramConstants:
    """The program constants for a scenario's arm, path start and options."""
    o = scenario.options
    x0, holding = scenario.initial_state()
    theta0 = initial_estimate(scenario.dyn, x0, o.period)
    return program_constants(scenario.arm, theta0, scenario.path.start, holding, o.period,
                             o.poles, o.regressor)


@dataclass
class StepIO:
    """The integer inputs and output of every step (fixed backend only)."""

    q_sensor: list = field(default_factory=list)
    delta_sensor: list = field(default_factory=list)
    setpoint: list = field(default_factory=list)
    torque: list = field(default_factory=list)
    step: list = field(default_factory=list)      # the step index (16 bits)
    resume: list = field(default_factory=list)    # 1: ctrl_resume before this step

    def arrays(self) -> dict[str, np.ndarray]:
        return {key: np.array(value, dtype=np.int64) for key, value in self.__dict__.items()}


class ProgramController(Controller):
    """``AdaptiveProgram`` on a backend, as a closed-loop controller."""

    name = "adaptive"

    def __init__(self, scenario: Scenario, backend: FloatBackend | FixedBackend,
                 constants: ProgramConstants | None = None):
        super().__init__(scenario.dyn, scenario.options.period)
        self.backend = backend
        self.constants = constants or self.constants_for(scenario)
        self.program = self.program_for(backend, self.constants)
        self.state = self.program.initial_state()
        self.io = StepIO()
        self.theta_log: list[np.ndarray] = []
        self.inputs: list[tuple] = []
        self.next_index = 0          # the step index of the next call
        self.resuming = 0            # ctrl_resume before the next call
        if backend.fixed:
            self.endpoint_format = QFormat(backend.frac("endpoint"), backend.bits)
            self.torque_format = QFormat(backend.frac("torque"), backend.bits)

    @staticmethod
    def constants_for(scenario: Scenario):
        """The program's constants for a scenario (the paper law's)."""
        return scenario_constants(scenario)

    @staticmethod
    def program_for(backend, constants):
        """The program on ``backend`` (the paper law's)."""
        return AdaptiveProgram(backend, constants)

    def reset(self, meas: Measurement, setpoint: np.ndarray, holding_torque: np.ndarray) -> None:
        self.check_measurement(meas, setpoint)
        self.state = self.program.initial_state()
        self.io = StepIO()
        self.theta_log = []
        self.inputs = []
        self.next_index = 0
        self.resuming = 0

    def lost_steps(self, periods: int) -> None:
        self.next_index = (self.next_index + periods) & STEP_MASK

    def resume(self) -> None:
        """The next step resumes from its measurement (the firmware's ctrl_resume at the
        start of its recovery window in SAFE_STATE)."""
        self.resuming = 1

    def encode(self, meas: Measurement, setpoint: np.ndarray):
        """The program's inputs: as the CAN frames carry them (fixed) or as they are (float)."""
        if not self.backend.fixed:
            return list(meas.q), list(meas.delta), list(setpoint)
        q = [trig.rad_to_binary(float(v)) for v in meas.q]
        delta = [trig.rad_to_binary(float(v)) for v in meas.delta]
        pd = [self.endpoint_format.to_fixed(float(v)) for v in setpoint]
        return q, delta, pd

    def step(self, meas: Measurement, setpoint_next: np.ndarray) -> np.ndarray:
        self.check_measurement(meas, setpoint_next)
        q, delta, pd = self.encode(meas, setpoint_next)
        self.inputs.append((q, delta, pd))
        index, resuming = self.next_index, self.resuming
        if resuming:
            self.program.resume(self.state)
        torque = self.program.step(self.state, q, delta, pd, index)
        self.next_index, self.resuming = (index + 1) & STEP_MASK, 0
        self.theta_log.append(self.estimate())
        if not self.backend.fixed:
            return np.array(torque, dtype=float)
        self.io.q_sensor.append(q)
        self.io.delta_sensor.append(delta)
        self.io.setpoint.append(pd)
        self.io.torque.append(list(torque))
        self.io.step.append(index)
        self.io.resume.append(resuming)
        return np.array([self.torque_format.to_float(v) for v in torque])

    def estimate(self) -> np.ndarray:
        """Theta = [E, -T E c] as real numbers."""
        theta = np.hstack([np.array(self.state.theta_e, dtype=float),
                           np.array(self.state.theta_c, dtype=float)[:, None]])
        if self.backend.fixed:
            theta[:, :-1] *= 2.0 ** -self.backend.frac("theta_e")
            theta[:, -1] *= 2.0 ** -self.backend.frac("theta_c")
        return theta

    def record(self) -> dict[str, np.ndarray]:
        return {"theta": np.array(self.theta_log)}
