"""The README's tour: its ```sh blocks run as written, in order, from a scratch copy of the
repository root, each in a fresh login shell with a clean environment (no PATH or variable
added by the test; ``set -e -o pipefail``, so a failing command anywhere in a pipeline fails
the block). Every other ``flexarm ...`` it mentions: tests/test_readme_commands.py.

The first block (set up + ``flexarm demo``; the test command) is what ``.ci/run`` itself runs,
and ``tests/test_demo.py`` runs the demo.  The tour starts where that command leaves a user:
the venv made, and ``out/demo`` holding the demo's run (a copy of the ``demo_run`` fixture's
folder, tests/conftest.py), which the fault-injection block resumes instead of running the
demo's campaign a second time.  Only the blocks that read ``out/demo`` wait for the demo's
run: they run on the worker that made it (tests/conftest.py), in a scratch root of their own
holding its copy; every other block runs, in order, in one scratch root, beside the demo.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from readme_text import sh_blocks

REPO = Path(__file__).resolve().parents[1]
BLOCK_TIMEOUT_S = 900


def tour_blocks() -> list[str]:
    return sh_blocks()[1:]


#: where the first command's demo writes: a block that names it reads the demo's run
DEMO_OUT = "out/demo"


def tour_indices(reads_demo: bool) -> list[int]:
    """The indices of the tour blocks that read (or do not read) the demo's output."""
    return [index for index, block in enumerate(tour_blocks())
            if (DEMO_OUT in block) == reads_demo]


def the_venv() -> Path:
    """The virtual environment the README's first command made (``.venv`` of the checkout, or
    the one running these tests)."""
    if (REPO / ".venv" / "bin" / "flexarm").exists():
        return REPO / ".venv"
    prefix = Path(sys.prefix)
    assert (prefix / "bin" / "flexarm").exists(), (
        f"no .venv in {REPO} and no flexarm console script in {prefix}: run the README's first "
        f"command")
    return prefix


def scratch_root(tmp_path_factory) -> Path:
    """The repository root as a user has it after the first command (its files linked in, the
    ``.venv`` that command made), nothing in `out/`."""
    root = tmp_path_factory.mktemp("tour")
    for entry in REPO.iterdir():
        if entry.name not in ("out", ".git", ".venv") and not entry.name.startswith("."):
            (root / entry.name).symlink_to(entry)
    (root / ".venv").symlink_to(the_venv())
    return root


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """The scratch root of the blocks that do not read the demo's run."""
    return scratch_root(tmp_path_factory)


@pytest.fixture(scope="module")
def demo_scratch(tmp_path_factory, demo_run) -> Path:
    """A scratch root with ``out/demo`` that the first command's ``flexarm demo --out
    out/demo`` wrote (a copy, so that the shared run stays as the demo left it)."""
    root = scratch_root(tmp_path_factory)
    shutil.copytree(demo_run[2], root / "out" / "demo", symlinks=True)
    return root


#: what a fresh login shell inherits: HOME (the guest cache lives under it), who the user is,
#: a UTF-8 locale; no PATH (the login shell's profile sets the system one), nothing flexarm
LOGIN_VARIABLES = ("HOME", "USER", "LOGNAME")


@pytest.fixture(scope="module")
def environment() -> dict[str, str]:
    """A clean environment, as a new terminal has it: nothing that this test run or its
    virtual environment added (no PATH, no VIRTUAL_ENV, no FLEXARM_* variable)."""
    env = {key: os.environ[key] for key in LOGIN_VARIABLES if key in os.environ}
    env.setdefault("HOME", str(Path.home()))
    env["LANG"] = "C.UTF-8"
    return env


def run_login_shell(block: str, cwd: Path, env: dict[str, str], timeout: float):
    """``block`` in a fresh login bash (profile-set PATH), stopping at the first failing command,
    a failing command inside a pipeline included (``set -e -o pipefail``)."""
    return subprocess.run(["/bin/bash", "--login", "-e", "-o", "pipefail", "-c", block],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_readme_has_a_tour_of_every_stage():
    run = [line for block in tour_blocks() for line in block.splitlines()]
    for needed in ("--arm my-arm.toml", "flexarm generate", "flexarm build", "flexarm verify",
                   "flexarm hil", "cantools decode", "flexarm compare", "flexarm replay"):
        assert any(needed in line for line in run), f"the tour does not show {needed}"


def run_block(index: int, root: Path, environment: dict[str, str]) -> None:
    block = tour_blocks()[index]
    done = run_login_shell(block, root, environment, BLOCK_TIMEOUT_S)
    assert done.returncode == 0, (f"README block {index + 1} failed (status {done.returncode}):"
                                  f"\n{block}\n--- stdout\n{done.stdout[-3000:]}\n--- stderr\n"
                                  f"{done.stderr[-3000:]}")


def test_every_tour_block_is_run():
    assert sorted(tour_indices(True) + tour_indices(False)) == list(range(len(tour_blocks())))
    assert tour_indices(True), f"no tour block reads {DEMO_OUT} (the demo's run)"


@pytest.mark.parametrize("index", tour_indices(reads_demo=False))
def test_readme_block_runs_as_written(index, scratch, environment):
    run_block(index, scratch, environment)


@pytest.mark.parametrize("index", tour_indices(reads_demo=True))
def test_readme_block_on_the_demo_s_run_runs_as_written(index, demo_scratch, environment):
    run_block(index, demo_scratch, environment)


def test_the_login_shell_adds_nothing_and_fails_inside_a_pipeline(scratch, environment):
    """The harness itself: the venv is not on PATH, a missing command fails the block even
    before ``| tail``, and the README's way of calling the venv works."""
    done = run_login_shell('echo "PATH=$PATH"; command -v flexarm || echo no-flexarm',
                           scratch, environment, 60)
    assert done.returncode == 0 and "no-flexarm" in done.stdout, done.stdout
    assert ".venv" not in done.stdout and str(Path(sys.executable).parent) not in done.stdout
    failed = run_login_shell("no-such-command-here | tail -n 1\necho reached", scratch,
                             environment, 60)
    assert failed.returncode != 0 and "reached" not in failed.stdout
    works = run_login_shell(".venv/bin/flexarm --help | head -n 1", scratch, environment, 60)
    assert works.returncode == 0 and "usage: flexarm" in works.stdout, works.stderr
