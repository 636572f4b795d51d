"""Build a generated firmware folder with its Makefile (warnings are errors).

examples:
  flexarm build out/fw-host
  flexarm build out/fw-host --sanitize     # also the harness under -fsanitize=undefined,address
"""

from __future__ import annotations

import argparse
from pathlib import Path

from codegen.build import BuildError, build, read_intermediate

from .main import EXIT_FAILED, EXIT_OK

HELP = "build a generated firmware folder (make; -Wall -Wextra ... -Werror)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", type=Path, help="folder written by flexarm generate")
    parser.add_argument("--sanitize", action="store_true",
                        help="also build the harness with UBSan and ASan (host targets)")


def run(args) -> int:
    read_intermediate(args.folder)
    goals = ("all", "sanitize") if args.sanitize else ("all",)
    try:
        harness = build(args.folder, goals)
    except BuildError as exc:
        print(f"flexarm build: {exc}")
        return EXIT_FAILED
    built = sorted(p for p in harness.parent.iterdir()
                   if p.is_file() and (p.suffix == ".elf" or p.stat().st_mode & 0o111))
    roles = {"verify": "the verification harness", "firmware": "the firmware"}
    print(f"built {args.folder}: " + ", ".join(
        f"{p} ({roles.get(p.stem, 'built')})" for p in built))
    return EXIT_OK
