"""Every command in the README is exercised: its ```sh blocks run as written, in order, from a
scratch copy of the repository root; every other ``flexarm ...`` it mentions is one of those
commands (the same subcommand and options) or names the test that runs it.

The first block (set up + ``flexarm demo``; the test command) is what ``.ci/run`` itself runs,
and ``tests/test_demo.py`` runs the demo.
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from readme_text import flexarm_mentions, sh_blocks

REPO = Path(__file__).resolve().parents[1]
BLOCK_TIMEOUT_S = 900

#: README commands that no block runs as written (too long for every CI run, or shown with
#: placeholders), and the test that runs the same subcommand with those options
ELSEWHERE = {
    "fuzz": "tests/test_fuzz.py",
    "bench": "tests/test_bench_cli.py",
    "sweep": "tests/test_sweep.py",
    "demo": "tests/test_demo.py",
    "vcan run": "tests/test_hil.py",
    "hil --mode --out --steps": "tests/hil_guest/test_on_bus.py",  # wall clock: may diverge
    "hil --node": "tests/test_pil.py",
    "hil --firmware --node --out": "tests/test_pil.py",
    "hil --bitrate --channel --firmware --interface --node --out": "tests/test_pil.py",
    "hil --bench --out --target": "tests/test_pil.py",
    "campaign --config --out --target": "tests/test_pil.py",
}


def tour_blocks() -> list[str]:
    return sh_blocks()[1:]


def options(words: list[str]) -> set[str]:
    return {w.split("=")[0] for w in words if w.startswith("--") and w != "--"}


def verb(words: list[str]) -> str:
    return " ".join(words[:2]) if words[0] == "vcan" else words[0]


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


def test_every_other_readme_command_is_run_by_a_block_or_a_named_test():
    run = [shlex.split(line.split("#")[0].strip()[len("flexarm "):])
           for block in tour_blocks() for line in block.splitlines()
           if line.strip().startswith("flexarm ")]
    uncovered = []
    for words in flexarm_mentions():
        if any(verb(r) == verb(words) and options(words) <= options(r) for r in run):
            continue
        key = next((k for k in (f"{verb(words)} {' '.join(sorted(options(words)))}".strip(),
                                verb(words)) if k in ELSEWHERE), None)
        if key is None:
            uncovered.append(" ".join(words))
            continue
        source = (REPO / ELSEWHERE[key]).read_text()
        missing = [o for o in options(words) | {verb(words).split()[-1]} if f'"{o}"' not in
                   source]
        if missing:
            uncovered.append(f"{' '.join(words)} ({ELSEWHERE[key]} never passes {missing})")
    assert not uncovered, "README commands no test runs:\n" + "\n".join(uncovered)
