"""One generation: arm spec + options + scaling plan -> intermediate -> rendered firmware folder."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from reference.cases import Options, Scenario
from reference.fixed.controller import scenario_constants
from reference.fixed.plan import ScalingPlan, propose_plan

from .intermediate import build_intermediate
from .render import render_firmware
from .targets import get_target


def generate(arm: str, target: str, out: Path, plan: ScalingPlan | None = None,
             options: Options | None = None) -> dict:
    """Generate the firmware for ``arm`` and ``target`` into ``out``; returns the intermediate."""
    options = options or Options()
    scenario = Scenario.load(arm, **options.__dict__)
    if plan is None:
        plan = propose_plan(arm, options)
    constants = scenario_constants(scenario)
    option_record = {key: value for key, value in asdict(options).items() if key != "sensors"}
    intermediate = build_intermediate(scenario.arm, constants, plan, option_record)
    render_firmware(intermediate, get_target(target), Path(out))
    plan.save(Path(out) / "plan.json")
    return intermediate
