"""The shipped law's scaling plan is sized over the operating envelope the product claims: the
envelope of the paper arm holds every plant and sensor the robustness campaigns draw (the
campaign files are the oracle), its corners are plan scenarios whose plant changes reach the
plant and not the controller, and the stored plans were measured over those scenarios."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hil import campaign as campaigns
from reference.cases import Scenario
from reference.fixed.plan import ScalingPlan, envelope_of, physical_scenarios

ROOT = Path(__file__).resolve().parents[1]
ROBUSTNESS = sorted((ROOT / "campaigns").glob("robustness-*.toml"))


def _range(distribution) -> tuple[float, float]:
    """(least, largest) value a sweep distribution can draw."""
    if distribution.kind == "fixed":
        return distribution.value, distribution.value
    if distribution.kind == "choice":
        return min(distribution.values), max(distribution.values)
    return distribution.low, distribution.high


@pytest.mark.parametrize("path", ROBUSTNESS, ids=lambda p: p.stem)
def test_the_envelope_holds_every_plant_a_robustness_campaign_draws(path):
    campaign = campaigns.load_campaign(path)
    envelope = envelope_of(campaign.arm.name)
    sweep = {name: _range(d) for name, d in campaign.sweep.items()}
    assert sweep["payload"][1] <= envelope.payload_kg
    soft, stiff = envelope.stiffness_scales
    assert soft <= sweep["stiffness_scale"][0] and sweep["stiffness_scale"][1] <= stiff
    least, most = envelope.damping
    assert least <= sweep["damping"][0] and sweep["damping"][1] <= most
    assert sweep["noise_std"][1] <= envelope.noise_rad
    coarsest = 2 * math.pi / 2**envelope.encoder_bits
    assert sweep["angle_quantum"][1] <= coarsest * (1 + 1e-12)


def test_the_corners_change_the_plant_and_not_the_controllers_model():
    envelope = envelope_of("paper-two-link")
    (label, overrides), = [s for s in physical_scenarios("paper-two-link")
                           if s[1].get("stiffness_scale") == envelope.stiffness_scales[0]]
    assert label == "payload 4 kg, Ks x0.5, Kd 0"
    scenario = Scenario.load("paper-two-link", **overrides)
    params = {"payload": 4.0, "stiffness_scale": 0.5, "damping": 0.0}
    assert scenario.plant_dyn.arm == campaigns.plant_arm(scenario.arm, params)
    assert scenario.dyn.arm == scenario.arm                 # the controller's model: nominal
    flexible = [b for b in scenario.plant_dyn.arm.bodies if not b.actuated]
    nominal = [b for b in scenario.arm.bodies if not b.actuated]
    assert [b.fictitious_stiffness for b in flexible] == [
        0.5 * b.fictitious_stiffness for b in nominal]
    assert all(b.fictitious_damping == 0.0 for b in flexible)
    nominal_scenario = Scenario.load("paper-two-link")
    assert nominal_scenario.plant_dyn is nominal_scenario.dyn   # no change: the same plant


@pytest.mark.parametrize("plan_file, arm", [
    (ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json", "paper-two-link"),
    (ROOT / "tests" / "data" / "three-link-two-flexible-physical-plan.json",
     "three-link-two-flexible")])
def test_the_stored_shipped_plans_were_measured_over_the_envelope(plan_file, arm):
    plan = ScalingPlan.load(plan_file)
    assert plan.adaptation == "physical"
    assert plan.scenarios == [label for label, _ in physical_scenarios(arm)]
    assert json.loads(plan_file.read_text())["arm"]["name"] == arm


def test_a_soft_link_plant_of_the_full_campaign_runs_the_stored_plan_without_saturating():
    """Sample 175 of campaigns/robustness-full.toml (0.94 kg, Ks x0.52, Kd 0.03, a 20-bit
    encoder): with the plan sized on the nominal envelope alone its integer loop saturated
    264 times in the first 0.5 s (phys.feedback_rate, est.residual; measured 2026-12-17);
    a saturated loop is not healthy, so the shipped plan must hold it."""
    from hil.campaign.closed_loop import run_fixed_case
    from hil.campaign.kinds import Case

    plan = ScalingPlan.load(ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json")
    params = {"payload": 0.9415226294251373, "stiffness_scale": 0.5153950509134926,
              "damping": 0.03455159593513191, "noise_std": 1.834943339557155e-05,
              "angle_quantum": 5.99211245267829e-06, "sensor_seed": 291365403}
    case = Case("fixed-0175", "fixed", 175, {}, params, campaigns.load_campaign(
        ROOT / "campaigns" / "robustness-full.toml").arm, {"duration": 0.5},
        ("max_ex_percent", "max_ey_percent"), {})
    result = run_fixed_case(case, {"fracs": plan.fracs(), "bits": plan.bits,
                                   "adaptation": plan.adaptation})
    assert result["status"] == "ok" and result["samples"] == 101
    assert result["saturations"] == 0, result["saturation_sites"]
