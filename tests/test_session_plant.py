"""The HIL plant side's measurement (hil/session/sources.py) is ``Plant.measure`` to the bit:
the end point on Python floats equals ``ArmDynamics.endpoint`` (numpy) on random states of
both arms, and a closed loop's every sensor sample equals the reference plant's."""

from __future__ import annotations

import numpy as np
import pytest

from hil.session.sources import ClosedLoopPlant, endpoint_floats
from hil.session.wire import WireFormat
from reference.cases import Scenario

ARMS = ["paper-two-link", "three-link-two-flexible"]


@pytest.mark.parametrize("arm", ARMS)
def test_endpoint_floats_are_numpys_bits(arm):
    dyn = Scenario.load(arm).plant_dyn
    rng = np.random.default_rng(17)
    for scale in (1e-3, 0.5, 3.0, 40.0):
        for x in rng.normal(0.0, scale, (2000, dyn.size)):
            assert endpoint_floats(dyn, x.tolist()) == dyn.endpoint(x).tolist(), x


@pytest.mark.parametrize("arm", ARMS)
def test_closed_loop_measurements_are_the_plants(arm):
    scenario = Scenario.load(arm)
    n, m = scenario.plant_dyn.n, scenario.plant_dyn.size - scenario.plant_dyn.n
    wire = WireFormat.of_sizes(n, m, 28, 20)
    source = ClosedLoopPlant(scenario, wire, 60)
    for i in range(60):
        source.inputs(i)
        reference = source.plant.measure()
        for ours, theirs in zip((source.meas.q, source.meas.delta, source.meas.p),
                                (reference.q, reference.delta, reference.p), strict=True):
            assert ours.tobytes() == theirs.tobytes(), i
        source.apply(i, [wire.torque.to_fixed(0.05 * (i % 7 - 3))] * n)
