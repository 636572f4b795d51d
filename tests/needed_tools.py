"""The one rule for a system tool a test needs and cannot find: under CI (``CI`` set, as
``.ci/run`` sets it) the test fails, elsewhere it is skipped, both with a message naming the
tool and the Debian package that ``tools/install-system-packages`` installs.

Use ``@pytest.mark.needs("gcc", ...)`` (tests/conftest.py applies it before the test runs),
or call ``program(name)`` / ``missing(tool)`` inside a test or fixture.  Python packages are
never skipped: they are dependencies in pyproject.toml and are imported as usual.
"""

from __future__ import annotations

import os
import shutil
from typing import NoReturn

import pytest

#: each tool a test may need -> the Debian package(s) it comes in
#: (tests/test_needed_tools.py checks that tools/install-system-packages installs each one)
PACKAGES = {
    "gcc": "gcc",
    "gcc -m32": "gcc-multilib",
    "arm-none-eabi-gcc": "gcc-arm-none-eabi",
    "qemu-system-arm": "qemu-system-arm",
    "riscv64-unknown-elf-gcc": "gcc-riscv64-unknown-elf",
    "qemu-system-riscv32": "qemu-system-misc",
    "chromium": "chromium",
    "clang with libFuzzer": "clang libclang-rt-14-dev",
}


def message(tool: str) -> str:
    return (f"{tool} is missing: install the Debian package {PACKAGES[tool]} "
            "(tools/install-system-packages installs it)")


def under_ci() -> bool:
    return bool(os.environ.get("CI"))


def missing(tool: str) -> NoReturn:
    """A failure under CI, a skip elsewhere; ``tool`` is a key of PACKAGES."""
    if under_ci():
        pytest.fail(message(tool), pytrace=False)
    pytest.skip(message(tool))


def program(name: str) -> str:
    """The path of the program ``name`` (a key of PACKAGES), or ``missing(name)``."""
    path = shutil.which(name)
    if path is None:
        missing(name)
    return path
