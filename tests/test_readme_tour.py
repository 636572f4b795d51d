"""The README's tour: its ```sh blocks run as written, in order, from a scratch copy of the
repository root (every other ``flexarm ...`` it mentions: tests/test_readme_commands.py).

The first block (set up + ``flexarm demo``; the test command) is what ``.ci/run`` itself runs,
and ``tests/test_demo.py`` runs the demo.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from readme_text import sh_blocks

REPO = Path(__file__).resolve().parents[1]
BLOCK_TIMEOUT_S = 900

def tour_blocks() -> list[str]:
    return sh_blocks()[1:]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """The repository root as a user has it (its files linked in), with no `out/` yet."""
    root = tmp_path_factory.mktemp("tour")
    for entry in REPO.iterdir():
        if entry.name not in ("out", ".git", ".venv") and not entry.name.startswith("."):
            (root / entry.name).symlink_to(entry)
    return root


@pytest.fixture(scope="module")
def environment() -> dict[str, str]:
    """``flexarm`` and ``python`` of this interpreter's environment first on PATH."""
    bin_dir = Path(sys.executable).parent
    assert (bin_dir / "flexarm").exists(), f"no flexarm console script beside {sys.executable}"
    return dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")


def test_the_readme_has_a_tour_of_every_stage():
    run = [line for block in tour_blocks() for line in block.splitlines()]
    for needed in ("--arm my-arm.toml", "flexarm generate", "flexarm build", "flexarm verify",
                   "flexarm hil", "cantools decode", "flexarm compare", "flexarm replay"):
        assert any(needed in line for line in run), f"the tour does not show {needed}"


@pytest.mark.parametrize("index", range(len(tour_blocks())))
def test_readme_block_runs_as_written(index, scratch, environment):
    block = tour_blocks()[index]
    done = subprocess.run(["bash", "-e", "-o", "pipefail", "-c", block], cwd=scratch,
                          env=environment, capture_output=True, text=True,
                          timeout=BLOCK_TIMEOUT_S)
    assert done.returncode == 0, (f"README block {index + 1} failed (status {done.returncode}):"
                                  f"\n{block}\n--- stdout\n{done.stdout[-3000:]}\n--- stderr\n"
                                  f"{done.stderr[-3000:]}")
