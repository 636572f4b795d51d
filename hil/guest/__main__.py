"""Command line: ``python -m hil.guest [options] -- CMD ARGS...`` runs CMD in a guest.

Exits with CMD's status (128 + N when signal N killed it), 124 on a timeout,
125 when the guest itself failed and 130 on Ctrl-C.  ``--prepare`` only builds the cache.
"""

from __future__ import annotations

import argparse
import subprocess
import sys

from .cache import GuestCacheError, ensure_cache
from .runner import GuestError, run_in_guest

EXIT_TIMEOUT = 124
EXIT_GUEST_FAILED = 125
EXIT_INTERRUPTED = 130


def main(arguments: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hil.guest",
        description="Run a command in a User-Mode Linux guest that has a real vcan0.",
    )
    parser.add_argument("--timeout", type=float, default=None, help="seconds, whole round trip")
    parser.add_argument("--mem", default="1024M", help="guest memory (default 1024M)")
    parser.add_argument(
        "--interface",
        action="append",
        dest="interfaces",
        metavar="NAME",
        help="vcan interface to create (repeatable; default vcan0)",
    )
    parser.add_argument("--prepare", action="store_true", help="only build the cache")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    options = parser.parse_args(arguments)
    command = options.command[1:] if options.command[:1] == ["--"] else options.command

    try:
        cache = ensure_cache(log=lambda line: print(f"hil.guest: {line}", file=sys.stderr))
        if options.prepare:
            print(cache.directory)
            return 0
        if not command:
            parser.error("give a command after --")
        done = run_in_guest(
            command,
            timeout=options.timeout,
            mem=options.mem,
            interfaces=options.interfaces or ("vcan0",),
            stream=True,
            cache=cache,
        )
    except subprocess.TimeoutExpired as timeout:
        print(f"hil.guest: timed out after {timeout.timeout} s", file=sys.stderr)
        return EXIT_TIMEOUT
    except (GuestError, GuestCacheError) as failure:
        print(f"hil.guest: {failure}", file=sys.stderr)
        return EXIT_GUEST_FAILED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    return done.returncode if done.returncode >= 0 else 128 - done.returncode


if __name__ == "__main__":
    sys.exit(main())
