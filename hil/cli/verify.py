"""Run the generated core on the inputs of a full fixed-point closed loop and compare every word.

For each target: generate the firmware, build it, run the Python fixed-point closed loop of the
paper's adaptive case (1,201 control steps over 0-6 s) and the same loop with lost steps and a
resume (the gap guard's paths, ``codegen.verify.gap_run``), feed their integer inputs to the built
harness (natively for host and i386, under qemu-system-arm for cortex-m4), and compare the
torque, every state word and every saturation counter after every step with the Python model.
Prints one line per target; exits 1 at the first mismatch, naming the step, the signal and both
values.

examples:
  flexarm verify --target host
  flexarm verify --target all --out out/verify
"""

from __future__ import annotations

import argparse
from pathlib import Path

from codegen.build import BuildError
from codegen.generate import generate
from codegen.targets import TARGETS
from codegen.verify import gap_run, recorded_inputs, verify_folder
from reference.cases import Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.controller import ProgramController, scenario_constants
from reference.fixed.plan import propose_plan

from .generate import load_plan
from .main import EXIT_FAILED, EXIT_OK

HELP = "verify generated firmware bit-exact against the Python model on each target"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--target", default="all", choices=(*TARGETS, "all"),
                        help="target to verify (default: %(default)s)")
    parser.add_argument("--arm", default="paper-two-link", help="arm name or TOML path")
    parser.add_argument("--plan", type=Path, default=None,
                        help="scaling plan JSON (default: propose one)")
    parser.add_argument("--out", type=Path, default=Path("out/verify"),
                        help="working folder (default: %(default)s)")


def run(args) -> int:
    scenario = Scenario.load(args.arm)
    plan = load_plan(args.plan) or propose_plan(args.arm, scenario.options)
    controller = ProgramController(scenario, FixedBackend(plan.fracs()))
    scenario.run(controller)
    gapped = ProgramController(scenario, FixedBackend(plan.fracs()))
    gap_run(scenario, gapped)
    inputs = recorded_inputs([controller.io, gapped.io])
    targets = tuple(TARGETS) if args.target == "all" else (args.target,)
    for target in targets:
        folder = args.out / target
        intermediate = generate(args.arm, target, folder, plan)
        try:
            result = verify_folder(folder, intermediate, TARGETS[target],
                                   scenario_constants(scenario), plan.fracs(), *inputs)
        except BuildError as exc:
            print(f"{target}: build failed: {exc}")
            return EXIT_FAILED
        print(result.line())
        if not result.ok:
            return EXIT_FAILED
    return EXIT_OK
