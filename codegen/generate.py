"""One generation: arm spec + options + scaling plan -> intermediate -> rendered firmware folder."""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

from reference.cases import Options, Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.controller import ProgramController
from reference.fixed.plan import PlanError, ScalingPlan, program_controller, propose_plan
from reference.fixed.program import ProgramConstants

from .banner import plan_digest
from .intermediate import build_intermediate, build_physical_intermediate
from .opcount import count_step
from .render import render_firmware
from .report import write_report
from .synthetic import synthetic_constants
from .targets import get_target


def generate(arm: str, target: str, out: Path, plan: ScalingPlan | None = None,
             options: Options | None = None, adaptation: str = "paper") -> dict:
    """Generate the firmware for ``arm`` and ``target`` into ``out``; returns the intermediate.
    ``adaptation``: the integer program it runs, "paper" (the RLSE law (4.1)-(4.8)) or
    "nominal" (the shipped law without estimator, reference/fixed/physical); a given ``plan``
    must have been made for it."""
    paper = adaptation == "paper"
    controller_class = program_controller(adaptation)
    options = replace(options or Options(), adaptation="paper" if paper else "physical")
    scenario = Scenario.load(arm, **options.__dict__)
    if plan is None:
        plan = propose_plan(arm, options, adaptation=adaptation)
    plan.check_arm(scenario.arm)
    if plan.adaptation != adaptation:
        raise PlanError(f"{plan.origin}: a plan for adaptation {plan.adaptation}, not "
                        f"{adaptation}; make one with: flexarm plan --adaptation {adaptation}")
    if plan.arm is None:                     # a hand-written plan: the folder is for this arm
        plan = replace(plan, arm=scenario.arm.identity())
    constants = controller_class.constants_for(scenario)
    option_record = {key: value for key, value in asdict(options).items() if key != "sensors"}
    build = build_intermediate if paper else build_physical_intermediate
    description = build(scenario.arm.name, scenario.arm.source, constants, plan,
                        option_record, scenario.arm.digest())
    render_firmware(description, get_target(target), Path(out), plan_digest(plan))
    intermediate = description.to_json()
    plan.save(Path(out) / "plan.json")
    write_report(out, intermediate, plan,
                 _operations(scenario, constants, plan) if paper else None)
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
    description = build_intermediate(f"synthetic-{n}-{m}", "codegen/synthetic.py", constants,
                                     plan, {"seed": seed})
    render_firmware(description, get_target(target), Path(out), plan_digest(plan))
    intermediate = description.to_json()
    plan.save(Path(out) / "plan.json")
    write_report(out, intermediate, plan, None)
    return intermediate, constants
