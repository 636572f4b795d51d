"""Fixtures of the HIL tests that run inside the bus (the UML guest here); see tests/test_hil.py.

These tests need a SocketCAN ``vcan0``; ``tests/test_hil.py`` runs this folder with pytest
where the bus is (natively, or inside one User-Mode Linux guest boot) and sets
``FLEXARM_HIL_GUEST=1`` and ``FLEXARM_HIL_FIRMWARE`` (a built host firmware folder).  Without
``FLEXARM_HIL_GUEST=1`` the folder is not collected, so a plain ``pytest`` skips nothing here:
the outer test is what runs it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

GUEST_ENV = "FLEXARM_HIL_GUEST"
FIRMWARE_ENV = "FLEXARM_HIL_FIRMWARE"

if os.environ.get(GUEST_ENV) != "1":
    collect_ignore_glob = ["test_*.py"]


@pytest.fixture(scope="session")
def firmware_folder() -> Path:
    return Path(os.environ[FIRMWARE_ENV])


@pytest.fixture(scope="session")
def plan(firmware_folder):
    from reference.fixed.plan import ScalingPlan

    return ScalingPlan.load(firmware_folder / "plan.json")


@pytest.fixture(scope="session")
def scenario():
    from reference.cases import Scenario

    return Scenario.load()


@pytest.fixture(scope="session")
def wire(firmware_folder):
    from hil.session import WireFormat

    return WireFormat.of_firmware(firmware_folder)


@pytest.fixture(scope="session")
def reference(scenario, plan) -> dict[str, np.ndarray]:
    """The in-process fixed-point closed loop, 1,201 steps: its record and integer I/O."""
    from hil.session import fixed_point_reference

    record, io = fixed_point_reference(scenario, plan)
    return {**record.arrays(), **io.arrays()}
