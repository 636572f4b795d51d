"""What a campaign worker keeps across cases (hil.campaign.reuse): the desired path's samples
and the composite law's path model. The oracle is the closed loop run without them
(``Scenario.run`` of the reference, fresh controller, the same perturbed plant): every record
field of a case must be the same to the bit, on the first case (tables filled) and on later
ones (tables read), on plants that differ."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hil import campaign as campaigns
from hil.campaign import reuse
from reference.cases import Scenario
from reference.dynamics import ArmDynamics


def campaign(samples: int = 3, duration: float = 0.6):
    return campaigns.parse_campaign({
        "name": "reuse", "seed": 11, "samples": samples, "kinds": ["float"],
        "float": {"controllers": ["composite", "adaptive"]},
        "options": {"duration": duration},
        "sweep": {"payload": {"distribution": "uniform", "min": 0.0, "max": 3.0},
                  "stiffness_scale": {"distribution": "uniform", "min": 0.6, "max": 1.4},
                  "noise_std": {"distribution": "choice", "values": [0.0, 1e-5]}}},
        "reuse.toml")


def afresh(case):
    """The case's closed loop on the reference's own path and path model."""
    scenario = campaigns.case_scenario(case)
    scenario.plant_dyn = ArmDynamics(campaigns.plant_arm(case.arm, case.params))
    controller = scenario.make_controller(case.variant["controller"])
    record = scenario.run(controller)
    return campaigns.closed_loop_fields(record, case.arm.path.radius, case.metrics), controller


@pytest.fixture
def empty_tables(monkeypatch):
    monkeypatch.setattr(reuse, "PATH_TABLES", {})
    monkeypatch.setattr(reuse, "PATH_MODELS", {})


def test_reused_path_and_path_model_give_the_fresh_loops_records(empty_tables):
    cases = campaign().cases()
    assert len({c.sample for c in cases}) == 3 and len({c.params["payload"] for c in cases}) == 3
    for case in cases:                 # the first composite case fills, the others read
        got = campaigns.run_float_case(case, None)
        want, controller = afresh(case)
        assert {k: got[k] for k in want} == want, case.id
        assert got["torque_clamps"] == controller.actuator.clamps
    assert len(reuse.PATH_MODELS) == 1
    (table,) = reuse.PATH_MODELS.values()
    steps = int(round(0.6 / 0.005)) + 1
    assert len(table) == steps         # one model a step, shared by the three samples


def test_the_path_model_is_looked_up_by_its_exact_inputs(empty_tables):
    """Another start (a different x_prev) or setpoint is computed, never taken from the table."""
    case = next(c for c in campaign(samples=1).cases() if c.variant["controller"] == "composite")
    scenario = campaigns.case_scenario(case)
    first = scenario.make_controller("composite")
    reuse.shared_path_model(first)
    start = scenario.path(0.0)
    first.path_model.start(start)
    a = first.path_model.next(scenario.path(0.005), np.zeros(2))
    second = scenario.make_controller("composite")
    reuse.shared_path_model(second)
    second.path_model.start(start)
    b = second.path_model.next(scenario.path(0.005), np.zeros(2))
    assert b is a                      # the same inputs: the stored model
    c = second.path_model.next(scenario.path(0.010), np.full(2, 1e-6))
    fresh = scenario.make_controller("composite").path_model
    fresh.start(start)
    fresh.next(scenario.path(0.005), np.zeros(2))
    d = fresh.next(scenario.path(0.010), np.full(2, 1e-6))
    assert c is not a and np.array_equal(c.A, d.A) and np.array_equal(c.c, d.c)


def test_a_tabled_path_returns_copies_and_passes_arrays_through(empty_tables):
    path = Scenario.load("paper-two-link", duration=1.0).path
    tabled = reuse.tabled_path(path)
    row = tabled(0.5)
    row[:] = 0.0                       # a caller writing into its row changes no one else's
    assert np.array_equal(tabled(0.5), path(0.5))
    times = np.array([0.0, 0.25])
    assert np.array_equal(tabled(times), path(times)) and tabled.start.tolist() == \
        path.start.tolist()
    assert reuse.tabled_path(replace(path, duration=2.0)).table is not tabled.table
