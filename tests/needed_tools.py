"""The one rule for a system tool a test needs and cannot find: under CI (``CI`` set, as
``.ci/run`` sets it) the test fails, elsewhere it is skipped, both with a message naming the
tool and the Debian package that ``tools/install-system-packages`` installs (both from the one
table, ``codegen/system_packages.tsv``).

Use ``@pytest.mark.needs("gcc", ...)`` (tests/conftest.py applies it before the test runs),
or call ``program(name)`` / ``missing(tool)`` inside a test or fixture.  Python packages are
never skipped: they are dependencies in pyproject.toml and are imported as usual.
"""

from __future__ import annotations

import os
import shutil
from typing import NoReturn

import pytest

from codegen.system_packages import PACKAGES


def message(tool: str) -> str:
    """``tool`` is a key of PACKAGES (the one table, codegen/system_packages.tsv)."""
    packages = PACKAGES[tool]
    noun = "packages" if " " in packages else "package"
    return (f"{tool} is missing: install the Debian {noun} {packages} "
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
