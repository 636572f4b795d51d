"""A missing system tool fails the test under CI and skips it elsewhere, naming the tool and its
Debian package, through the one helper (tests/needed_tools.py) that every skip goes through."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import needed_tools
import pytest

from codegen.system_packages import PACKAGES, all_packages, read_table, target_tools
from codegen.targets import TARGETS

TESTS = Path(__file__).resolve().parent
INSTALLER = TESTS.parent / "tools" / "install-system-packages"


def test_the_installer_reads_the_one_table_as_python_does():
    """tools/install-system-packages parses codegen/system_packages.tsv with bash alone; its
    list is the Python reader's, package for package, in order (one table, no drift)."""
    listed = subprocess.run(["bash", str(INSTALLER), "--list"], capture_output=True, text=True,
                            check=True).stdout.split()
    assert listed == all_packages()
    for tool, packages in needed_tools.PACKAGES.items():
        assert set(packages.split()) <= set(listed), f"{tool}: {packages} not in {listed}"


def test_every_tool_a_target_needs_is_in_the_table():
    """The tools derived from codegen.targets each have a row (no message falls back to the
    tool's own name), and an emulator's package is the table's."""
    for name, target in TARGETS.items():
        for tool in target_tools(target):
            assert tool in PACKAGES, f"{name}: {tool} has no row in the table"
        if target.machine is not None:
            assert target.machine.package == PACKAGES[target.machine.qemu]
    assert TARGETS["riscv32"].machine.package == "qemu-system-misc"
    assert target_tools(TARGETS["i386"]) == ("gcc", "make", "gcc -m32")


def test_a_bad_table_line_is_an_error_naming_it(tmp_path):
    table = tmp_path / "t.tsv"
    table.write_text("# comment\ngcc\tgcc\thost\nmake only two\tmake\n")
    with pytest.raises(ValueError, match=r"t\.tsv:3: expected tool, packages, needed by"):
        read_table(table)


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
