"""`flexarm sweep`: the fixed-point adaptive controller at 32, 24 and 16 bits against float.

16 bits diverges within a quarter of a second (about 0.1 s of compute), so it is included: the
sweep must record it as where the controller breaks, not fail.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json

import pytest

from hil import compare as comparing
from hil.cli import sweep
from hil.cli.main import UserError, main
from hil.results import load_run
from reference.loop import DivergenceError


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(["sweep", "--bits", "24", "32", "16", "--out", str(out)])
    summary = json.loads((out / "sweep.json").read_text())
    return status, out, summary, printed.getvalue()


@pytest.fixture
def entries(swept):
    return {e["bits"]: e for e in swept[2]["word_lengths"]}


@pytest.mark.runs_readme_command("sweep --bits")
def test_one_entry_per_word_length_longest_first(swept):
    status, out, summary, _ = swept
    assert status == 0                        # a diverging word length is a result
    assert [e["bits"] for e in summary["word_lengths"]] == [32, 24, 16]
    assert summary["arm"] == "paper-two-link" and summary["radius"] == 0.2
    assert summary["float"]["samples"] == 1201 and summary["float"]["diverged_at"] is None
    assert (out / "sweep.png").stat().st_size > 10_000
    for bits in (32, 24, 16):
        assert (out / f"plan-{bits}.json").is_file()
        assert load_run(out / f"fixed-{bits}.npz")["t"].size == \
            summary["word_lengths"][[32, 24, 16].index(bits)]["samples"]


def test_32_bits_follows_float_without_saturating(entries):
    e = entries[32]
    assert e["deviation_max_mm"] < 0.01
    assert e["saturations_total"] == 0 and e["saturations"] == {} and e["saturations_top"] == []
    assert e["status"] == "ok" and e["broken"] is None and e["samples"] == 1201
    assert e["max_ex_percent"] < 2.5 and e["max_ey_percent"] < 2.5


def test_deviation_grows_as_the_word_shrinks(entries):
    assert entries[24]["deviation_max_mm"] > 10 * entries[32]["deviation_max_mm"]
    assert entries[24]["deviation_max_mm"] < 1.0 and entries[24]["broken"] is None
    assert entries[24]["deviation_rms_mm"] <= entries[24]["deviation_max_mm"]


def test_16_bits_is_reported_as_where_it_breaks(swept, entries):
    summary = swept[2]
    e = entries[16]
    assert e["status"] == "diverged" and 0 < e["diverged_at"] < 6.0
    assert e["samples"] < 1201 and "diverged at t = " in e["broken"]
    assert e["saturations_total"] > 0 and len(e["saturations_top"]) == 3
    top = [s["count"] for s in e["saturations_top"]]
    assert top == sorted(top, reverse=True) and top[0] == max(e["saturations"].values())
    assert summary["breaks_at"] == 16 and summary["shortest_sound"] == 24


def test_deviation_is_what_compare_finds(swept, entries):
    out = swept[1]
    a, b = comparing.load_pair(out / "float.npz", out / "fixed-24.npz")
    comparison = comparing.compare_runs(a, b, 0.2)
    assert comparison.endpoint_max_mm == entries[24]["deviation_max_mm"]
    assert comparison.samples == 1201 and not comparison.truncated


def test_printed_table_marks_the_break(swept, entries):
    printed = swept[3]
    rows = [line.split() for line in printed.splitlines()]
    table = [row for row in rows if row and row[0] in ("float", "32", "24", "16")]
    assert [row[0] for row in table] == ["float", "32", "24", "16"]
    for row in table[1:]:
        entry = entries[int(row[0])]
        assert float(row[1]) == pytest.approx(entry["deviation_max_mm"], rel=1e-3)
        assert int(row[6]) == entry["saturations_total"]
    marked = [line for line in printed.splitlines() if "<- breaks here" in line]
    assert len(marked) == 1 and marked[0].split()[0] == "16"
    site = entries[16]["saturations_top"][0]
    assert f"{site['site']} {site['count']}" in marked[0]
    assert "breaks at 16 bits: diverged at t = " in printed
    assert "24 bits is the shortest word that holds" in printed


@pytest.mark.parametrize("argv, message", [
    (["--bits", "40"], "--bits"),
    (["--bits", "32", "--headroom", "0.5"], "--headroom"),
    (["--bits", "32", "--break-mm", "0"], "--break-mm"),
])
def test_bad_options_are_user_errors_before_any_run(tmp_path, argv, message):
    with pytest.raises(UserError, match=message):
        sweep.run(parse([*argv, "--out", str(tmp_path / "never")]))
    assert not (tmp_path / "never").exists()


def test_break_reasons_each_on_its_own():
    divergence = DivergenceError(0.245, "torque |tau| (N m)", 2e6)
    assert sweep.break_reasons(None, 0.5, 12, 1201, 1.0, 0.01) == []
    assert sweep.break_reasons(None, 1.5, 0, 1201, 1.0, 0.01) == ["deviation > 1 mm"]
    assert sweep.break_reasons(None, float("nan"), 0, 1201, 1.0, 0.01) == ["deviation > 1 mm"]
    assert sweep.break_reasons(None, 0.5, 13, 1201, 1.0, 0.01) == [
        "saturates heavily (13 in 1201 steps)"]
    assert sweep.break_reasons(divergence, 0.5, 0, 50, 1.0, 0.01) == [
        "diverged at t = 0.245 s (torque |tau| (N m))"]


def test_the_break_is_the_first_broken_word_going_down():
    def entry(bits, broken):
        return {"bits": bits, "broken": "x" if broken else None}
    # 12 bits happening to hold below a broken 16 does not move the break
    entries = [entry(12, False), entry(32, False), entry(16, True), entry(20, False)]
    assert sweep.find_break(entries) == (16, 20)
    assert sweep.find_break([entry(32, False), entry(24, False)]) == (None, 24)
    assert sweep.find_break([entry(32, True), entry(24, True)]) == (32, None)
