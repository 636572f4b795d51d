"""Writing and reading run results: ``<case>.npz`` arrays and ``summary.json``."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from .values import jsonable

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
        with np.load(path, allow_pickle=False) as data:
            run = {key: data[key] for key in data.files}
    except Exception as exc:  # noqa: BLE001 - whatever numpy or zipfile raise, one line
        raise ValueError(f"{path}: not a run file (.npz): {_unreadable(path, exc)}") from None
    missing = [key for key in RUN_KEYS if key not in run]
    if missing:
        raise ValueError(f"{path}: not a run file: missing arrays {', '.join(missing)}")
    return run


def _unreadable(path: Path, exc: Exception) -> str:
    """Why a run file cannot be read, in our words (numpy's advice to load pickles is never
    passed on: a run file holds plain arrays only)."""
    if path.stat().st_size == 0:
        return "the file is empty"
    with path.open("rb") as file:
        head = file.read(6)
    if not head.startswith((b"PK", b"\x93NUMPY")):
        return "not an .npz archive (it does not start with a zip header)"
    if isinstance(exc, zipfile.BadZipFile | EOFError):
        return "not a complete .npz archive (truncated, or another kind of file)"
    if isinstance(exc, AttributeError | TypeError):
        return "one array (.npy), not an archive of the run's arrays"
    text = str(exc)
    if "pickle" in text:
        return "it holds Python objects (pickled data), which are never loaded; not a run file"
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else 'unreadable'}"


def write_json(path: Path, data: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=False, default=jsonable) + "\n")
    return path
