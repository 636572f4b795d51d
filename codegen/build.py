"""The one edge of codegen that runs the compiler: ``make`` in a generated folder."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from reference.errors import RunFailedError

from .intermediate import read_json


class BuildError(RunFailedError):
    """The compiler failed; the message holds the command's output (the first error first)."""


def read_intermediate(folder: Path) -> dict:
    """``folder/intermediate.json``, its version checked (``codegen.intermediate.read_json``)."""
    return read_json(folder)


def build(folder: Path, goals: tuple[str, ...] = ("all",), jobs: int = 2) -> Path:
    """Run make in ``folder``; returns the verification harness's path."""
    folder = Path(folder)
    if not (folder / "Makefile").is_file():
        raise FileNotFoundError(f"{folder}: no Makefile (run flexarm generate first)")
    if shutil.which("make") is None:
        raise BuildError("make is not installed")
    completed = subprocess.run(["make", "-C", str(folder), f"-j{jobs}", *goals],
                               capture_output=True, text=True, check=False)
    if completed.returncode != 0:
        output = (completed.stdout + completed.stderr).strip()
        errors = [line for line in output.splitlines() if ": error:" in line or "Error " in line]
        first = errors[0] if errors else output.splitlines()[-1] if output else "make failed"
        raise BuildError(f"{folder}: build failed: {first}\n{output[-4000:]}")
    suffix = read_intermediate(folder).get("target", {}).get("exe_suffix", "")
    return folder / "build" / f"verify{suffix}"
