"""Summary columns: the computes a kind's ``Column`` uses (``count_status``, ``reduce_field``,
``sum_field``, ``count_by``, ``positive_count``) and the columns every kind shows first
(``BASE_COLUMNS``)."""

from __future__ import annotations

from collections.abc import Callable

from .kinds import Column


def count_status(status: str) -> Callable[[list[dict]], int]:
    """A column compute: how many records have ``status``."""
    return lambda records: sum(r.get("status") == status for r in records)


def reduce_field(key: str, reduce: Callable[[list], int | float]
                 ) -> Callable[[list[dict]], int | float | None]:
    """A column compute: ``reduce`` of the values of a numeric result field (None where no
    record has it)."""
    def compute(records: list[dict]):
        values = [r[key] for r in records if isinstance(r.get(key), int | float)]
        return reduce(values) if values else None
    return compute


def sum_field(key: str) -> Callable[[list[dict]], int | float | None]:
    """A column compute: the sum of a numeric result field (None where no record has it)."""
    return reduce_field(key, sum)


def count_by(key: str) -> Callable[[list[dict]], dict | None]:
    """A column compute: merged counts of a result field that is a dict of name -> count
    (e.g. the firmware's outcome per fault)."""
    def compute(records: list[dict]):
        merged: dict[str, int] = {}
        for r in records:
            for name, count in (r.get(key) or {}).items():
                merged[name] = merged.get(name, 0) + count
        return dict(sorted(merged.items())) if merged else None
    return compute


def positive_count(key: str) -> Callable[[list[dict]], int | None]:
    """A column compute: how many records have an integer ``key`` above 0 (None where no
    record has one), e.g. the saturated cases."""
    def compute(records: list[dict]):
        values = [r[key] for r in records if isinstance(r.get(key), int)]
        return sum(v > 0 for v in values) if values else None
    return compute


#: the columns of every kind, before the kind's own
BASE_COLUMNS = (
    Column("cases", "cases", lambda records: len(records), width=6),
    Column("ok", "ok", count_status("ok"), width=6),
    Column("diverged", "diverged", count_status("diverged"), width=8),
    Column("error", "error", count_status("error"), width=6),
    Column("saturations", "saturations", sum_field("saturations"), width=11),
    Column("saturated_cases", "sat. cases", positive_count("saturations"), width=10),
)
