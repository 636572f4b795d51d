"""`flexarm simulate`: the paper's Section 5 reproduced, the files it writes, and its failures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil.cli.main import main
from hil.results import load_run
from reference.cases import Scenario
from reference.plant import Plant


@pytest.fixture(scope="module")
def all_cases(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    status = main(["simulate", "--case", "all", "--out", str(out)])
    return status, out


def test_all_cases_succeed_and_write_their_files(all_cases):
    status, out = all_cases
    assert status == 0
    for case in ("collocated", "collocated-static", "composite", "adaptive"):
        run = load_run(out / f"{case}.npz")
        assert run["t"].shape == (1201,)
        assert run["t"][-1] == pytest.approx(6.0)
        assert run["p"].shape == run["pd"].shape == run["q"].shape == run["tau"].shape
        assert run["p"].shape == (1201, 2)
        assert run["eps"].shape == (1201,)
        assert (out / f"{case}.png").stat().st_size > 10_000
    # the shipped mode's estimate: payload, Ks scale, Kd change, two biases; the paper's RLSE
    assert load_run(out / "adaptive.npz")["theta"].shape == (1201, 5)
    assert load_run(out / "adaptive-paper.npz")["theta"].shape == (1201, 3, 4)
    assert (out / "paths.png").is_file()


def test_metrics_land_near_the_paper(all_cases):
    _, out = all_cases
    cases = json.loads((out / "summary.json").read_text())["cases"]
    col, static = cases["collocated"], cases["collocated-static"]
    comp, adapt = cases["composite"], cases["adaptive"]
    # paper: collocated about 15 / 29 %; ours is larger in y (gravity deflection, see README)
    assert 12 < col["max_ex_percent"] < 19 and 25 < col["max_ey_percent"] < 45
    # paper: static compensation about 1 / 4 %
    assert static["max_ex_percent"] < 2.0 and static["max_ey_percent"] < 5.0
    # paper: composite about 2 / 2 %, the oscillation gone by 5 s
    assert comp["max_ex_percent"] < 2.5 and comp["max_ey_percent"] < 2.5
    assert comp["oscillation_5_6_mrad"] < 0.5 * static["oscillation_5_6_mrad"]
    # paper: adaptive about as good as composite (its law runs as adaptive-paper)
    paper_law = cases["adaptive-paper"]
    assert paper_law["adaptation"] == "paper" and adapt["adaptation"] == "physical"
    assert paper_law["max_ex_percent"] < 2.5 and paper_law["max_ey_percent"] < 2.5
    # issue 12: the shipped mode within 1.3 % of the radius on the nominal arm, ideal sensors
    assert adapt["max_ex_percent"] <= 1.3 and adapt["max_ey_percent"] <= 1.3
    assert all(entry["status"] == "ok" for entry in cases.values())


def test_tau_i_is_held_over_t_i_to_t_next(all_cases):
    """Replaying the recorded torques open loop through the plant reproduces the record."""
    _, out = all_cases
    run = load_run(out / "composite.npz")
    scenario = Scenario.load()
    x0, _ = scenario.initial_state()
    plant = Plant(scenario.dyn, x0)
    for i in range(50):
        np.testing.assert_allclose(plant.measure().p, run["p"][i], atol=1e-12)
        plant.advance(run["tau"][i])


@pytest.mark.parametrize("flags, quantity", [
    (["--case", "adaptive", "--adaptation", "paper", "--regressor", "printed"],
     "fictitious-joint angle"),
    # the composite law's actuator is clamped at the arm's torque_limit (400 / 200 N m), so its
    # fictitious joints stay in bounds and it is the end point that leaves the path
    (["--case", "composite", "--poles", "printed"], "end-point error"),
])
def test_printed_options_diverge_with_a_clear_message(tmp_path, capsys, flags, quantity):
    status = main(["simulate", *flags, "--out", str(tmp_path), "--no-plots"])
    assert status == 1
    printed = capsys.readouterr().out
    assert "diverged at t = " in printed and quantity in printed
    case = flags[1]
    summary = json.loads((tmp_path / "summary.json").read_text())["cases"][case]
    assert summary["status"] == "diverged" and 0 < summary["diverged_at"] < 2.0
    run = load_run(tmp_path / f"{case}.npz")
    assert 10 < len(run["t"]) < 1201          # what it had is still written


def test_bad_arm_file_is_named(tmp_path, capsys):
    spec = tmp_path / "bad.toml"
    spec.write_text('[[link]]\nlength = 0.5\nmass = -1.0\n')
    status = main(["simulate", "--arm", str(spec), "--out", str(tmp_path / "o")])
    assert status == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "link[0].mass" in err


def test_three_link_arm_composite_tracks(tmp_path):
    status = main(["simulate", "--arm", "three-link-two-flexible", "--case", "composite",
                   "--out", str(tmp_path), "--no-plots"])
    assert status == 0
    run = load_run(tmp_path / "composite.npz")
    assert run["p"].shape == (1201, 3) and run["eps"].shape == (1201, 2)
    assert np.max(np.abs(run["pd"] - run["p"])[:, :2]) < 0.01


def test_fixed_arithmetic_with_a_plan_for_another_law_is_a_one_line_error(tmp_path, capsys):
    paper_plan = Path(__file__).parent / "golden" / "paper-two-link" / "plan.json"
    status = main(["simulate", "--case", "adaptive", "--arith", "fixed", "--adaptation",
                   "physical", "--plan", str(paper_plan), "--out", str(tmp_path)])
    assert status == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not physical" in err
    assert "flexarm plan --adaptation physical" in err


def test_three_link_arm_shipped_adaptive_mode_tracks(tmp_path):
    """Issue 12: the shipped mode tracks the three-link arm (the paper's law diverges at 2.4 s):
    within 1.3 % of its 0.15 m radius, the nominal bound."""
    status = main(["simulate", "--arm", "three-link-two-flexible", "--case", "adaptive",
                   "--out", str(tmp_path), "--no-plots"])
    assert status == 0
    cases = json.loads((tmp_path / "summary.json").read_text())["cases"]
    assert cases["adaptive"]["adaptation"] == "physical"
    assert cases["adaptive"]["max_ex_percent"] <= 1.3
    assert cases["adaptive"]["max_ey_percent"] <= 1.3


def test_fixed_arithmetic_runs_the_shipped_law_by_default_within_its_goals(all_cases, tmp_path):
    """Issue 12's goals for the shipped mode in integers, nominal run: at most 0.001 mm from
    its float twin (the float adaptive case of --case all), 0 saturations, max |e_x|, |e_y| at
    most 1.3 % of the radius. The plan is flexarm plan's default, as stored with the golden
    files."""
    plan = Path(__file__).parent / "golden" / "paper-two-link-physical" / "plan.json"
    status = main(["simulate", "--case", "adaptive", "--arith", "fixed", "--plan", str(plan),
                   "--out", str(tmp_path), "--no-plots"])
    assert status == 0
    fixed = json.loads((tmp_path / "summary.json").read_text())["cases"]["adaptive"]
    assert fixed["adaptation"] == "physical" and fixed["saturations"] == 0
    assert fixed["max_ex_percent"] <= 1.3 and fixed["max_ey_percent"] <= 1.3
    floating = load_run(all_cases[1] / "adaptive.npz")
    integer = load_run(tmp_path / "adaptive.npz")
    assert integer["p"].shape == floating["p"].shape == (1201, 2)
    assert np.max(np.linalg.norm(integer["p"] - floating["p"], axis=1)) <= 1e-6


@pytest.mark.runs_readme_command("simulate --case --arith --sensor-quantum")
@pytest.mark.parametrize("bits, bound", [(14, 3.0), (12, 5.0)])
def test_the_shipped_law_in_integers_tracks_with_coarse_encoders(tmp_path, bits, bound):
    """Issue 12's goals, nominal plant: a 14-bit encoder run within 3 % of the radius, 12-bit
    within 5 % (the paper's law diverges within 0.15 s on both), on flexarm plan's default
    plan."""
    plan = Path(__file__).parent / "golden" / "paper-two-link-physical" / "plan.json"
    status = main(["simulate", "--case", "adaptive", "--arith", "fixed", "--plan", str(plan),
                   "--sensor-quantum", repr(2 * np.pi / 2**bits), "--out", str(tmp_path),
                   "--no-plots"])
    assert status == 0
    fixed = json.loads((tmp_path / "summary.json").read_text())["cases"]["adaptive"]
    assert fixed["status"] == "ok" and fixed["samples"] == 1201
    assert fixed["max_ex_percent"] <= bound and fixed["max_ey_percent"] <= bound
    # no arithmetic saturation; at 12 bits the torque meets the actuator limits (clamped)
    sites = json.loads((tmp_path / "saturation.json").read_text())["sites"]
    assert set(sites) <= {"torque.limit"}
