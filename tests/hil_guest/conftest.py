"""Fixtures of the HIL tests that run inside the bus (the UML guest here); see tests/test_hil.py.

These tests need a SocketCAN ``vcan0``; ``tests/test_hil.py`` runs this folder with pytest
where the bus is (natively, or inside one User-Mode Linux guest boot) and sets
``FLEXARM_HIL_GUEST=1``, ``FLEXARM_HIL_FIRMWARE`` (a built host firmware folder) and, where
the host has arm-none-eabi-gcc, ``FLEXARM_HIL_M4_FIRMWARE`` (the Cortex-M4 one).  Without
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
M4_FIRMWARE_ENV = "FLEXARM_HIL_M4_FIRMWARE"

if os.environ.get(GUEST_ENV) != "1":
    collect_ignore_glob = ["test_*.py"]


@pytest.fixture(scope="session")
def firmware_folder() -> Path:
    return Path(os.environ[FIRMWARE_ENV])


@pytest.fixture(scope="session")
def m4_folder(tmp_path_factory) -> Path:
    """The Cortex-M4 firmware folder (golden plan): the one tests/test_hil.py built on the host,
    else built here."""
    if os.environ.get(M4_FIRMWARE_ENV):
        return Path(os.environ[M4_FIRMWARE_ENV])
    from pil_firmware import build_cortex_m4

    return build_cortex_m4(tmp_path_factory.mktemp("m4") / "fw")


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
