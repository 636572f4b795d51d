"""The physical law's program as a closed-loop controller (``ProgramController`` for it)."""

from __future__ import annotations

import numpy as np

from ...cases import Scenario
from ..controller import ProgramController
from .law import PhysicalConstants, PhysicalProgram, physical_constants


def scenario_physical_constants(scenario: Scenario,
                                adaptation: str = "nominal") -> PhysicalConstants:
    """The law's constants for a scenario's arm, path start and options."""
    o = scenario.options
    _, holding = scenario.initial_state()
    return physical_constants(scenario.arm, scenario.path.start, holding, o.period, o.poles,
                              adaptation)


class PhysicalProgramController(ProgramController):
    """``PhysicalProgram`` on a backend, sensors in and torques out as the CAN frames carry
    them (``ProgramController``); no estimator: the nominal computed composite law."""

    @staticmethod
    def constants_for(scenario: Scenario) -> PhysicalConstants:
        return scenario_physical_constants(scenario)

    @staticmethod
    def program_for(backend, constants: PhysicalConstants) -> PhysicalProgram:
        return PhysicalProgram(backend, constants)

    def estimate(self) -> np.ndarray:
        """theta_applied as real numbers."""
        theta = np.array(self.state.theta_applied, dtype=float)
        if self.backend.fixed:
            theta *= 2.0 ** -self.backend.frac("est.theta_applied")
        return theta


class LearningProgramController(PhysicalProgramController):
    """``PhysicalProgram`` with its estimator (adaptation "physical")."""

    @staticmethod
    def constants_for(scenario: Scenario) -> PhysicalConstants:
        return scenario_physical_constants(scenario, "physical")
