"""A machine without some system tool: the demo skips exactly the stages that need it, names
the tool and its package, records them as skipped, and the report never shows them as passed.
The package names are those of tools/install-system-packages (the one apt list)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from hil.cli.demo import Stage, StageFailed, Stages
from hil.report import load_results, verdict_blocks
from hil.requirements import TARGET_TOOLS, missing

ROOT = Path(__file__).resolve().parents[1]


class Bar:
    def update(self):
        pass


def apt_list() -> list[str]:
    done = subprocess.run([str(ROOT / "tools" / "install-system-packages"), "--list"],
                          capture_output=True, text=True, check=True)
    return done.stdout.split()


def test_the_apt_list_has_what_a_python3_only_debian_lacks():
    listed = set(apt_list())
    # Debian's python3 cannot make a venv without python3-venv; gcc only recommends libc6-dev
    # (a fresh Debian 12 with python3 alone has neither: seen in a debootstrap chroot)
    assert {"python3-venv", "libc6-dev", "gcc", "make"} <= listed


def path_without(tmp_path: Path, left_out: str) -> str:
    """A PATH holding links to this machine's tools, except ``left_out``."""
    folder = tmp_path / "bin"
    folder.mkdir()
    for tool in ("gcc", "make", "as", "ld", "arm-none-eabi-gcc", "qemu-system-arm", "valgrind"):
        found = shutil.which(tool)
        if found and tool != left_out:
            (folder / tool).symlink_to(found)
    return str(folder)


@pytest.mark.needs("arm-none-eabi-gcc")                 # the tool this test hides from PATH
def test_a_tool_missing_from_path_is_named_with_its_package(tmp_path):
    path = path_without(tmp_path, "arm-none-eabi-gcc")
    gaps = missing(TARGET_TOOLS["cortex-m4"], path)
    assert [(g.tool, g.package) for g in gaps] == [("arm-none-eabi-gcc", "gcc-arm-none-eabi")]
    assert str(gaps[0]) == "arm-none-eabi-gcc is not installed (package gcc-arm-none-eabi)"
    assert missing(TARGET_TOOLS["host"], path) == []


def test_the_skipped_stages_are_named_recorded_and_never_passed(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", path_without(tmp_path, "arm-none-eabi-gcc"))
    ran = []

    def job(name):
        def run():
            ran.append(name)
            return f"{name} done", str(tmp_path)
        return run

    def failing():
        raise StageFailed("it broke", "somewhere.json")

    stages = Stages(tmp_path)
    for stage in (Stage("scaling plan", "scaling-plan", job("plan")),
                  Stage("firmware cortex-m4", "bit-exactness-per-target", job("m4"),
                        TARGET_TOOLS["cortex-m4"], ("scaling plan",)),
                  Stage("uses m4", "instructions-per-step", job("uses"), (),
                        ("firmware cortex-m4",)),
                  Stage("breaks", "saturations", failing)):
        stages.run(stage, Bar())
    printed = capsys.readouterr().out
    assert ran == ["plan"]                                  # never ran a stage it could not
    assert ("[demo] stage 'firmware cortex-m4' skipped: arm-none-eabi-gcc is not installed "
            "(package gcc-arm-none-eabi)") in printed
    assert "[demo] stage 'uses m4' skipped: needs stage 'firmware cortex-m4', which skipped" \
        in printed
    assert "[demo] stage 'breaks' failed: it broke (see somewhere.json)" in printed
    assert stages.counts() == {"passed": 1, "failed": 1, "skipped": 2}
    recorded = json.loads((tmp_path / "stages.json").read_text())["stages"]
    assert [r["status"] for r in recorded] == ["passed", "skipped", "skipped", "failed"]
    assert recorded[1]["missing"] == [{"tool": "arm-none-eabi-gcc",
                                       "package": "gcc-arm-none-eabi"}]
    verdict = verdict_blocks(load_results(tmp_path))
    assert verdict[1].text.startswith("**FAILED**: 1 stages passed, 1 failed, 2 skipped")
    rows = {row[0]: row[1] for row in verdict[2].rows}
    assert rows["stage: firmware cortex-m4"].text == "skipped"
    assert rows["stage: firmware cortex-m4"].tone == "warn"
    assert rows["stage: breaks"].tone == "bad"


def test_install_script_runs_no_apt_when_everything_is_installed(tmp_path):
    """With a dpkg-query that reports every package installed, the script needs neither root
    nor apt-get (an apt-get on PATH that would fail proves it is not called)."""
    folder = tmp_path / "bin"
    folder.mkdir()
    (folder / "dpkg-query").write_text("#!/bin/sh\nprintf 'ii '\n")
    (folder / "apt-get").write_text("#!/bin/sh\necho apt-get was called >&2\nexit 3\n")
    for tool in folder.iterdir():
        tool.chmod(0o755)
    env = {"PATH": f"{folder}:/usr/bin:/bin", "HOME": os.environ.get("HOME", "/")}
    done = subprocess.run([str(ROOT / "tools" / "install-system-packages")], env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "already installed" in done.stderr and "apt-get was called" not in done.stderr


def test_install_script_names_every_package_when_it_cannot_install(tmp_path):
    """No package installed and no apt-get: exit 1 with the whole list, never a silent pass."""
    folder = tmp_path / "bin"
    folder.mkdir()
    (folder / "dpkg-query").write_text("#!/bin/sh\nexit 1\n")
    (folder / "dpkg-query").chmod(0o755)
    for tool in ("bash", "grep", "id", "env"):
        (folder / tool).symlink_to(shutil.which(tool))
    done = subprocess.run(["bash", str(ROOT / "tools" / "install-system-packages")],
                          env={"PATH": str(folder)}, capture_output=True, text=True)
    assert done.returncode == 1
    assert all(package in done.stderr for package in apt_list()), done.stderr
