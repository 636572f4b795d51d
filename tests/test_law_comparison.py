"""Issue 12's per-sample checks of the shipped mode against the composite law, on records
written by hand (the expected verdicts follow from the requirement, not from a run)."""

from __future__ import annotations

from hil.law_comparison import format_table, pair_samples, verdict


def record(law: str, sample: int, payload: float, ex: float | None, ey: float | None) -> tuple:
    status = "ok" if ex is not None else "diverged"
    metrics = {"max_ex_percent": ex, "max_ey_percent": ey} if ex is not None else {}
    return (f"float-{law}-{sample:04d}-abc", {"sample": sample, "status": status,
                                             "params": {"payload": payload}, "metrics": metrics})


def records(*rows) -> dict:
    return dict(record(*row) for row in rows)


def test_pairs_only_samples_with_both_laws():
    pairs = pair_samples(records(("adaptive", 0, 0.0, 1.0, 1.0), ("composite", 0, 0.0, 2.0, 2.0),
                                 ("adaptive", 1, 0.0, 1.0, 1.0)))
    assert [p.sample for p in pairs] == [0]


def test_better_everywhere_passes():
    v = verdict(pair_samples(records(
        ("adaptive", 0, 3.0, 1.0, 1.2), ("composite", 0, 3.0, 6.0, 7.0),
        ("adaptive", 1, 0.5, 1.9, 1.0), ("composite", 1, 0.5, 1.0, 1.0))))   # 0.9 worse: within 1
    assert v["passed"] and v["worse_than_composite_by_more_than_margin"] == []
    assert v["heavy_samples"] == 1 and v["heavy_median_adaptive_percent"] == 1.2


def test_one_axis_more_than_a_point_worse_fails():
    v = verdict(pair_samples(records(
        ("adaptive", 0, 3.0, 1.0, 1.2), ("composite", 0, 3.0, 6.0, 7.0),
        ("adaptive", 1, 0.5, 1.0, 2.1), ("composite", 1, 0.5, 1.0, 1.0))))
    assert not v["passed"] and v["worse_than_composite_by_more_than_margin"] == [1]


def test_a_diverged_adaptive_run_fails_and_shows():
    pairs = pair_samples(records(("adaptive", 0, 3.0, None, None),
                                 ("composite", 0, 3.0, 6.0, 7.0)))
    v = verdict(pairs)
    assert not v["passed"] and v["adaptive_diverged"] == 1
    assert "DIV" in format_table(pairs) and "issue 12 checks: FAIL" in format_table(pairs)


def test_not_better_in_median_with_heavy_payload_fails():
    v = verdict(pair_samples(records(
        ("adaptive", 0, 2.5, 5.0, 5.0), ("composite", 0, 2.5, 4.5, 4.5))))
    assert not v["passed"] and v["worse_than_composite_by_more_than_margin"] == []
