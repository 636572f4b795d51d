"""One generation: arm spec + options + scaling plan -> intermediate -> rendered firmware folder."""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

from reference.cases import Options, Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.controller import ProgramController, scenario_constants
from reference.fixed.plan import ScalingPlan, propose_plan
from reference.fixed.program import ProgramConstants

from .intermediate import build_intermediate
from .opcount import count_step
from .render import render_firmware
from .report import write_report
from .synthetic import synthetic_constants
from .targets import get_target


def generate(arm: str, target: str, out: Path, plan: ScalingPlan | None = None,
             options: Options | None = None) -> dict:
    """Generate the firmware for ``arm`` and ``target`` into ``out``; returns the intermediate."""
    # the firmware runs the integer program, which implements the paper's law (4.1)-(4.8) only
    options = replace(options or Options(), adaptation="paper")
    scenario = Scenario.load(arm, **options.__dict__)
    if plan is None:
        plan = propose_plan(arm, options)
    plan.check_arm(scenario.arm)
    if plan.arm is None:                     # a hand-written plan: the folder is for this arm
        plan = replace(plan, arm=scenario.arm.identity())
    constants = scenario_constants(scenario)
    option_record = {key: value for key, value in asdict(options).items() if key != "sensors"}
    intermediate = build_intermediate(scenario.arm.name, scenario.arm.source, constants, plan,
                                      option_record, scenario.arm.digest())
    render_firmware(intermediate, get_target(target), Path(out))
    plan.save(Path(out) / "plan.json")
    write_report(out, intermediate, plan, _operations(scenario, constants, plan))
    return intermediate


def _operations(scenario: Scenario, constants: ProgramConstants, plan: ScalingPlan) -> dict:
    """Operations per step, counted over the first 0.1 s of the fixed-point closed loop."""
    short = Scenario(scenario.arm, replace(scenario.options, duration=0.1))
    controller = ProgramController(short, FixedBackend(plan.fracs()), constants)
    short.run(controller)
    io = controller.io
    return count_step(constants, plan.fracs(),
                      list(zip(io.q_sensor, io.delta_sensor, io.setpoint, strict=True)))


def generate_synthetic(n: int, m: int, target: str, out: Path, plan: ScalingPlan,
                       seed: int = 0) -> tuple[dict, ProgramConstants]:
    """Generate the firmware of a synthetic (n, m) controller (the paper's Table 2 sizes)."""
    constants = synthetic_constants(n, m, seed)
    intermediate = build_intermediate(f"synthetic-{n}-{m}", "codegen/synthetic.py", constants,
                                      plan, {"seed": seed})
    render_firmware(intermediate, get_target(target), Path(out))
    plan.save(Path(out) / "plan.json")
    write_report(out, intermediate, plan, None)
    return intermediate, constants
