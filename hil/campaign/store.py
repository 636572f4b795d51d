"""The results store: ``DIR/results.jsonl``, one flushed JSON line per finished case, read back
as the latest record per case id (a line cut off by a kill is skipped and counted)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..values import jsonable

RESULTS_FILE, SUMMARY_FILE, CAMPAIGN_FILE, PLOT_FILE = (
    "results.jsonl", "summary.json", "campaign.json", "summary.png")
#: what a record's ``status`` can be
STATUSES = ("ok", "diverged", "error")


class ResultStore:
    """``DIR/results.jsonl``: one JSON object per finished case, appended and flushed."""

    def __init__(self, path: Path):
        self.path = path
        self.unreadable = 0

    def load(self) -> dict[str, dict]:
        """The latest record per case id (a line cut off by a kill is skipped and counted)."""
        records: dict[str, dict] = {}
        self.unreadable = 0
        if not self.path.is_file():
            return records
        with self.path.open() as handle:
            for line in handle:
                if not line.strip():
                    continue
                try:
                    record = json.loads(line)
                    records[record["id"]] = record
                except (json.JSONDecodeError, KeyError, TypeError):
                    self.unreadable += 1
        return records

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
