"""Provision a virtual CAN bus for HIL runs, or say that the User-Mode Linux guest will be used.

  flexarm vcan up     uses an existing interface, or creates it with ip link where the kernel
                      has CAN and this process may (it then stays until ip link delete);
                      where the kernel has no CAN it prepares the UML guest (downloads Debian's
                      user-mode-linux into the cache on first use) and says that HIL runs will
                      happen inside it, where vcan0 exists
  flexarm vcan run -- CMD ...
                      runs CMD where the bus is: here, or inside a fresh guest (its output
                      streamed, its exit status returned)

examples:
  flexarm vcan up
  flexarm vcan up --channel vcan1
  flexarm vcan run -- ip -details link show vcan0
  flexarm vcan run -- candump -n 10 vcan0
"""

from __future__ import annotations

import argparse
import subprocess
import sys

from ..bus import choose_bus, delete_interface
from .main import EXIT_FAILED, EXIT_OK, UserError

HELP = "provision vcan0 (native, ip link, or the User-Mode Linux guest); run a command on it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    up = actions.add_parser("up", help="use or create the interface, else prepare the guest")
    up.add_argument("--channel", default="vcan0", help="interface name (default: %(default)s)")
    up.add_argument("--no-create", action="store_true",
                    help="never run ip link add; only report what is there")
    run_cmd = actions.add_parser("run", help="run a command where the bus is")
    run_cmd.add_argument("--channel", default="vcan0",
                         help="interface the command needs (default: %(default)s)")
    run_cmd.add_argument("--timeout", type=float, default=None, metavar="S",
                         help="give up after this many seconds")
    run_cmd.add_argument("command", nargs=argparse.REMAINDER,
                         help="the command, after --")


def run(args) -> int:
    if args.action == "up":
        return up(args.channel, create=not args.no_create)
    command = list(args.command)
    if command[:1] == ["--"]:
        command = command[1:]
    if not command:
        raise UserError("vcan run: give the command after --, e.g. flexarm vcan run -- ip link")
    return run_command(command, args.channel, args.timeout)


def up(channel: str, *, create: bool = True) -> int:
    choice = choose_bus(channel, allow_create=create)
    if choice.path == "native":
        print(f"{channel}: ready ({choice.reason}); flexarm hil will use it")
        return EXIT_OK
    if choice.path == "ip-link":
        print(f"{channel}: created with ip link ({choice.reason}); it stays until "
              f"'ip link delete dev {channel}'; flexarm hil will use it")
        return EXIT_OK
    from hil.guest import GuestCacheError, ensure_cache

    print(f"{channel}: not available here ({choice.reason})")
    try:
        cache = ensure_cache(log=lambda line: print(f"flexarm vcan: {line}", file=sys.stderr,
                                                    flush=True))
    except GuestCacheError as error:
        print(f"flexarm vcan: the User-Mode Linux guest cannot be prepared: {error}",
              file=sys.stderr)
        return EXIT_FAILED
    print(f"the User-Mode Linux guest will be used: it has real SocketCAN and its own {channel} "
          f"(kernel and modules cached in {cache.directory})")
    print("flexarm hil runs inside it by itself; run any command there with: "
          "flexarm vcan run -- CMD")
    return EXIT_OK


def run_command(command: list[str], channel: str, timeout: float | None) -> int:
    """Runs ``command`` where ``channel`` exists; its output streamed, its exit status back."""
    choice = choose_bus(channel)
    try:
        if choice.path == "uml":
            from hil.guest import run_in_guest

            print(f"flexarm vcan: {choice.describe()}", file=sys.stderr)
            done = run_in_guest(command, timeout=timeout, stream=True, interfaces=(channel,))
            code = done.returncode
        else:
            try:
                code = subprocess.run(command, timeout=timeout, check=False).returncode
            except FileNotFoundError as error:
                raise UserError(f"vcan run: {command[0]}: not found") from error
    except subprocess.TimeoutExpired:
        print(f"flexarm vcan: {command[0]} did not end within {timeout:g} s", file=sys.stderr)
        return EXIT_FAILED
    finally:
        if choice.path == "ip-link":
            delete_interface(channel)
    return code if code >= 0 else 128 - code


if __name__ == "__main__":
    from .hil import standalone_main

    sys.exit(standalone_main("vcan"))
