"""The scaling planner's measured peaks kept in a folder, so that processes share them.

``reference.fixed.plan`` keeps what it measured in its own process and hands it to a
``PeaksStore`` when one is set; this module is that store on disk, in the folder the
environment variable ``FLEXARM_PLAN_CACHE`` names (read at each use, so setting it later
counts; unset: nothing is kept beyond the process). The test suite sets it to a folder of its
session, so that the commands it starts share the measurements.

A file is named by the planner's key together with a fingerprint of the source of
``reference/`` (the program that was measured), written whole under a temporary name and
renamed; a file that cannot be read, or that names another key, is measured afresh.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path

from reference.fixed import plan

#: environment variable naming the folder where measured peaks are kept across processes
PLAN_CACHE_ENV = "FLEXARM_PLAN_CACHE"


@functools.cache
def source_fingerprint() -> str:
    """SHA-256 over every Python file of ``reference/`` (path and bytes): the measured program,
    its plant and its scenarios; read once per process (the program measured is the one
    imported)."""
    root = Path(plan.__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


class FolderPeaksStore:
    """``reference.fixed.plan.PeaksStore`` in the folder ``FLEXARM_PLAN_CACHE`` names."""

    @staticmethod
    def folder() -> Path | None:
        name = os.environ.get(PLAN_CACHE_ENV)
        return Path(name) if name else None

    @staticmethod
    def file_key(key: str) -> str:
        """The planner's key with the source it was measured by."""
        return hashlib.sha256(f"{key}\0{source_fingerprint()}".encode()).hexdigest()

    def load(self, key: str) -> dict[str, float] | None:
        folder = self.folder()
        if folder is None:
            return None
        stored = self.file_key(key)
        try:
            data = json.loads((folder / f"peaks-{stored}.json").read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(data, dict) or data.get("key") != stored:
            return None
        return {name: float(value) for name, value in data["peaks"].items()}

    def save(self, key: str, peaks: dict[str, float]) -> None:
        folder = self.folder()
        if folder is None:
            return
        stored = self.file_key(key)
        folder.mkdir(parents=True, exist_ok=True)
        partial = folder / f".peaks-{stored}.{os.getpid()}"
        partial.write_text(json.dumps({"key": stored, "peaks": peaks}))
        os.replace(partial, folder / f"peaks-{stored}.json")   # whole or not at all


def install() -> None:
    """Every measurement of this process kept in (and looked up in) the folder, when named."""
    plan.peaks_store = FolderPeaksStore()
