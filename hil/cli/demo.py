"""The whole pipeline as a user meets it, one line per finished stage.

Stages so far: the paper's four float closed loops (Section 5) with their metrics beside the
paper's figures, written to OUT/float/. Later stages (scaling plan, firmware generation, build,
bit-exact verification, HIL over vcan, report) are added as they land.

examples:
  flexarm demo --out out/demo
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from . import simulate
from .main import EXIT_OK

HELP = "run the whole pipeline on the paper's arm and write a report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="output folder (default: %(default)s)")


def run(args) -> int:
    started = time.perf_counter()
    out: Path = args.out
    stage_started = time.perf_counter()
    sim_args = simulate.build_namespace(out=out / "float", case="all")
    status = simulate.run(sim_args)
    print(f"[demo] float closed loops: {time.perf_counter() - stage_started:.1f} s, "
          f"{out / 'float'}/summary.json")
    if status != EXIT_OK:
        print("[demo] stage 'float closed loops' failed: see the messages above and "
              f"{out / 'float'}/summary.json")
        return status
    print(f"[demo] done in {time.perf_counter() - started:.1f} s")
    return EXIT_OK
