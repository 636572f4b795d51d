"""`flexarm compare`: exact differences of synthetic runs, the report, the files, and bad input."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from hil import compare as comparing
from hil.cli import compare as compare_cli
from hil.cli import main as cli

N = 1201
#: one end-point step of exactly 2^-10 m, so that every difference below is exact in binary
STEP_M = 2.0**-10
STEP_MM = 1000.0 * STEP_M                       # 0.9765625 mm, exact
SHIFTED = slice(100, 300)                       # the samples where B's end-point is shifted
TAU_OFFSET = 2.0                                # N m on joint 1, every sample
EPS_OFFSET = 2.0**-11                           # rad, on samples 500..599


@pytest.fixture
def flexarm():
    """The ``flexarm`` console script's entry point, ``compare`` one of its subcommands."""
    assert "compare" in cli.COMMANDS, "flexarm compare is not a registered subcommand"
    return cli.main


def synthetic_run(n: int = N) -> dict[str, np.ndarray]:
    t = np.arange(n) * 0.005
    angle = np.round(np.linspace(0.0, 2.0 * np.pi, n) * 1024) / 1024
    pd = np.column_stack([0.5 + 0.2 * np.cos(angle), 0.2 * np.sin(angle)])
    p = np.round((pd + 0.003 * np.sin(5.0 * t)[:, None]) * 1024) / 1024   # multiples of 2^-10
    eps = np.round(0.01 * np.exp(-t) * np.sin(30.0 * t) * 4096) / 4096
    q = np.column_stack([angle, -angle])
    tau = np.round(np.column_stack([50.0 + 10.0 * np.sin(t), 20.0 * np.cos(t)]) * 64) / 64
    return {"t": t, "p": p, "pd": pd, "eps": eps, "q": q, "tau": tau}


def shifted(run: dict) -> dict:
    b = {key: value.copy() for key, value in run.items()}
    b["p"][SHIFTED, 0] += STEP_M
    b["tau"][:, 0] += TAU_OFFSET
    b["eps"][500:600] += EPS_OFFSET
    return b


@pytest.fixture
def pair(tmp_path):
    a = synthetic_run()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    np.savez(tmp_path / "a" / "run.npz", **a)
    np.savez(tmp_path / "b" / "run.npz", **shifted(a))
    return tmp_path / "a" / "run.npz", tmp_path / "b" / "run.npz"


def run_direct(argv: list[str]) -> int:
    """The way the brief suggests: the module's own parser and run()."""
    parser = argparse.ArgumentParser()
    compare_cli.add_arguments(parser)
    return compare_cli.run(parser.parse_args(argv))


def test_known_differences_exactly(pair, tmp_path, capsys):
    a, b = pair
    out = tmp_path / "report"
    assert run_direct([str(a), str(b), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "compare.json").read_text())
    diffs = report["differences"]
    shifted_count = SHIFTED.stop - SHIFTED.start
    rms = STEP_MM * math.sqrt(shifted_count / N)
    assert diffs["endpoint"]["max"] == STEP_MM
    assert diffs["endpoint"]["rms"] == pytest.approx(rms, rel=1e-12)
    assert diffs["endpoint"]["components"]["x"] == {"max": STEP_MM,
                                                    "rms": pytest.approx(rms, rel=1e-12)}
    assert diffs["endpoint"]["components"]["y"] == {"max": 0.0, "rms": 0.0}
    assert diffs["torque"]["components"]["tau1"] == {"max": TAU_OFFSET, "rms": TAU_OFFSET}
    assert diffs["torque"]["components"]["tau2"] == {"max": 0.0, "rms": 0.0}
    assert diffs["torque"]["max"] == TAU_OFFSET
    assert diffs["deflection"]["max"] == 1000.0 * EPS_OFFSET
    assert diffs["deflection"]["rms"] == pytest.approx(1000.0 * EPS_OFFSET * math.sqrt(100 / N),
                                                       rel=1e-12)
    assert report["common_samples"] == N and report["truncated"] is False
    assert report["a"]["label"] == "a/run" and report["b"]["label"] == "b/run"
    # the printed rows carry the same numbers
    rows = {line.split("(")[0].strip(): line.split()[-2:] for line in printed.splitlines()
            if line.strip().startswith(("end-point |p_B", "x (mm)", "torque tau1"))}
    assert rows["end-point |p_B - p_A|"] == [f"{STEP_MM:.4g}", f"{rms:.4g}"]
    assert rows["x"] == [f"{STEP_MM:.4g}", f"{rms:.4g}"]
    assert rows["torque tau1"] == ["2", "2"]
    assert "runs differ in length" not in printed
    assert (out / "compare.png").stat().st_size > 20_000


def test_metrics_side_by_side_and_their_difference(pair, tmp_path):
    a, b = pair
    assert run_direct([str(a), str(b), "--out", str(tmp_path), "--no-plots"]) == 0
    report = json.loads((tmp_path / "compare.json").read_text())
    ra, rb = comparing.load_pair(a, b)
    expected_a = comparing.run_metrics(ra, 0.2)
    assert report["metrics_a"] == expected_a
    assert report["metrics_b"]["max_ex_percent"] != expected_a["max_ex_percent"]
    for key, value in report["metrics_difference"].items():
        assert value == pytest.approx(report["metrics_b"][key] - report["metrics_a"][key])
    assert not (tmp_path / "compare.png").exists()


def test_identical_runs_give_zero(pair, tmp_path, capsys, flexarm):
    a, _ = pair
    assert flexarm(["compare", str(a), str(a), "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "compare.json").read_text())
    for quantity in report["differences"].values():
        assert quantity["max"] == 0.0 and quantity["rms"] == 0.0
    assert all(v == 0.0 for v in report["metrics_difference"].values())
    assert (tmp_path / "compare.png").is_file()


def test_default_out_is_the_folder_of_b(pair):
    a, b = pair
    assert run_direct([str(a), str(b), "--no-plots"]) == 0
    assert (b.parent / "compare.json").is_file() and not (a.parent / "compare.json").exists()


def test_different_lengths_compare_the_common_prefix_and_say_so(tmp_path, capsys, flexarm):
    a = synthetic_run()
    b = {key: value[:600] for key, value in shifted(a).items()}
    np.savez(tmp_path / "long.npz", **a)
    np.savez(tmp_path / "short.npz", **b)
    assert flexarm(["compare", str(tmp_path / "long.npz"), str(tmp_path / "short.npz")]) == 0
    printed = capsys.readouterr().out
    assert "runs differ in length" in printed
    assert "compared over the common 600 samples" in printed
    report = json.loads((tmp_path / "compare.json").read_text())
    assert report["truncated"] is True
    assert (report["samples_a"], report["samples_b"], report["common_samples"]) == (N, 600, 600)
    assert report["common_t_end"] == pytest.approx(599 * 0.005)
    rms = STEP_MM * math.sqrt(200 / 600)
    assert report["differences"]["endpoint"]["rms"] == pytest.approx(rms, rel=1e-12)
    # the short run has no 4-6 s window: its oscillation is null, not NaN
    assert report["metrics_b"]["oscillation_4_6_mrad"] is None
    # ... and a length mismatch fails a CI check even when the prefix is within the limit
    assert flexarm(["compare", str(tmp_path / "long.npz"), str(tmp_path / "short.npz"),
                    "--max-endpoint-mm", "5"]) == 1


def test_max_endpoint_mm_sets_the_exit_code(pair, capsys, flexarm):
    a, b = pair
    assert flexarm(["compare", str(a), str(b), "--no-plots", "--max-endpoint-mm", "0.5"]) == 1
    assert "FAILED" in capsys.readouterr().out
    report = json.loads((b.parent / "compare.json").read_text())
    assert report["check"] == {"max_endpoint_mm": 0.5, "passed": False}
    assert flexarm(["compare", str(a), str(b), "--no-plots", "--max-endpoint-mm", "1.0"]) == 0
    assert "<= 1 mm: ok" in capsys.readouterr().out


def test_missing_file_is_exit_2_naming_it(pair, tmp_path, capsys, flexarm):
    a, _ = pair
    missing = tmp_path / "nowhere.npz"
    assert flexarm(["compare", str(a), str(missing)]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and err.count("\n") == 1


def test_not_a_run_file_is_exit_2_naming_it(pair, tmp_path, capsys, flexarm):
    a, _ = pair
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    assert flexarm(["compare", str(other), str(a)]) == 2
    err = capsys.readouterr().err
    assert str(other) in err and "missing arrays" in err and err.count("\n") == 1
    text = tmp_path / "text.npz"
    text.write_text("not a zip\n")
    assert flexarm(["compare", str(a), str(text)]) == 2
    err = capsys.readouterr().err
    assert str(text) in err and "not a run file" in err and err.count("\n") == 1
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    assert flexarm(["compare", str(single), str(a)]) == 2
    err = capsys.readouterr().err
    assert str(single) in err and "not a run file" in err and err.count("\n") == 1


@pytest.mark.parametrize("change, array", [
    (lambda r: r.update(tau=r["tau"][:1000]), "tau"),
    (lambda r: r.update(t=r["t"] * 1.001), "array t"),
    (lambda r: r.update(p=np.column_stack([r["p"], r["p"][:, :1]]),
                        pd=np.column_stack([r["pd"], r["pd"][:, :1]])), "array p"),
    (lambda r: r.update(eps=np.column_stack([r["eps"], r["eps"]])), "array eps"),
])
def test_mismatched_arrays_are_exit_2_naming_file_and_array(tmp_path, capsys, flexarm,
                                                            change, array):
    a = synthetic_run()
    b = synthetic_run()
    change(b)
    np.savez(tmp_path / "a.npz", **a)
    np.savez(tmp_path / "b.npz", **b)
    assert flexarm(["compare", str(tmp_path / "a.npz"), str(tmp_path / "b.npz")]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "b.npz") in err and array in err and err.count("\n") == 1


def test_radius_comes_from_the_summary_beside_the_run(pair, tmp_path, capsys):
    a, b = pair
    assert run_direct([str(a), str(b), "--no-plots"]) == 0
    at_default = json.loads((b.parent / "compare.json").read_text())
    assert at_default["radius"] == 0.2 and at_default["radius_source"] == "default"
    (b.parent / "summary.json").write_text(json.dumps({"arm": "three-link-two-flexible"}))
    assert run_direct([str(a), str(b), "--no-plots"]) == 0
    report = json.loads((b.parent / "compare.json").read_text())
    assert report["radius"] == 0.15 and "three-link-two-flexible" in report["radius_source"]
    assert report["metrics_a"]["max_ex_percent"] == pytest.approx(
        at_default["metrics_a"]["max_ex_percent"] * 0.2 / 0.15)
    assert run_direct([str(a), str(b), "--no-plots", "--radius", "0.4"]) == 0
    assert json.loads((b.parent / "compare.json").read_text())["radius"] == 0.4
    (b.parent / "summary.json").write_text(json.dumps({"arm": "no-such-arm"}))
    assert run_direct([str(a), str(b), "--no-plots"]) == 0
    report = json.loads((b.parent / "compare.json").read_text())
    assert report["radius"] == 0.2 and "no usable arm" in report["radius_source"]
    # a sweep's folder: sweep.json carries the radius itself (works for an arm given as a path)
    (b.parent / "summary.json").unlink()
    (b.parent / "sweep.json").write_text(json.dumps({"arm": "my-arm", "radius": 0.3}))
    assert run_direct([str(a), str(b), "--no-plots"]) == 0
    report = json.loads((b.parent / "compare.json").read_text())
    assert report["radius"] == 0.3 and "sweep.json" in report["radius_source"]


def test_compare_runs_is_symmetric_up_to_sign():
    a = synthetic_run()
    b = shifted(a)
    ab, ba = comparing.compare_runs(a, b, 0.2), comparing.compare_runs(b, a, 0.2)
    assert ab.as_json()["differences"] == ba.as_json()["differences"]
    assert ab.metrics_difference == {k: -v for k, v in ba.metrics_difference.items()}
