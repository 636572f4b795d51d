"""Propose the firmware's scaling plan: one Q format per signal, from instrumented float runs.

Runs the adaptive program in float64 over the planner's scenarios (the paper's path under the
trapezoidal, quintic and cycloidal profiles, and a 2 kg payload the controller does not know),
records every signal's largest magnitude, adds the headroom, and writes the plan as JSON. Any
entry can be pinned with --override NAME=FRAC_BITS (or by editing the JSON: an entry whose
source is "override" is used as written).

examples:
  flexarm plan --out plan.json
  flexarm plan --bits 24 --headroom 4 --out plan24.json
  flexarm plan --override fast.gain1=13 --out plan.json     # one more integer bit for K1
  flexarm plan --adaptation paper --out plan-paper.json       # the paper's law (4.1)-(4.8)
  flexarm plan --adaptation nominal --out plan-nominal.json   # the shipped law, no estimator

--adaptation chooses the program it sizes: physical (the default, the shipped mode,
reference/fixed/physical; its scenarios add a 12-bit encoder run, 3 s, which the estimator's
raw inputs need), nominal (its law without the estimator) or paper (the paper's RLSE law
(4.1)-(4.8)); the plan records it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from reference.cases import Options
from reference.fixed.plan import DEFAULT_ADAPTATION, DEFAULT_HEADROOM, propose_plan

from .generate import add_adaptation
from .main import EXIT_OK, UserError

HELP = "propose the fixed-point scaling plan (Q format per signal) and print it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arm", default="paper-two-link", help="arm name or TOML path")
    parser.add_argument("--bits", type=int, default=32, help="word length (default: 32)")
    parser.add_argument("--headroom", type=float, default=DEFAULT_HEADROOM,
                        help="factor over the largest magnitude seen (default: %(default)s)")
    parser.add_argument("--regressor", default="zoh", choices=("zoh", "printed"),
                        help="RLSE regressor of the program (default: %(default)s)")
    add_adaptation(parser, "the program to size", default_text=DEFAULT_ADAPTATION)
    parser.add_argument("--override", action="append", default=[], metavar="NAME=FRAC",
                        help="pin a signal's fraction bits (repeatable)")
    parser.add_argument("--out", type=Path, default=Path("out/plan.json"), metavar="FILE",
                        help="plan JSON to write (default: %(default)s)")


def parse_overrides(items: list[str]) -> dict[str, int]:
    overrides = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not value.strip().lstrip("-").isdigit():
            raise UserError(f"--override {item!r}: expected NAME=FRAC_BITS, e.g. theta_e=28")
        overrides[name.strip()] = int(value)
    return overrides


def run(args) -> int:
    overrides = parse_overrides(args.override)
    plan = propose_plan(args.arm, Options(regressor=args.regressor), bits=args.bits,
                        headroom=args.headroom,
                        progress=lambda label: print(f"  measured: {label}"),
                        adaptation=args.adaptation or DEFAULT_ADAPTATION)
    plan = plan.with_overrides(overrides)
    plan.save(args.out)
    print(plan.table())
    print(f"{plan.counts()}, {plan.bits}-bit words, headroom {plan.headroom}x; "
          f"wrote {args.out}")
    return EXIT_OK
