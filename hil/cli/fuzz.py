"""Fuzz the generated firmware with libFuzzer (ASan + UBSan) and keep every crash as a regression.

Generates the firmware afresh for each size (2-1: the paper arm with the golden scaling plan;
others: synthetic controllers), builds two harnesses per size with clang
(-fsanitize=fuzzer,address,undefined): `protocol` feeds arbitrary CAN frames to the frame
decoder and input assembler and runs the controller on every completed step, `ctrl` runs
ctrl_step alone on arbitrary sensor and setpoint words. Each harness runs for --seconds or
--runs executions, whichever ends first; prints per harness the executions, executions per
second, coverage (edges, features), corpus size and findings; writes DIR/fuzz.json.
A crash input is minimized and saved under OUT/regressions/<harness>/ (or --regressions; with
the sanitizer report beside it as .txt), and the exit code is 1. The repository's regressions
(tests/fuzz/regressions) and the saved ones are replayed first.

Needs clang with libFuzzer: apt-get install -y --no-install-recommends clang libclang-rt-14-dev

examples:
  flexarm fuzz --seconds 30 --out out/fuzz
  flexarm fuzz --runs 20000 --sizes 2-1 3-3 6-6 --jobs 2 --out out/fuzz
"""

from __future__ import annotations

import argparse
from pathlib import Path

from codegen import fuzz as F

from .main import EXIT_FAILED, EXIT_OK, UserError

HELP = "fuzz the generated frame decoder and controller (libFuzzer, ASan, UBSan)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=None,
                        help="time per harness (default: 30 unless --runs is given)")
    parser.add_argument("--runs", type=int, default=None,
                        help="executions per harness (with --seconds: whichever ends first)")
    parser.add_argument("--out", type=Path, default=Path("out/fuzz"), metavar="DIR",
                        help="working folder: firmware, binaries, corpora, logs, findings "
                             "(default: %(default)s)")
    parser.add_argument("--sizes", nargs="+", default=["2-1", "6-6"], metavar="N-M",
                        help="firmware sizes; 2-1 is the paper arm (default: 2-1 6-6)")
    parser.add_argument("--harness", nargs="+", default=list(F.KINDS), choices=F.KINDS,
                        help="which harnesses (default: all)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="harnesses run at the same time (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=1, help="libFuzzer -seed (default: 1)")
    parser.add_argument("--regressions", type=Path, default=None, metavar="DIR",
                        help="where findings are saved (default: OUT/regressions; give "
                             "tests/fuzz/regressions to keep them in the repository)")
    parser.add_argument("--no-save", action="store_true",
                        help="report findings but do not copy them to --regressions")


def run(args) -> int:
    if args.runs is not None and args.runs < 1:
        raise UserError("--runs must be at least 1")
    if args.seconds is not None and args.seconds <= 0:
        raise UserError("--seconds must be positive")
    if args.jobs < 1:
        raise UserError("--jobs must be at least 1")
    try:
        sizes = [F.Size.parse(s) for s in args.sizes]
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:
        harnesses = F.build_all(args.out, sizes, args.harness, jobs=args.jobs)
    except F.FuzzError as exc:
        raise UserError(str(exc)) from None
    if args.regressions is None:
        args.regressions = Path(args.out) / "regressions"
    failed = False
    for h in harnesses:
        saved = [*F.regression_inputs(h.name, F.REGRESSIONS),
                 *(F.regression_inputs(h.name, args.regressions)
                   if Path(args.regressions).resolve() != Path(F.REGRESSIONS).resolve()
                   else [])]
        if saved:
            replayed = F.replay(h, saved)
            state = "ok" if replayed.ok else "CRASH (an open finding)"
            print(f"{h.name:<14s} replayed {len(saved)} saved regression input(s): {state}")
            failed |= not replayed.ok
    print(f"{'harness':<14s} {'executions':>16s} {'per second':>11s}  coverage, corpus, time")
    results = F.fuzz(harnesses, runs=args.runs, seconds=args.seconds, jobs=args.jobs,
                     seed=args.seed, save=None if args.no_save else args.regressions,
                     progress=lambda r: print(r.describe(), flush=True))
    F.write_summary(results, Path(args.out) / "fuzz.json")
    total = sum(r.executions for r in results)
    print(f"total {total:,d} executions; summary in {Path(args.out) / 'fuzz.json'}")
    for r in results:
        if r.crashed:
            failed = True
            where = ", ".join(str(p) for p in r.saved) or ", ".join(str(p) for p in r.artifacts)
            print(f"\n{r.harness}: finding saved as {where}\n{r.report}")
    return EXIT_FAILED if failed else EXIT_OK
