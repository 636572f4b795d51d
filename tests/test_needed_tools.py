"""A missing system tool fails the test under CI and skips it elsewhere, naming the tool and its
Debian package, through the one helper (tests/needed_tools.py) that every skip goes through."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import needed_tools
import pytest

TESTS = Path(__file__).resolve().parent
INSTALLER = TESTS.parent / "tools" / "install-system-packages"


def test_every_package_named_is_one_the_installer_installs():
    listed = subprocess.run(["bash", str(INSTALLER), "--list"], capture_output=True, text=True,
                            check=True).stdout.split()
    for tool, packages in needed_tools.PACKAGES.items():
        assert set(packages.split()) <= set(listed), f"{tool}: {packages} not in {listed}"


def test_a_missing_tool_fails_under_ci_and_skips_elsewhere(monkeypatch):
    expected = ("arm-none-eabi-gcc is missing: install the Debian package gcc-arm-none-eabi "
                "(tools/install-system-packages installs it)")
    monkeypatch.setenv("CI", "1")
    with pytest.raises(pytest.fail.Exception) as failed:
        needed_tools.missing("arm-none-eabi-gcc")
    assert str(failed.value) == expected
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception) as skipped:
        needed_tools.missing("arm-none-eabi-gcc")
    assert str(skipped.value) == expected


def test_a_program_not_on_the_path_is_missing(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    monkeypatch.setenv("CI", "1")
    with pytest.raises(pytest.fail.Exception, match="gcc is missing: .* package gcc "):
        needed_tools.program("gcc")


@pytest.mark.needs("gcc")
def test_the_needs_marker_finds_a_present_program():
    assert needed_tools.program("gcc").endswith("/gcc")


def test_no_test_skips_except_through_the_helper():
    pattern = re.compile(r"pytest\.skip\(|\.skipif\(|importorskip\(|mark\.skip\b|xfail")
    found = [f"{path.relative_to(TESTS)}:{number}: {line.strip()}"
             for path in sorted(TESTS.rglob("*.py")) if path.name != "needed_tools.py"
             and path != Path(__file__).resolve()
             for number, line in enumerate(path.read_text().splitlines(), 1)
             if pattern.search(line)]
    assert not found, "skips that bypass tests/needed_tools.py:\n" + "\n".join(found)
