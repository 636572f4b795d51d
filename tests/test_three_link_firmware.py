"""Issue 12: the shipped three-link arm (``three-link-two-flexible``, n = 3, m = 2) goes the
whole firmware path on the shipped law (the paper's law diverges on it at 2.4 s): its integer
closed loop tracks within the nominal bound, without saturating, and the generated C is
bit-exact with it over the nominal loop and verify's gap run.

The plan is tests/data/three-link-two-flexible-physical-plan.json, written by
``flexarm plan --arm three-link-two-flexible`` (the default plan: the shipped mode over the
planner's seven scenarios, the arm's envelope corners included; about 2.5 min under load, so it
is stored rather than made here).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hil.cli.main import main
from reference.fixed.plan import ScalingPlan, physical_scenarios

ARM = "three-link-two-flexible"
PLAN = Path(__file__).parent / "data" / "three-link-two-flexible-physical-plan.json"


def test_the_stored_plan_is_the_shipped_modes_for_the_three_link_arm():
    plan = ScalingPlan.load(PLAN)
    assert plan.adaptation == "physical" and plan.arm["name"] == ARM
    # measured over the planner's scenarios for this arm, its envelope's corners included
    assert plan.scenarios == [label for label, _ in physical_scenarios(ARM)]
    assert "payload 2 kg, Ks x0.5, Kd 0" in plan.scenarios


@pytest.mark.runs_readme_command("simulate --arm --case --arith --plan")
def test_the_integer_closed_loop_tracks_within_the_nominal_bound(tmp_path):
    status = main(["simulate", "--arm", ARM, "--case", "adaptive", "--arith", "fixed",
                   "--plan", str(PLAN), "--out", str(tmp_path), "--no-plots"])
    assert status == 0
    adaptive = json.loads((tmp_path / "summary.json").read_text())["cases"]["adaptive"]
    assert adaptive["adaptation"] == "physical" and adaptive["status"] == "ok"
    assert adaptive["samples"] == 1201 and adaptive["saturations"] == 0
    # the nominal bound of issue 12: 1.3 % of the radius (here 0.15 m) on each axis
    assert adaptive["max_ex_percent"] <= 1.3 and adaptive["max_ey_percent"] <= 1.3


def test_the_generated_c_is_bit_exact_over_the_whole_closed_loop_on_host(tmp_path, capsys):
    status = main(["verify", "--arm", ARM, "--plan", str(PLAN), "--target", "host",
                   "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 0, out
    compared = re.search(r"host: bit-exact (\d+)/(\d+) steps, 0 saturations", out)
    # the 1,201-step nominal loop, then the gap run (7 steps lost, a resume)
    assert compared and compared[1] == compared[2] and int(compared[1]) > 1201, out
    intermediate = json.loads((tmp_path / "host" / "intermediate.json").read_text())
    assert (intermediate["n"], intermediate["m"], intermediate["adaptation"]) == (3, 2,
                                                                                 "physical")
