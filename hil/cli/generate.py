"""Generate the firmware for an arm and a target: intermediate.json, C sources, Makefile.

The pipeline: arm spec + controller options + scaling plan -> DIR/intermediate.json (every
constant already an integer in its Q format) -> Jinja2 templates -> DIR/core (identical on every
target), DIR/verify, DIR/hal/<target>, DIR/Makefile. Build it with `flexarm build DIR`.

examples:
  flexarm generate --target host --out out/fw-host
  flexarm generate --arm paper-two-link --target i386 --plan plan.json --out out/fw-i386
  flexarm generate --adaptation paper --target host --out out/fw-paper   # the paper's law
  flexarm generate --adaptation nominal --target host --out out/fw-nominal

--adaptation chooses the law the firmware runs: physical (the default, the shipped mode: the
composite law on the bulk model computed on line with the estimator and supervisor,
reference/fixed/physical), nominal (that law without the estimator) or paper (the paper's RLSE
law (4.1)-(4.8), for reproducing the paper); intermediate.json records it. With --plan and no
--adaptation the firmware runs the plan's law (the plan records it); an --adaptation of
another law than the plan's is a one-line error.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from codegen.generate import generate
from codegen.targets import TARGETS
from reference.fixed.plan import DEFAULT_ADAPTATION, PLAN_ADAPTATIONS, ScalingPlan, law_of

from .main import EXIT_OK

HELP = "generate C firmware (core, harness, HAL, Makefile) for an arm and a target"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arm", default="paper-two-link", help="arm name or TOML path")
    parser.add_argument("--target", default="host", choices=tuple(TARGETS),
                        help="target to generate for (default: %(default)s)")
    parser.add_argument("--plan", type=Path, default=None,
                        help="scaling plan JSON (default: propose one, about 10 s)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output folder (default: out/fw-TARGET)")
    add_adaptation(parser, "the law the firmware runs")


def add_adaptation(parser: argparse.ArgumentParser, what: str,
                   default_text: str = f"the --plan's law, else {DEFAULT_ADAPTATION}") -> None:
    """--adaptation of the fixed paths: physical (the shipped mode, the default), nominal (its
    law without the estimator), paper (the paper's law); unset (None): the law of the plan
    given (``reference.fixed.plan.law_of``), else physical."""
    parser.add_argument("--adaptation", default=None, choices=PLAN_ADAPTATIONS,
                        help=f"{what}: physical (the shipped mode), nominal (the shipped "
                             "mode's law without its estimator), paper (the paper's RLSE law "
                             f"(4.1)-(4.8)) (default: {default_text})")


def load_plan(path: Path | None) -> ScalingPlan | None:
    if path is None:
        return None
    return ScalingPlan.load(path)


def run(args) -> int:
    if args.out is None:
        args.out = Path("out") / f"fw-{args.target}"
    plan = load_plan(args.plan)
    intermediate = generate(args.arm, args.target, args.out, plan,
                            adaptation=law_of(plan, args.adaptation))
    print(f"generated {intermediate['arm']['name']} (n = {intermediate['n']}, "
          f"m = {intermediate['m']}) for {args.target}: {args.out}/ "
          f"({ScalingPlan.load(args.out / 'plan.json').counts()}, "
          f"{intermediate['state_word_count']} state words); build it with: "
          f"flexarm build {args.out}")
    return EXIT_OK
