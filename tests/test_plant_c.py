"""The compiled plant (hil/plant_c) against the Python plant, to the bit.

The oracle is ``reference.plant.python_period`` (the Python integration every record and
paper figure comes from) on the same floats: the compiled stepper must give the very same
float64 bit patterns of x and x_dot after every period, on the paper arm (three bodies, the
Python plant's written-out path) and on the three-link arm with two flexible links (five
bodies, the loops), and the sensors must read the same.  Where Python raises (math.cos of an
infinity) the compiled stepper raises the same; without a compiler the Python plant runs.
"""

from __future__ import annotations

import copy
import math
import os
import pickle
import random
import subprocess
import sys

import numpy as np
import pytest

from hil import plant_c
from hil.session.sources import ClosedLoopPlant
from hil.session.wire import WireFormat
from reference.cases import Scenario
from reference.loop import initial_state
from reference.plant import Plant, SensorModel, python_period
from reference.trajectory import PROFILES

ARMS = ("paper-two-link", "three-link-two-flexible")
PERIODS = 300


def words(a: np.ndarray) -> list[int]:
    """The float64 bit patterns (0.0 and -0.0 differ, every NaN payload counts)."""
    return np.asarray(a, dtype=np.float64).view(np.int64).tolist()


@pytest.fixture(scope="module", params=ARMS)
def arm_plants(request):
    scenario = Scenario.load(request.param)
    o = scenario.options
    x0, holding = initial_state(scenario.plant_dyn, scenario.path(0.0), scenario.arm.path.elbow)
    stepper = plant_c.stepper_for(scenario.plant_dyn, o.step, 5)
    assert stepper is not None, plant_c.unavailable_reason()
    return scenario, x0, holding, stepper


@pytest.mark.needs("gcc")
def test_closed_loop_state_and_sensors_are_the_python_plants(arm_plants):
    scenario, x0, holding, stepper = arm_plants
    o, dyn = scenario.options, scenario.plant_dyn
    sensors = SensorModel(angle_quantum=2 * math.pi / 2**14, noise_std=1e-4, seed=3)
    python = Plant(dyn, x0, o.period, o.step, sensors)
    python.stepper = None  # the Python integration even where a CLI run installed the C one
    compiled = Plant(dyn, x0, o.period, o.step, sensors, stepper=stepper)
    assert compiled.stepper is stepper
    rng = np.random.default_rng(11)
    gain = 40.0 if dyn.n == 2 else 4.0   # torques that move the arm without throwing it
    for i in range(PERIODS):
        meas_py, meas_c = python.measure(), compiled.measure()
        for part in ("q", "delta", "p"):
            assert words(getattr(meas_py, part)) == words(getattr(meas_c, part)), (i, part)
        # a PD pull back to the start plus noise and a step every 50 periods: varied torques
        tau = holding - gain * (meas_py.q - x0[:dyn.n]) + rng.normal(0.0, gain / 4, dyn.n) \
            + (gain / 2 if (i // 50) % 2 else -gain / 2)
        python.advance(tau)
        compiled.advance(tau)
        assert words(python.x) == words(compiled.x), i
        assert words(python.x_dot) == words(compiled.x_dot), i
    assert np.all(np.isfinite(python.x)) and np.ptp(python.x[0]) == 0.0
    assert not np.allclose(python.x, x0, atol=1e-3)  # the arm did move


@pytest.mark.needs("gcc")
def test_random_states_one_period_each_are_the_python_plants(arm_plants):
    scenario, _, _, stepper = arm_plants
    dyn = scenario.plant_dyn
    rng = random.Random(5)
    for _ in range(300):
        x = np.array([rng.uniform(-4.0, 4.0) for _ in range(dyn.size)])
        v = np.array([rng.uniform(-20.0, 20.0) for _ in range(dyn.size)])
        tau = np.array([rng.uniform(-500.0, 500.0) for _ in range(dyn.n)])
        if rng.random() < 0.2:                   # signed zeros, as at rest
            x[rng.randrange(dyn.size)] = rng.choice([0.0, -0.0])
            v[rng.randrange(dyn.size)] = rng.choice([0.0, -0.0])
        want = python_period(dyn, x, v, tau, stepper.step, stepper.substeps)
        got = stepper(x, v, tau)
        assert [words(a) for a in got] == [words(a) for a in want], (x, v, tau)


@pytest.mark.needs("gcc")
def test_where_python_raises_the_compiled_plant_raises_the_same(arm_plants):
    scenario, x0, holding, stepper = arm_plants
    x = np.array(x0)
    x[0] = math.inf
    v = np.zeros_like(x)
    with pytest.raises(ValueError, match="math domain error"):
        python_period(scenario.plant_dyn, x, v, holding, stepper.step, stepper.substeps)
    with pytest.raises(ValueError, match="math domain error"):
        stepper(x, v, holding)
    with pytest.raises(IndexError):              # a torque short of the arm's joints
        stepper(np.array(x0), v, holding[:1])


@pytest.mark.needs("gcc")
def test_copied_and_pickled_plants_step_alike(arm_plants):
    scenario, x0, holding, stepper = arm_plants
    o = scenario.options
    plant = Plant(scenario.plant_dyn, x0, o.period, o.step, stepper=stepper)
    plant.advance(holding)
    for other in (copy.deepcopy(plant), pickle.loads(pickle.dumps(plant))):
        assert other.stepper is not None
        other.advance(holding + 1.0)
        plant_copy = copy.deepcopy(plant)
        plant_copy.stepper = None                # the Python integration, same start
        plant_copy.advance(holding + 1.0)
        assert words(other.x) == words(plant_copy.x)
        assert words(other.x_dot) == words(plant_copy.x_dot)


def test_without_a_compiler_the_python_plant_runs_and_says_so(tmp_path):
    script = ("from hil import plant_c\n"
              "from reference.cases import Scenario\n"
              "from reference.plant import Plant\n"
              "plant_c.install()\n"
              "s = Scenario.load()\n"
              "p = Plant(s.plant_dyn, [0.5, -0.9, 0.0])\n"
              "p.advance([0.0, 0.0])\n"
              "print(p.stepper is None, plant_c.unavailable_reason())\n")
    env = {**os.environ, "CC": "no-such-cc", "XDG_CACHE_HOME": str(tmp_path)}
    env.pop(plant_c.BACKEND_ENV, None)
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("True no C compiler (no-such-cc is not installed")
    notes = [line for line in done.stderr.splitlines() if line.startswith("[plant]")]
    assert notes == ["[plant] the Python plant runs (same results, slower): no C compiler "
                     "(no-such-cc is not installed; package gcc)"]


@pytest.mark.parametrize("profile", PROFILES)
def test_hil_plant_set_points_are_the_per_step_calls(profile):
    """The HIL plant side computes p_d of every step in one call; the oracle is one call of
    ``scenario.path`` per step at the times ``reference.loop`` uses (i T and i T + T)."""
    for arm in ARMS:
        scenario = Scenario.load(arm, profile=profile)
        wire = WireFormat.of_sizes(scenario.arm.n, scenario.arm.m, 20, 16)
        source = ClosedLoopPlant(scenario, wire)
        period = scenario.options.period
        for i in range(source.steps):
            source.inputs(i)
            assert words(source.pd_now) == words(scenario.path(i * period)), (arm, i)
            want = [wire.endpoint.to_fixed(float(v)) for v in scenario.path(i * period + period)]
            assert source.inputs(i).p == want, (arm, i)
