"""Writing and reading run results: ``<case>.npz`` arrays and ``summary.json``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

#: the arrays every run file holds (``theta`` too for the adaptive case)
RUN_KEYS = ("t", "p", "pd", "eps", "q", "tau")


def save_run(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write one run as an uncompressed .npz; keys as ``Record.arrays``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


def load_run(path: str | Path) -> dict[str, np.ndarray]:
    """Read a run file, checking that it has the keys of a run; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such run file")
    try:
        with np.load(path) as data:
            run = {key: data[key] for key in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a run file (.npz): {exc}") from exc
    missing = [key for key in RUN_KEYS if key not in run]
    if missing:
        raise ValueError(f"{path}: not a run file: missing arrays {', '.join(missing)}")
    return run


def write_json(path: Path, data: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=False, default=_jsonable) + "\n")
    return path


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
