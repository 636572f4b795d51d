"""Issue 12's per-sample checks of the shipped mode against the composite law, on records
written by hand (the expected verdicts follow from the requirement, not from a run)."""

from __future__ import annotations

from hil.law_comparison import FIXED, format_table, pair_samples, verdict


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


def test_the_fixed_kind_of_the_shipped_law_is_paired_with_the_composite_law():
    rows = records(("composite", 0, 3.0, 6.0, 7.0), ("composite", 1, 0.0, 2.0, 2.0))
    rows["fixed-0000-abc"] = {"sample": 0, "status": "ok", "params": {"payload": 3.0},
                              "adaptation": "physical",
                              "metrics": {"max_ex_percent": 1.0, "max_ey_percent": 1.5}}
    rows["fixed-0001-abd"] = {"sample": 1, "status": "diverged", "params": {"payload": 0.0},
                              "adaptation": "physical", "metrics": {}}
    pairs = pair_samples(rows, FIXED)
    assert [(p.sample, p.adaptive, p.composite) for p in pairs] == [
        (0, (1.0, 1.5), (6.0, 7.0)), (1, None, (2.0, 2.0))]
    assert verdict(pairs)["adaptive_diverged"] == 1 and not verdict(pairs)["passed"]
    assert format_table(pairs, side=FIXED).startswith("shipped adaptive mode (fixed point)")
    assert pair_samples(rows) == []                       # no float adaptive case here
    for record in rows.values():                          # the paper's law: not paired
        record["adaptation"] = "paper"
    assert pair_samples(rows, FIXED) == []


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


def test_campaign_command_prints_the_table_and_writes_its_verdict(tmp_path, capsys):
    """A float campaign with both laws: with 3 kg at the tip over the first second the
    composite law is off by several % (its model lacks the payload) while the shipped mode has
    the payload from its static fit at rest, so issue 12's checks hold."""
    import argparse
    import json

    from hil.cli import campaign as campaign_cli

    path = tmp_path / "laws.toml"
    path.write_text('name = "laws"\nseed = 3\nsamples = 1\nkinds = ["float"]\n'
                    '[options]\nduration = 1.0\n[float]\ncontrollers = ["adaptive", "composite"]\n'
                    '[sweep]\npayload = 3.0\n')
    parser = argparse.ArgumentParser()
    campaign_cli.add_arguments(parser)
    status = campaign_cli.run(parser.parse_args(["--config", str(path), "--out",
                                                 str(tmp_path / "o"), "--workers", "1",
                                                 "--no-plots"]))
    printed = capsys.readouterr().out
    assert "shipped adaptive mode (float) against the computed composite law" in printed
    assert "issue 12 checks: pass" in printed and status == 0
    verdict_file = json.loads((tmp_path / "o" / "law-comparison.json").read_text())
    assert verdict_file["passed"] and verdict_file["samples"] == 1
    ((adaptive_ex, _), (composite_ex, _)) = (verdict_file["pairs"][0]["adaptive"],
                                             verdict_file["pairs"][0]["composite"])
    assert adaptive_ex < composite_ex


def test_a_saturated_fixed_run_fails_however_close_its_figures():
    """A saturated integer loop is not healthy (the developers' guide): the fixed side of a
    sample that beats the composite law by far still fails the checks when it saturated."""
    rows = records(("composite", 0, 3.0, 6.0, 7.0), ("composite", 1, 3.0, 6.0, 7.0))
    for sample, saturations in ((0, 0), (1, 11)):
        rows[f"fixed-{sample:04d}-abc"] = {
            "sample": sample, "status": "ok", "params": {"payload": 3.0},
            "adaptation": "physical", "saturations": saturations,
            "metrics": {"max_ex_percent": 1.0, "max_ey_percent": 1.5}}
    pairs = pair_samples(rows, FIXED)
    v = verdict(pairs)
    assert v["worse_than_composite_by_more_than_margin"] == []    # the figures alone: pass
    assert v["saturated"] == [1] and v["saturations"] == 11 and not v["passed"]
    table = format_table(pairs, side=FIXED)
    assert "SATURATED 11" in table and "unhealthy: 1 of 2 samples saturated" in table
    assert table.endswith("issue 12 checks: FAIL")
    rows["fixed-0001-abc"]["saturations"] = 0                     # the same run, unsaturated
    assert verdict(pair_samples(rows, FIXED))["passed"]
