"""Test support: the float physical mode's closed loop with its estimator's inputs recorded.

``RecordingController`` is the shipped float controller with a test-side estimator subclass
that logs what ``EstimatorProgram`` takes (the raw residual and regressor of every update, the
start's static sample, gaps and reseeds) and, after every call, what the float estimator and
supervisor hold. Its behaviour is the float controller's: the hooks only copy values.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from reference.cases import Scenario
from reference.controllers.physical.controller import PhysicalAdaptiveController
from reference.controllers.physical.estimator import PhysicalEstimator, start_rows
from reference.controllers.physical.supervisor import Supervisor
from reference.fixed.physical.estimator import estimator_constants
from reference.plant import SensorModel


@dataclass
class Call:
    """One call of the estimator: kind ("start", "update", "gap", "reseed", "spike": the spike
    gate made the next sample wait as after a gap), its raw inputs,
    and the float estimator's and supervisor's state after it."""

    kind: str
    residual: np.ndarray | None = None
    phi: np.ndarray | None = None
    after: dict = field(default_factory=dict)


class RecordingEstimator(PhysicalEstimator):
    """PhysicalEstimator that logs its inputs (the controller logs its outputs)."""

    log: list[Call]

    def start(self, x, holding_torque):
        rest = np.zeros_like(x)
        # what the law side gives EstimatorProgram.start: the static rows of the fictitious
        # joints (``start_rows``, as the integer law's ``prime``)
        residual, phi = start_rows(self.model.nominal_residual(x, rest, rest,
                                                               np.asarray(holding_torque)),
                                   self.model.regressor(x, rest, rest), self.model.dyn.n)
        self.log.append(Call("start", residual, phi))
        super().start(x, holding_torque)

    def bridge(self, x_now, periods):
        self.log.append(Call("gap"))
        super().bridge(x_now, periods)

    def reseed(self, x):
        self.log.append(Call("reseed"))
        super().reseed(x)

    def raw_sample(self, x, torque_mean):
        residual, phi = super().raw_sample(x, torque_mean)
        if self.spiked():              # the spike gate: a gap before this sample (the law's)
            self.log.append(Call("spike"))
        self.log.append(Call("update", residual.copy(), phi.copy()))
        return residual, phi


class RecordingController(PhysicalAdaptiveController):
    """The float physical mode; ``resume_at``: step indices before which it resumes (as after
    a safe state)."""

    def __init__(self, *args, resume_at=(), **kwargs):
        self.log: list[Call] = []
        self.resume_at = set(resume_at)
        super().__init__(*args, **kwargs)

    def _new_estimator(self) -> None:
        self.estimator = RecordingEstimator(self.model, self.period, self.estimator_settings)
        self.estimator.log = self.log
        self.supervisor = Supervisor(self.model.layout.size, self.estimator.row_noise,
                                     self.supervisor_settings)

    def snapshot(self) -> None:
        e, s = self.estimator, self.supervisor
        self.log[-1].after = {"theta": e.theta.copy(), "covariance": e.covariance.copy(),
                              "applied": s.applied.copy(), "cost_nominal": s.cost_nominal,
                              "cost_estimate": s.cost_estimate,
                              "using_estimate": s.using_estimate}

    def reset(self, meas, setpoint, holding_torque):
        self.log.clear()
        super().reset(meas, setpoint, holding_torque)
        self.snapshot()

    def step(self, meas, setpoint_next):
        if self.step_index in self.resume_at:
            self.resume()
        return super().step(meas, setpoint_next)

    def estimate(self, x):
        applied = super().estimate(x)
        self.snapshot()
        return applied


def record(arm: str = "paper-two-link", duration: float = 3.0, lost_steps=(), resume_at=(),
           learn: bool = True, **options):
    """(log, constants, record) of one float closed loop of the physical mode."""
    scenario = Scenario.load(arm, duration=duration, **options)
    controller = RecordingController(scenario.dyn, scenario.options.period,
                                     scenario.options.poles, resume_at=resume_at, learn=learn)
    result = scenario.run(controller, lost_steps=lost_steps)
    dyn = scenario.dyn
    constants = estimator_constants(dyn.n, dyn.m, np.diag(dyn.fictitious_damping),
                                    scenario.options.period)
    return controller.log, constants, result


def replay(program, log, inputs=None, learn: bool = True):
    """Run ``program`` over a recorded log; ``inputs(call)`` converts a call's raw values
    (default: as recorded). Returns the program's state after every call, as
    (theta, covariance, applied, costs, using, words)."""
    state = program.initial_state()
    out = []
    for call in log:
        if call.kind in ("gap", "spike"):      # the spike gate: a gap for the estimator
            program.gap(state)
        elif call.kind == "reseed":
            program.reseed(state)
        else:
            residual, phi = (call.residual, call.phi) if inputs is None else inputs(call)
            (program.start if call.kind == "start" else program.update)(state, residual, phi,
                                                                        learn)
        out.append((program.theta(state), program.covariance(state),
                    program.theta_applied(state), program.costs(state), state.using_estimate,
                    state.flat()))
    return out


#: the recorded runs: the paper case with two gaps and a resume, a 2 kg payload, and 12-bit
#: encoders (whose quantum puts 1,300 N m into the raw residual: a plan measured with ideal
#: sensors alone saturates the inputs there)
RUNS = {"paper case, gaps and a resume": dict(lost_steps=(100, 101, 250), resume_at=(400,)),
        "payload 2 kg": dict(payload=2.0),
        "12-bit encoders": dict(sensors=SensorModel(2 * math.pi / 2**12))}
DURATION = 3.0
#: the three-link arm (n = 3, m = 2: 8 parameters, 5 rows): a 2 kg payload and a gap
THREE_LINK = "three-link-two-flexible"
THREE_LINK_RUNS = {"three-link, payload 2 kg, a gap": dict(payload=2.0, lost_steps=(150, 151))}
THREE_LINK_DURATION = 2.0


@dataclass
class Replays:
    """Every recorded run replayed on both backends, with the plan measured on the float."""

    logs: dict
    constants: object
    floats: dict
    fixed: dict
    plan: dict
    fixed_inputs: dict
    saturations: dict


def replays(arm: str = "paper-two-link") -> Replays:
    """Every run of ``arm`` (RUNS, or THREE_LINK_RUNS) recorded and replayed on both
    backends, the plan measured on their float replays (once per session and arm)."""
    return _replays(arm)


@functools.cache
def _replays(arm: str) -> Replays:
    from reference.fixed.backend import FixedBackend, FloatBackend
    from reference.fixed.physical.estimator import (
        SITE_RAW_PHI,
        SITE_RAW_RESIDUAL,
        EstimatorProgram,
        compact_regressor,
        plan_entries,
        regressor_entries,
    )
    from reference.fixed.qformat import QFormat

    logs, floats, peaks = {}, {}, {}
    constants = None
    runs, duration = (THREE_LINK_RUNS, THREE_LINK_DURATION) if arm == THREE_LINK \
        else (RUNS, DURATION)
    for label, options in runs.items():
        log, constants, result = record(arm, duration=duration, **options)
        assert result.error is None, f"{label}: {result.error}"
        backend = FloatBackend()
        floats[label] = replay(EstimatorProgram(backend, constants), log)
        logs[label] = log
        for site, value in backend.peaks.items():
            peaks[site] = max(peaks.get(site, 0.0), value)
    plan = plan_entries(peaks, constants)
    fracs = {name: entry.frac_bits for name, entry in plan.items()}
    entries = regressor_entries(constants.n, constants.m)

    def to_fixed(call):
        residual = [QFormat(fracs[SITE_RAW_RESIDUAL]).to_fixed(float(v)) for v in call.residual]
        phi = [QFormat(fracs[SITE_RAW_PHI[e.group]]).to_fixed(float(v)) for e, v in
               zip(entries, compact_regressor(constants.n, constants.m, call.phi), strict=True)]
        return residual, phi

    fixed, inputs, saturations = {}, {}, {}
    for label, log in logs.items():
        backend = FixedBackend(fracs)
        fixed[label] = replay(EstimatorProgram(backend, constants), log, to_fixed)
        inputs[label] = [(call.kind, *(to_fixed(call) if call.residual is not None else ()))
                         for call in log]
        saturations[label] = backend.sat.as_dict()
    return Replays(logs, constants, floats, fixed, fracs, inputs, saturations)
