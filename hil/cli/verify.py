"""Run generated firmware on the inputs of a full fixed-point closed loop and compare every word.

The closed loop is the Python fixed-point program of the adaptive case on --arm with --plan
(1,201 control steps over 0-6 s on the paper's arm), then the same for a loop with lost steps
and a resume (the gap guard's paths, ``codegen.verify.gap_run``). Their integer inputs are fed
to the built harness (natively for host and i386, in the target's qemu machine for the
bare-metal cores), and the torque, every state word and every saturation counter after every
step are compared with the Python model. With --firmware DIR the folder that `flexarm generate`
wrote is verified as it is (its target from its intermediate.json); otherwise the firmware is
generated for each --target into OUT/<target>. Plans and firmware folders record the arm they
were made for: one made for another arm is an error naming both (exit 2).

Prints one line per target. Exits 1, saying why, when the words differ (naming the step, the
signal and both values), when the closed loop diverged or stopped short of the planned steps
(bit-exact on a diverged run is no verdict), or when it saturated (--allow-saturations makes
that a warning that prints the count).

examples:
  flexarm verify --target host
  flexarm verify --arm my-arm.toml --plan out/my-arm/plan.json --firmware out/fw-m4
  flexarm verify --target all --out out/verify
  flexarm verify --adaptation paper --target host   # the paper's law (4.1)-(4.8)

The law is --adaptation's, else the --firmware folder's (intermediate.json records it), else
the --plan's (the plan records it), else the shipped mode's (physical); a plan or folder of
another law than an --adaptation given is a one-line error.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from codegen.build import BuildError, read_intermediate
from codegen.generate import generate
from codegen.intermediate import check_arm
from codegen.targets import TARGETS
from codegen.verify import gap_run, recorded_inputs, verify_folder
from reference.cases import Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.plan import (
    DEFAULT_ADAPTATION,
    law_of,
    program_controller,
    propose_plan,
)

from .generate import add_adaptation, load_plan
from .main import EXIT_FAILED, EXIT_OK, UserError

HELP = "verify generated firmware bit-exact against the Python model on each target"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--target", default="all", choices=(*TARGETS, "all"),
                        help="target to generate and verify (default: %(default)s; with "
                             "--firmware: the folder's)")
    parser.add_argument("--arm", default="paper-two-link", help="arm name or TOML path")
    parser.add_argument("--plan", type=Path, default=None,
                        help="scaling plan JSON (default: the --firmware folder's, else "
                             "propose one)")
    parser.add_argument("--firmware", type=Path, default=None, metavar="DIR",
                        help="verify this generated folder instead of generating one")
    parser.add_argument("--allow-saturations", action="store_true",
                        help="a closed loop that saturated still passes, with a warning")
    add_adaptation(parser, "the law to generate and verify",
                   default_text=f"the --firmware folder's or the --plan's law, else "
                                f"{DEFAULT_ADAPTATION}")
    parser.add_argument("--out", type=Path, default=Path("out/verify"),
                        help="where firmware is generated, one folder per target "
                             "(default: %(default)s)")


def closed_loop_problem(record, steps_planned: int, saturations: int,
                        allow_saturations: bool) -> str | None:
    """Why the fixed-point closed loop cannot stand as the reference of a verdict, or None."""
    if record.error is not None:
        return f"the fixed-point closed loop {record.error}"
    if len(record.t) < steps_planned:
        return f"the fixed-point closed loop stopped after {len(record.t)} of {steps_planned} steps"
    if saturations and not allow_saturations:
        return (f"the fixed-point closed loop saturated {saturations} times "
                f"(--allow-saturations to accept)")
    return None


def run(args) -> int:
    scenario = Scenario.load(args.arm)
    folders = []
    if args.firmware is not None:
        intermediate = read_intermediate(args.firmware)
        check_arm(intermediate, scenario.arm, str(args.firmware))
        target = intermediate.get("target", {}).get("name")
        if target not in TARGETS:
            raise UserError(f"{args.firmware}/intermediate.json: target {target!r} is not one "
                            f"of {', '.join(TARGETS)}")
        folders.append((target, args.firmware, intermediate))
    adaptation = args.adaptation
    for _, folder, intermediate in folders:
        adaptation = intermediate.get("adaptation", "paper")
        if args.adaptation not in (None, adaptation):
            raise UserError(f"{folder}/intermediate.json: adaptation {adaptation}, not "
                            f"--adaptation {args.adaptation}")
    plan_path = args.plan
    if plan_path is None and args.firmware is not None:
        plan_path = args.firmware / "plan.json"
    plan = load_plan(plan_path)
    if plan is not None:
        plan.check_arm(scenario.arm)
    adaptation = law_of(plan, adaptation)
    controller_class = program_controller(adaptation)
    if plan is None:
        plan = propose_plan(args.arm, scenario.options, adaptation=adaptation)
        plan.check_arm(scenario.arm)
    for _, folder, intermediate in folders:
        if intermediate.get("formats") != dict(sorted(plan.fracs().items())):
            raise UserError(f"{plan.origin}: not the plan {folder} was generated with (its Q "
                            f"formats differ from {folder}/intermediate.json)")
    controller = controller_class(scenario, FixedBackend(plan.fracs()))
    record = scenario.run(controller)
    steps = int(round(scenario.options.duration / scenario.options.period)) + 1
    saturations = controller.backend.sat.total()
    problem = closed_loop_problem(record, steps, saturations, args.allow_saturations)
    if problem is not None:
        print(f"verify {scenario.arm.name}: FAILED: {problem}; no verdict on the firmware")
        return EXIT_FAILED
    if saturations:
        print(f"verify {scenario.arm.name}: warning: the fixed-point closed loop saturated "
              f"{saturations} times (allowed by --allow-saturations)")
    if not folders:
        targets = tuple(TARGETS) if args.target == "all" else (args.target,)
        for target in targets:
            folder = args.out / target
            folders.append((target, folder, generate(args.arm, target, folder, plan,
                                                     adaptation=adaptation)))
    gapped = controller_class(scenario, FixedBackend(plan.fracs()))
    gap_run(scenario, gapped)
    inputs = recorded_inputs([controller.io, gapped.io])
    for target, folder, intermediate in folders:
        try:
            result = verify_folder(folder, intermediate, TARGETS[target],
                                   controller.constants, plan.fracs(), *inputs)
        except BuildError as exc:
            print(f"{target}: build failed: {exc}")
            return EXIT_FAILED
        print(result.line())
        if not result.ok:
            return EXIT_FAILED
        if result.saturations and not args.allow_saturations:
            print(f"{target}: FAILED: the firmware saturated {result.saturations} times "
                  f"(--allow-saturations to accept)")
            return EXIT_FAILED
    return EXIT_OK
