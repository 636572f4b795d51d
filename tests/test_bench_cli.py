"""`flexarm bench`: every suite the README names runs and prints its figures (never asserted
against a speed: these machines are noisy)."""

from __future__ import annotations

import json
import re

import pytest

from hil.cli.main import main


def bench(capsys, *args: str) -> str:
    status = main(["bench", *args])
    printed = capsys.readouterr().out
    assert status == 0, printed
    return printed


@pytest.mark.runs_readme_command("bench --suite")
def test_float_suite_times_every_case_with_controller_and_plant_shares(capsys):
    printed = bench(capsys, "--suite", "float")
    for case in ("collocated", "collocated-static", "composite", "adaptive"):
        row = re.search(rf"^{case} +([\d.]+) +(\d+) +(\d+) +(\d+) +([\d.]+)$", printed, re.M)
        assert row, f"no figures for {case}:\n{printed}"
        per_step, controller, plant = (int(row.group(i)) for i in (2, 3, 4))
        assert controller > 0 and plant > 0 and controller + plant <= per_step * 1.05


def test_fixed_suite_prints_steps_per_second_beside_the_float_program(capsys):
    """Both laws' integer programs (the shipped one first), the straight-line step and the
    plain program each beside its float twin, and their torques equal to the qformat-only
    program's on each."""
    # the first second (201 steps) of each closed loop, two rounds (each round makes its
    # programs afresh): every line is printed as on the whole run
    printed = bench(capsys, "--suite", "fixed", "--duration", "1", "--repeat", "2")
    blocks = re.split(r"^integer program of the ", printed, flags=re.M)[1:]
    assert [block.split(",")[0] for block in blocks] == ["shipped law (physical)",
                                                         "paper's law (paper)"], printed
    for block in blocks:
        for label in (r"fixed \(straight-line\)", r"fixed \(plain program\)",
                      r"float \(same program\)"):
            figure = re.search(rf"{label} +(\d+) steps/s", block)
            assert figure and int(figure.group(1)) > 0, (label, block)
        assert "fixed / float speed ratio" in block and "torques of the three identical" in block


@pytest.mark.runs_readme_command("bench --suite --targets --sizes")
def test_firmware_suite_counts_both_laws_on_the_cortex_m4(capsys, tmp_path):
    # the first second of the closed loop (201 steps): the same figures are asserted as on the
    # whole run, at a fifth of the emulation
    printed = bench(capsys, "--suite", "firmware", "--targets", "cortex-m4", "--sizes", "2-1",
                    "--duration", "1", "--out", str(tmp_path))
    assert re.search(r"\(2,1\) paper's law cortex-m4: [\d,]+ instructions per step, goal < "
                     r"2,500", printed)
    assert re.search(r"\(2,1\) shipped law cortex-m4: [\d,]+ instructions per step;", printed)
    sizes = json.loads((tmp_path / "bench.json").read_text())["sizes"]
    assert [(size["n"], size["m"], size["law"], size["steps"]) for size in sizes] == [
        (2, 1, "physical", 201), (2, 1, "paper", 201)]
    for size in sizes:
        mean, peak = size["instructions"]["cortex-m4"][:2]
        assert 500 < mean <= peak
        assert size["code_size"]["cortex-m4"]["text"] > 0
    shipped, paper = sizes
    # the shipped law's profile by part adds up to its count (ctrl_init's one call besides)
    parts = shipped["parts"]["cortex-m4"]
    assert parts["estimator"] > 0 and parts["model"] > 0
    mean = shipped["instructions"]["cortex-m4"][0]
    assert mean <= sum(parts.values()) <= 1.05 * mean
    # and the paper law's, by its parts (RLSE, solve, fast gains, sin/cos, the rest)
    parts = paper["parts"]["cortex-m4"]
    assert min(parts.values()) > 0 and set(parts) == {"RLSE", "solve", "fast gains", "sin/cos",
                                                     "rest of ctrl_step"}
    mean = paper["instructions"]["cortex-m4"][0]
    assert mean <= sum(parts.values()) <= 1.05 * mean
    assert re.search(r"\(2,1\) paper, cortex-m4, instructions per step by part: RLSE [\d,]+",
                     printed)
    assert shipped["operations"]["total"][1] > paper["operations"]["total"][1]


def test_campaign_suite_prints_cases_per_second_on_the_pool_and_the_cluster(capsys):
    printed = bench(capsys, "--suite", "campaign")
    for executor in ("local pool", "LocalCluster"):
        # workers, cases, start, run, s per case, CPU s/case, cases/s
        row = re.search(rf"^{executor} +2 +\d+ +[\d.]+ +[\d.]+ +[\d.]+ +([\d.]+) +([\d.]+)$",
                        printed, re.M)
        assert row and float(row.group(1)) > 0 and float(row.group(2)) > 0, printed


@pytest.mark.parametrize("bad, field", [(["--sizes", "9-9"], "--sizes"),
                                        (["--targets", "pdp11"], "--targets"),
                                        (["--duration", "0"], "--duration"),
                                        (["--duration", "7"], "--duration")])
def test_bad_bench_options_are_rejected_naming_them(bad, field, capsys):
    try:
        status = main(["bench", "--suite", "firmware", *bad])
    except SystemExit as stop:                   # argparse's own check (choices)
        status = stop.code
    assert status == 2
    assert field in capsys.readouterr().err
