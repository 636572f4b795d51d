"""The ``flexarm`` console script: one subcommand per job, each in its own module.

Exit codes: 0 success; 1 the job ran but failed (a run diverged, a comparison or verification
found a mismatch); 2 bad input (a spec, option or file; the one-line reason is on stderr);
130 interrupted (Ctrl-C; what was produced so far is kept).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from reference.errors import BadInputError, RunFailedError

#: subcommand modules under hil.cli, in the order ``--help`` lists them
COMMANDS = ("demo", "simulate", "plan", "compare", "sweep", "campaign", "generate", "build",
            "verify", "hil", "vcan", "replay", "bench", "fuzz")

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class UserError(BadInputError):
    """A bad input the user can fix; printed as one line, exit code 2."""


def output_folder(out: Path, option: str = "--out") -> Path:
    """``out`` made (with its parents) as the folder a command writes to; a bad input when it
    exists and is not a folder, or cannot be made."""
    if out.exists() and not out.is_dir():
        raise UserError(f"{option}: {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{option}: cannot make the folder {out}: {exc.strerror}") from exc
    return out


def package_version() -> str:
    """The installed distribution's version (pyproject.toml), "unknown" when not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("flexarm")
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flexarm",
        description="Adaptive control of flexible robot arms: float and fixed-point reference, "
                    "firmware generation, host-in-the-loop tests over SocketCAN.",
        epilog="Exit codes: 0 ok, 1 failed (diverged/mismatch), 2 bad input, 130 interrupted. "
               "Run 'flexarm COMMAND --help' for a command's options and examples.",
    )
    parser.add_argument("--version", action="version", version=f"flexarm {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"hil.cli.{name.replace('-', '_')}")
        command = sub.add_parser(name, help=module.HELP, description=module.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(command)
        command.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from ..plant_c import install

    install()  # every plant steps in C (hil/plant_c: the same bits), else says why not
    try:
        return args.handler(args)
    except (BadInputError, FileNotFoundError) as exc:
        print(f"flexarm {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RunFailedError as exc:
        print(f"flexarm {args.command}: failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"flexarm {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
