"""The results store: ``DIR/results.jsonl``, one flushed JSON line per finished case, read back
as the latest record per case id (a line cut off by a kill is skipped and counted).

Guests running a campaign side by side (one User-Mode Linux guest per core, each its own share
of the samples) each append to their own ``DIR/results.guest-K.jsonl`` (two guests appending to
one host file through hostfs would overwrite each other's lines); reading ``results.jsonl``
reads those too, and :meth:`ResultStore.merge_guest_files` moves their lines into it once the
guests have ended."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..values import jsonable

RESULTS_FILE, SUMMARY_FILE, CAMPAIGN_FILE, PLOT_FILE = (
    "results.jsonl", "summary.json", "campaign.json", "summary.png")
#: a guest's own results file while guests run side by side (``guest_results_file``)
GUEST_RESULTS_GLOB = "results.guest-*.jsonl"
#: what a record's ``status`` can be
STATUSES = ("ok", "diverged", "error")


def guest_results_file(index: int) -> str:
    """The results file of guest ``index`` of several running one campaign side by side."""
    return GUEST_RESULTS_GLOB.replace("*", str(index))


class ResultStore:
    """``DIR/results.jsonl``: one JSON object per finished case, appended and flushed."""

    def __init__(self, path: Path):
        self.path = path
        self.unreadable = 0

    def guest_files(self) -> list[Path]:
        """The guests' own results files beside ``results.jsonl`` (none for another file)."""
        if self.path.name != RESULTS_FILE:
            return []
        return sorted(self.path.parent.glob(GUEST_RESULTS_GLOB))

    def load(self) -> dict[str, dict]:
        """The latest record per case id (a line cut off by a kill is skipped and counted),
        the guests' files (newer than what ``results.jsonl`` holds) read after it."""
        records: dict[str, dict] = {}
        self.unreadable = 0
        for path in [self.path, *self.guest_files()]:
            if not path.is_file():
                continue
            with path.open() as handle:
                for line in handle:
                    if not line.strip():
                        continue
                    try:
                        record = json.loads(line)
                        records[record["id"]] = record
                    except (json.JSONDecodeError, KeyError, TypeError):
                        self.unreadable += 1
        return records

    def merge_guest_files(self) -> int:
        """Appends every complete line of the guests' files to ``results.jsonl`` and removes
        them (call once no guest runs); how many lines moved."""
        moved = 0
        for path in self.guest_files():
            lines = [line for line in path.read_text().splitlines(keepends=True)
                     if line.endswith("\n") and line.strip()]
            with self:
                for line in lines:
                    self._handle.write(line)
                self._handle.flush()
                os.fsync(self._handle.fileno())
            moved += len(lines)
            path.unlink()
        return moved

    def __enter__(self) -> ResultStore:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._handle = self.path.open("a")
        if self.path.stat().st_size:
            with self.path.open("rb") as tail:
                tail.seek(-1, os.SEEK_END)
                if tail.read(1) != b"\n":          # a line cut off by a kill: end it
                    self._handle.write("\n")
        return self

    def append(self, record: dict) -> None:
        self._handle.write(json.dumps(record, default=jsonable, allow_nan=False) + "\n")
        self._handle.flush()

    def __exit__(self, *exc) -> None:
        self._handle.close()
