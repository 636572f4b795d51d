"""``python -m hil.board``: the emulated STM32F405 running a firmware ELF on a CAN bus.

examples:
  python -m hil.board --elf out/fw-m4/build/firmware.elf --lockstep
  python -m hil.board --elf firmware.elf --interface socketcan --channel vcan0 --stats board.json
  python -m hil.board --elf firmware.elf --lockstep --retain /dev/shm/board.sram

Prints READY when it listens and STOPPED when it ends (SIGTERM, SIGINT); exit 0, 1 when the
board or the bus failed, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..firmware import DEFAULT_RECOVER_AFTER
from .bridge import run_bus


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.board", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--elf", type=Path, required=True, help="the Cortex-M4 firmware.elf")
    parser.add_argument("--interface", default="socketcan", help="python-can interface")
    parser.add_argument("--channel", default="vcan0", help="python-can channel")
    parser.add_argument("--bitrate", type=int, default=None, help="bit/s, where it applies")
    parser.add_argument("--lockstep", action="store_true",
                        help="one SysTick period per answered step (else the wall clock)")
    parser.add_argument("--recover-after", type=int, default=DEFAULT_RECOVER_AFTER,
                        metavar="STEPS",
                        help="firmware option: healthy steps that end SAFE_STATE, 0 latched")
    parser.add_argument("--stats", type=Path, default=None,
                        help="write instructions per period and counters here at the end")
    parser.add_argument("--retain", type=Path, default=None, metavar="PATH",
                        help="the SRAM as this file (mapped): what the firmware leaves in it "
                             "(its .noinit retained state) survives this process as SRAM "
                             "survives a reset; a new file is a power-on (default: none, "
                             "SRAM zeroed at start)")
    args = parser.parse_args(argv)
    if not args.elf.is_file():
        print(f"python -m hil.board: --elf {args.elf}: no such file", file=sys.stderr)
        return 2
    if not 0 <= args.recover_after <= 65535:
        print(f"python -m hil.board: --recover-after must be in 0..65535, got "
              f"{args.recover_after}", file=sys.stderr)
        return 2
    return run_bus(args.elf, interface=args.interface, channel=args.channel,
                   bitrate=args.bitrate, lockstep=args.lockstep,
                   recover_after=args.recover_after, stats_path=args.stats,
                   sram_file=args.retain)


if __name__ == "__main__":
    sys.exit(main())
