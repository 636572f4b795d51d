"""Sensor spikes and the shipped law (issue 12: "spikes and stuck sensors stay bounded"): the
estimator's spike gate (``SPIKE_ACCELERATION``) in the float law, the integer program and its
C, and the firmware model's closed loop under faults-small's spike fault.

The bounds are the requirement's and the measured behaviour before the regression, not the
program's output: the end-point error of a fault run within ``hil.report``'s
FAULT_RUN_BOUND_PERCENT of the radius (20 mm: the demo's health line), and at most
``SATURATIONS_PER_SPIKE`` saturation events per injected spike (the law of 2026-12-17 07:06,
before the feedback offset was bounded, measured 6.6-9.1 on the three seeds below; the
regressed law of d44072b 17-66, with 29-148 mm errors).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from reference.cases import Scenario
from reference.controllers.physical.estimator import SPIKE_ACCELERATION

ROOT = Path(__file__).resolve().parents[1]
PHYSICAL_PLAN = ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json"
#: faults-small's spike fault: a sensor frame off by 10 mrad at 1 % of the frames
SPIKE = {"kind": "spike", "rate": 0.01, "amplitude": 0.01}
SATURATIONS_PER_SPIKE = 10
SPIKE_WORD = round(0.01 * 2**32 / (2 * math.pi))       # 10 mrad as a binary angle


@pytest.fixture(scope="module")
def physical_plan():
    from reference.fixed.plan import ScalingPlan

    return ScalingPlan.load(PHYSICAL_PLAN)


@pytest.mark.parametrize("seed", [0, 1, 4])
def test_spikes_keep_the_firmware_model_near_the_path(physical_plan, seed):
    """The firmware model (the shipped law's integer program, word for word the firmware)
    on the nominal plant with faults-small's spikes: the arm stays in its bounds, within 20 mm
    of the path, and the spikes saturate at most SATURATIONS_PER_SPIKE signals each."""
    from hil.bus_campaign import FaultPlant
    from hil.faults import FaultModel, Injector, parse_fault, run_offline
    from hil.report import FAULT_RUN_BOUND_PERCENT
    from hil.session import WireFormat

    scenario = Scenario.load()
    fracs = physical_plan.fracs()
    wire = WireFormat.of_sizes(2, 1, fracs["endpoint"], fracs["torque"])
    model = FaultModel.with_controller(wire.protocol, scenario, physical_plan, 5)
    source = FaultPlant(scenario, wire, 400)
    injector = Injector(parse_fault(dict(SPIKE)).with_seed(seed), wire.protocol, 400, model)
    run_offline(source, wire.protocol, injector, model)
    spikes = injector.counts["spiked"]
    record = source.record
    error_mm = 1000 * np.hypot(*(np.asarray(record.pd)[:, :2] - np.asarray(record.p)[:, :2]).T)
    bound_mm = 10 * FAULT_RUN_BOUND_PERCENT * scenario.arm.path.radius
    assert spikes >= 8 and len(record.t) == 400 and source.divergence is None
    assert error_mm.max() < bound_mm, (error_mm.max(), spikes)
    assert model.program.b.sat.total() <= SATURATIONS_PER_SPIKE * spikes, \
        model.program.b.sat.as_dict()


def test_a_spike_makes_the_float_regression_wait_as_after_a_gap():
    """PhysicalEstimator: a 10 mrad spike on a smooth signal resets the measured run on each
    of the three samples whose second difference it is in (so no central difference with it
    reaches the filters); a smooth sample does not."""
    from reference.controllers.physical.estimator import PhysicalEstimator
    from reference.controllers.physical.model import CorrectedModel

    scenario = Scenario.load()
    estimator = PhysicalEstimator(CorrectedModel(scenario.dyn), 0.005)
    x = np.zeros(3)
    estimator.start(x, np.zeros(2))
    torque = np.zeros(2)
    runs = []
    for k in range(12):
        sample = x + 1e-4 * k + (np.array([0.0, 0.0, 0.01]) if k == 5 else 0.0)
        estimator.update(sample, torque)
        runs.append(estimator.measured_run)
    assert runs[:5] == [3] * 5
    assert runs[5:10] == [1, 1, 1, 2, 3] and runs[10:] == [3, 3]


def test_twelve_bit_encoders_never_trip_the_spike_gate():
    """The gate's bound against the quantum: a 12-bit encoder's second difference is at most
    two quanta per T^2 (123 rad/s^2 at 5 ms), under SPIKE_ACCELERATION; a 10 mrad spike is
    over it (400 rad/s^2)."""
    period = 0.005
    quantum = 2 * math.pi / 2**12
    assert 2 * quantum / period**2 < SPIKE_ACCELERATION < 0.01 / period**2
    rng = np.random.default_rng(7)
    t = np.arange(2000) * period
    angle = 0.4 * np.sin(2.0 * t) + 0.002 * np.sin(40.0 * t) + rng.normal(0, 1e-4, t.size)
    quantised = quantum * np.round(angle / quantum)
    second = np.abs(np.diff(quantised, 2)) / period**2
    assert second.max() < SPIKE_ACCELERATION


@pytest.mark.parametrize("target", ["host", "i386", "cortex-m4"])
def test_the_c_spike_gate_is_bit_exact(tmp_path, physical_plan, target):
    """The shipped law's C against its model, word for word, on inputs with 10 mrad spikes on
    a joint angle and on the deflection (the model's gate fires on each, so the C's is
    compared on the steps it decides)."""
    from codegen.generate import generate
    from codegen.targets import TARGETS
    from codegen.verify import recorded_inputs, verify_folder
    from reference.fixed.backend import FixedBackend
    from reference.fixed.physical.controller import LearningProgramController

    scenario = Scenario.load(duration=0.6, payload=1.0)
    controller = LearningProgramController(scenario, FixedBackend(physical_plan.fracs()))
    scenario.run(controller)
    q, delta, p, control = recorded_inputs([controller.io])
    q, delta = [list(v) for v in q], [list(v) for v in delta]
    for step, angles, index, sign in ((30, q, 1, 1), (61, delta, 0, -1), (90, q, 0, -1)):
        angles[step][index] = int(angles[step][index]) + sign * SPIKE_WORD
    angles = [[int(v) & 0xFFFFFFFF for v in list(q[k]) + list(delta[k])] for k in range(len(q))]
    fired = [k for k in range(2, len(q))
             if controller.program.spiked(angles[k], angles[k - 1], angles[k - 2])]
    assert len(fired) == 9, fired            # three windows around each of the three spikes
    folder = tmp_path / "fw"
    intermediate = generate("paper-two-link", target, folder, physical_plan,
                            adaptation="physical")
    result = verify_folder(folder, intermediate, TARGETS[target], controller.constants,
                           physical_plan.fracs(), q, delta, p, control)
    assert result.ok, result.line()
    assert result.compared == len(control)
