"""Sensor spikes and the shipped law (issue 12: "spikes and stuck sensors stay bounded"; a
saturated loop is never healthy): the law's input gate (a sample off the straight line of the
two last ones by more than ``SPIKE_ACCELERATION`` T^2 is a lost step, at most
``SPIKE_HOLD_MAX`` running) and the estimator's spike gate, in the float law, the integer
program and its C, and the firmware model's closed loop under faults-small's spike fault.

The bounds are the requirement's, not the program's output: the end-point error of a fault run
within ``hil.report``'s FAULT_RUN_BOUND_PERCENT of the radius (20 mm: the demo's health line)
and no saturation at all (before the input gate the three seeds below saturated 43-82 times,
faults-small's own spike case 39 times: ``bracket``, ``phys.feedback_acc`` and ``tau_fast`` on
a deflection spike, ``torque.limit`` on a joint spike).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from reference.cases import Scenario
from reference.controllers.physical.estimator import SPIKE_ACCELERATION, SPIKE_HOLD_MAX

ROOT = Path(__file__).resolve().parents[1]
PHYSICAL_PLAN = ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json"
#: faults-small's spike fault: a sensor frame off by 10 mrad at 1 % of the frames
SPIKE = {"kind": "spike", "rate": 0.01, "amplitude": 0.01}
SPIKE_WORD = round(0.01 * 2**32 / (2 * math.pi))       # 10 mrad as a binary angle


@pytest.fixture(scope="module")
def physical_plan():
    from reference.fixed.plan import ScalingPlan

    return ScalingPlan.load(PHYSICAL_PLAN)


@pytest.mark.parametrize("seed", [0, 1, 4])
def test_spikes_keep_the_firmware_model_near_the_path(physical_plan, seed):
    """The firmware model (the shipped law's integer program, word for word the firmware)
    on the nominal plant with faults-small's spikes: the arm stays in its bounds, within 20 mm
    of the path, and nothing saturates."""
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
    assert model.program.b.sat.total() == 0, model.program.b.sat.as_dict()


@pytest.mark.parametrize("name", ["spike", "stuck"])
def test_faults_small_spike_and_stuck_cases_do_not_saturate(physical_plan, name):
    """faults-small's own spike and stuck cases (the campaign's sample: its plant, the fault
    drawn as ``run_fault_case`` draws it) on the firmware model offline with the golden
    physical plan: in bounds, within 20 mm, no saturation (before the input gate: 39 and 3 on
    the campaign's plan, 1.33 and 2.92 mm)."""
    import zlib

    from hil import campaign as campaigns
    from hil.bus_campaign import FaultPlant, _case_with_duration
    from hil.faults import FaultModel, Injector, parse_fault, run_offline
    from hil.report import FAULT_RUN_BOUND_PERCENT
    from hil.session import WireFormat
    from reference.dynamics import ArmDynamics

    camp = campaigns.load_campaign(ROOT / "campaigns" / "faults-small.toml")
    case = _case_with_duration(next(c for c in camp.cases()
                                    if c.kind == "faults" and c.variant["fault"] == name))
    spec = parse_fault(case.config["fault"], name)
    spec = spec.with_seed(int(np.random.default_rng(
        [spec.seed, case.params["sensor_seed"], zlib.crc32(spec.name.encode())]
    ).integers(2**31)))
    scenario = campaigns.case_scenario(case)
    scenario.plant_dyn = ArmDynamics(campaigns.plant_arm(case.arm, case.params))
    fracs = physical_plan.fracs()
    wire = WireFormat.of_sizes(2, 1, fracs["endpoint"], fracs["torque"])
    model = FaultModel.with_controller(wire.protocol, scenario, physical_plan,
                                       case.config["recover_after"])
    source = FaultPlant(scenario, wire)
    injector = Injector(spec, wire.protocol, source.steps, model)
    run_offline(source, wire.protocol, injector, model)
    record = source.record
    error_mm = 1000 * np.hypot(*(np.asarray(record.pd)[:, :2] - np.asarray(record.p)[:, :2]).T)
    assert injector.counts[{"spike": "spiked", "stuck": "stuck"}[name]] >= 1
    assert source.divergence is None and len(record.t) == source.steps
    assert error_mm.max() < 10 * FAULT_RUN_BOUND_PERCENT * scenario.arm.path.radius
    assert model.program.b.sat.total() == 0, model.program.b.sat.as_dict()


def test_the_float_law_holds_its_torque_on_a_spike_and_bridges_it():
    """PhysicalAdaptiveController's input gate: a 10 mrad spike on a deflection is a lost
    step (the torque of the step before, the next step bridges it, ``outliers`` counts it); a
    jump that stays is held SPIKE_HOLD_MAX samples, then the law resumes from it (seeded
    histories) and holds nothing more."""
    from reference.controllers.physical.controller import PhysicalAdaptiveController
    from reference.plant import Measurement

    scenario = Scenario.load()
    law = PhysicalAdaptiveController(scenario.dyn, 0.005)
    q0, delta0 = np.array([0.3, 1.2]), np.array([0.001])
    pd = np.array([0.5, 0.3])

    def meas(k, jump=0.0):
        x = np.concatenate([q0 + 1e-4 * k, delta0 + jump])
        return Measurement(q=x[:2], delta=x[2:], p=scenario.dyn.endpoint(x)[:2])

    law.reset(meas(0), pd, np.zeros(2))
    torques = [law.step(meas(k), pd) for k in range(1, 6)]
    held = law.step(meas(6, 0.01), pd)
    assert law.outliers == 1 and np.array_equal(held, torques[-1])
    law.step(meas(7), pd)                        # back on the line: bridged, not held
    assert law.outliers == 1 and law.gap == 0
    outputs = [law.step(meas(k, 0.03), pd) for k in range(8, 8 + SPIKE_HOLD_MAX)]
    assert law.outliers == 1 + SPIKE_HOLD_MAX and law.gap == SPIKE_HOLD_MAX
    assert all(np.array_equal(torque, outputs[0]) for torque in outputs)
    for k in range(8 + SPIKE_HOLD_MAX, 16):
        law.step(meas(k, 0.03), pd)
        assert law.gap == 0 and law.outliers == 1 + SPIKE_HOLD_MAX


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
    a joint angle and on the deflection, then a 30 mrad jump of joint 2 that stays (held
    SPIKE_HOLD_MAX steps, then the law resumes from it) and a 10 mrad jump of the deflection
    that stays (held once, then bridged): the model's gates fire on each, so the C's are
    compared on the steps they decide."""
    from codegen.generate import generate
    from codegen.targets import TARGETS
    from codegen.verify import recorded_inputs, verify_folder
    from reference.fixed.backend import FixedBackend
    from reference.fixed.physical.controller import LearningProgramController
    from reference.fixed.physical.law import PhysicalProgram

    scenario = Scenario.load(duration=0.6, payload=1.0)
    controller = LearningProgramController(scenario, FixedBackend(physical_plan.fracs()))
    scenario.run(controller)
    q, delta, p, control = recorded_inputs([controller.io])
    q, delta = [list(v) for v in q], [list(v) for v in delta]
    for step, angles, index, sign in ((30, q, 1, 1), (61, delta, 0, -1), (90, q, 0, -1)):
        angles[step][index] = int(angles[step][index]) + sign * SPIKE_WORD
    for start, angles, index, size in ((100, q, 1, 3), (110, delta, 0, 1)):
        for k in range(start, len(angles)):
            angles[k][index] = int(angles[k][index]) + size * SPIKE_WORD
    angles = [[int(v) & 0xFFFFFFFF for v in list(q[k]) + list(delta[k])] for k in range(len(q))]
    fired = [k for k in range(2, len(q))
             if controller.program.spiked(angles[k], angles[k - 1], angles[k - 2])]
    assert len(fired) == 9 + 2 + 2, fired    # three windows per spike, two per jump
    # the law's gate on these inputs (the model replayed): held, and resumed after the holds
    program = PhysicalProgram(FixedBackend(physical_plan.fracs()), controller.constants)
    state, held, resumed = program.initial_state(), [], []
    for k in range(len(q)):
        primed = state.primed
        before = list(state.torque_1)
        torque = program.step(state, q[k], delta[k], p[k], k)
        if primed and state.last_step != k:
            held.append(k)
            assert torque == before
        resumed += [k] if state.seeded and k else []
    assert held == [30, 61, 90, 100, 100 + 1, 110] and resumed == [100 + SPIKE_HOLD_MAX]
    folder = tmp_path / "fw"
    intermediate = generate("paper-two-link", target, folder, physical_plan,
                            adaptation="physical")
    hold_max = re.search(r"#define SPIKE_HOLD_MAX \(?(\d+)u\)?",
                         (folder / "core" / "ctrl.c").read_text())
    assert hold_max and int(hold_max.group(1)) == SPIKE_HOLD_MAX
    result = verify_folder(folder, intermediate, TARGETS[target], controller.constants,
                           physical_plan.fracs(), q, delta, p, control)
    assert result.ok, result.line()
    assert result.compared == len(control)
