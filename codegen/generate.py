"""One generation: arm spec + options + scaling plan -> intermediate -> rendered firmware folder."""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

from reference.cases import Options, Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.plan import (
    ScalingPlan,
    law_of,
    program_controller,
    propose_plan,
)
from reference.fixed.program import ProgramConstants

from .banner import plan_digest
from .intermediate import build_intermediate, build_physical_intermediate
from .opcount import count_physical_step, count_step
from .render import render_firmware
from .report import write_report
from .synthetic import synthetic_constants
from .targets import get_target


def generate(arm: str, target: str, out: Path, plan: ScalingPlan | None = None,
             options: Options | None = None, adaptation: str | None = None) -> dict:
    """Generate the firmware for ``arm`` and ``target`` into ``out``; returns the intermediate.
    ``adaptation``: the integer program it runs, "physical" (the shipped mode, the default:
    the composite law on the bulk model computed on line with the estimator and supervisor,
    reference/fixed/physical), "nominal" (that law without the estimator) or "paper" (the
    RLSE law (4.1)-(4.8)); without it, the ``plan``'s law, else the shipped mode; a given
    ``plan`` must have been made for the law named (``reference.fixed.plan.law_of``)."""
    adaptation = law_of(plan, adaptation)
    paper = adaptation == "paper"
    controller_class = program_controller(adaptation)
    options = replace(options or Options(), adaptation="paper" if paper else "physical")
    scenario = Scenario.load(arm, **options.__dict__)
    if plan is None:
        plan = propose_plan(arm, options, adaptation=adaptation)
    plan.check_arm(scenario.arm)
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
                 _operations(scenario, constants, plan, adaptation))
    return intermediate


#: the stretch of the closed loop whose steps the report's operation counts average (from the
#: start): the shipped mode's 0.5 s (101 steps), so that its estimator's updates weigh in
OPERATION_SECONDS = {"paper": 0.1, "nominal": 0.1, "physical": 0.5}


def _operations(scenario: Scenario, constants, plan: ScalingPlan, adaptation: str) -> dict:
    """Operations per step by part, counted over the first steps of the fixed-point closed
    loop (``OPERATION_SECONDS``)."""
    short = Scenario(scenario.arm, replace(scenario.options,
                                           duration=OPERATION_SECONDS[adaptation]))
    controller_class = program_controller(adaptation)
    controller = controller_class(short, FixedBackend(plan.fracs()), constants)
    short.run(controller)
    io = controller.io
    inputs = list(zip(io.q_sensor, io.delta_sensor, io.setpoint, strict=True))
    if adaptation == "paper":
        return count_step(constants, plan.fracs(), inputs)
    return count_physical_step(constants, plan.fracs(), inputs)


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
