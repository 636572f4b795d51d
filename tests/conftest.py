"""Markers shared by every test file.

- ``@pytest.mark.needs("gcc", ...)``: the programs the test runs; a missing one fails the test
  under CI and skips it elsewhere, naming its Debian package (tests/needed_tools.py).
"""

from __future__ import annotations

import needed_tools


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "needs(*programs): system programs the test runs (tests/needed_tools.py)")


def pytest_runtest_setup(item):
    for mark in item.iter_markers("needs"):
        for name in mark.args:
            needed_tools.program(name)
