"""The bus kinds' fixed-point reference loop, run once per sample and kept by the worker.

``hil.bus_campaign.fixed_point_words`` keeps a sample's loop for the sample's other cases (it
depends on the plant, sensors, options and plan, not on the fault). The oracle is the loop run
afresh for each case, as before the cache: the kept words must be those words, a case of
another plant must get its own, and nobody may write into the kept ones.
"""

from __future__ import annotations

import numpy as np
import pytest

from hil import bus_campaign
from hil.campaign import Case, case_scenario, run_against_plant
from hil.firmware_program import reference_controller
from reference.arm import load_arm

OPTIONS = {"duration": 0.1}


def make_case(sample: int, fault: str, payload: float) -> Case:
    return Case(f"faults-{fault}-{sample:04d}", "faults", sample, {"fault": fault},
                {"payload": payload, "angle_quantum": 0.0, "noise_std": 0.0},
                load_arm("paper-two-link"), dict(OPTIONS), (), {})


def afresh(case: Case, plan) -> np.ndarray:
    controller = reference_controller(case_scenario(case), plan)
    run_against_plant(case, controller)
    return controller.io.arrays()["torque"]


def test_a_samples_cases_share_one_loop_and_another_plant_gets_its_own(golden_plan):
    bus_campaign._REFERENCE_WORDS.clear()
    drop, spike = make_case(0, "drop", 1.0), make_case(0, "spike", 1.0)
    heavier = make_case(1, "drop", 2.0)
    first = bus_campaign.fixed_point_words(drop, golden_plan)
    assert np.array_equal(first, afresh(drop, golden_plan))
    assert bus_campaign.fixed_point_words(spike, golden_plan) is first      # kept, not re-run
    other = bus_campaign.fixed_point_words(heavier, golden_plan)
    assert np.array_equal(other, afresh(heavier, golden_plan))
    assert not np.array_equal(other, first)            # the payload changes the torques
    with pytest.raises(ValueError):
        first[0, 0] = 0                                  # read-only: no case spoils the next


def test_the_worker_keeps_only_the_last_loops(golden_plan):
    bus_campaign._REFERENCE_WORDS.clear()
    for sample in range(bus_campaign.REFERENCE_CACHE + 2):
        bus_campaign.fixed_point_words(make_case(sample, "drop", 0.1 * sample), golden_plan)
    assert len(bus_campaign._REFERENCE_WORDS) == bus_campaign.REFERENCE_CACHE
