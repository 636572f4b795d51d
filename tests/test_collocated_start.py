"""Each case starts at rest in the equilibrium its own law holds at p^d(0): for the rigid-IK
collocated law the joints at the rigid inverse kinematics with the link sagging under gravity
(the end-point below the path), for the others the end-point on the path. The old start (every
case on the path) stays an option."""

from __future__ import annotations

import numpy as np
import pytest

from reference.cases import Options, Scenario
from reference.loop import initial_state
from reference.metrics import paper_metrics


@pytest.fixture(scope="module")
def scenario():
    return Scenario.load()


def test_the_collocated_start_is_its_own_equilibrium(scenario):
    dyn, start = scenario.dyn, scenario.path.start
    controller = scenario.make_controller("collocated")
    assert scenario.start_for(controller) == "rigid-ik"
    x0, holding = initial_state(dyn, start, "up", "rigid-ik")
    q_desired = controller.desired_joints(start)          # the law's own set point at p^d(0)
    assert np.allclose(x0[: dyn.n], q_desired, atol=1e-12)
    # at rest: the fictitious joint's static row (2.1), Ks delta + c_delta = 0
    stiffness = np.diag(dyn.fictitious_stiffness)
    assert np.allclose(stiffness * x0[dyn.n:] + dyn.gravity_torque(x0)[dyn.n:], 0, atol=1e-9)
    assert x0[dyn.n] < 0                                  # the link sags under gravity
    assert dyn.endpoint(x0)[1] < start[1] - 0.01          # so the end-point is below the path
    assert np.allclose(holding, dyn.gravity_torque(x0)[: dyn.n])
    for case in ("collocated-static", "composite", "adaptive"):
        assert scenario.start_for(scenario.make_controller(case)) == "endpoint"
    old = Scenario(scenario.arm, Options(start="endpoint"))
    assert old.start_for(old.make_controller("collocated")) == "endpoint"


def test_the_collocated_case_from_its_equilibrium_matches_the_reproduction(scenario):
    """An independent float reproduction of Section 5 with this start gives 15.6 / 28.3 % of
    the radius (issue 11); the paper reads about 15 / 29."""
    run = scenario.run("collocated").arrays()
    metrics = paper_metrics(run["t"], run["p"], run["pd"], run["eps"], 0.2)
    assert metrics["max_ex_percent"] == pytest.approx(15.6, abs=0.1)
    assert metrics["max_ey_percent"] == pytest.approx(28.3, abs=0.1)
    assert run["p"][0][1] < -0.01                         # the run starts below the path


def test_a_start_that_is_not_a_choice_is_an_error():
    with pytest.raises(ValueError, match="start: 'floating' is not one of own, endpoint"):
        Options(start="floating")
