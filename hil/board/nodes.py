"""The nodes ``flexarm hil`` talks to besides the host process, and the links to any adapter.

- :class:`BoardProcess`: the emulated STM32F405 running a Cortex-M4 ``firmware.elf``, as a
  process of its own (``python -m hil.board``) on the bus; the same lifecycle, READY and
  STOPPED lines as :class:`hil.firmware.FirmwareProcess`, so a session (and fault injection,
  restarts included) runs it unchanged.
- :class:`ExternalNode`: a node the tester did not start (a real board behind an adapter, or
  a board started elsewhere); nothing to start or stop, only the bus in common.
- :func:`open_link`: batched SocketCAN I/O (:class:`hil.link.FrameLink`) or, on any other
  python-can interface (pcan, kvaser, slcan, gs_usb, ...), :class:`AdapterLink`.
- :func:`check_node_configuration`: whether the node's status pages say it was built for the
  tester's configuration (the one place to switch to the 32-bit configuration digest).
"""

from __future__ import annotations

import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path

import can

from hil.firmware import DEFAULT_RECOVER_AFTER, FirmwareError, FirmwareProcess

TARGETS = ("host", "cortex-m4")
NODES = ("start", "external")
SYSCLK_HZ = 168_000_000
PERIOD_S = 0.005
BOARD_READY_TIMEOUT_S = 60.0  # python, unicorn and python-can start (seconds in the guest)
STATS_FILE = "board.json"


@dataclass
class BoardProcess(FirmwareProcess):
    """``python -m hil.board --elf EXECUTABLE ...``: the emulated board as the node."""

    interface: str = "socketcan"
    bitrate: int | None = None
    ready_timeout_s: float = BOARD_READY_TIMEOUT_S

    @property
    def stats_path(self) -> Path:
        return self.run_dir / STATS_FILE

    def command(self) -> list[str]:
        argv = [sys.executable, "-m", "hil.board", "--elf", str(self.executable),
                "--interface", self.interface, "--channel", self.channel,
                "--recover-after", str(self.recover_after), "--stats", str(self.stats_path),
                *self.retain_args()]
        if self.bitrate:
            argv += ["--bitrate", str(self.bitrate)]
        if self.lockstep:
            argv.append("--lockstep")
        return argv


@dataclass
class ExternalNode:
    """A node on the bus that the tester neither starts nor stops (the FirmwareProcess
    interface that a session uses, doing nothing)."""

    executable: Path | None
    channel: str
    run_dir: Path
    lockstep: bool = True
    period_us: int = 5000
    recover_after: int = DEFAULT_RECOVER_AFTER
    batch: bool = False
    interface: str = "socketcan"
    process: None = None
    ready: dict = field(default_factory=dict)
    stopped: dict = field(default_factory=dict)
    returncode: int | None = None
    killed: bool = False
    previous: list = field(default_factory=list)

    def start(self) -> ExternalNode:
        self.ready = {"node": "external", "interface": self.interface, "channel": self.channel}
        return self

    def stop(self) -> None:
        return None

    def alive(self) -> bool:
        return True

    def halt(self, how: str = "term") -> dict:
        raise FirmwareError("an external node cannot be stopped or restarted by the tester "
                            "(restart faults need a node the tester starts)")

    def stderr_tail(self, lines: int = 5) -> str:
        return ""

    def describe(self) -> dict:
        return {"node": "external", "interface": self.interface, "channel": self.channel,
                "ready": self.ready, "stopped": {}, "returncode": None}

    def __enter__(self) -> ExternalNode:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def node_factory(target: str, node: str, interface: str = "socketcan",
                 bitrate: int | None = None):
    """What ``run_session`` starts (its ``node`` argument) for ``--target`` and ``--node``."""
    if node == "external":
        return lambda executable, channel, run_dir, **kw: ExternalNode(
            executable, channel, run_dir, interface=interface, **kw)
    if target == "cortex-m4":
        return lambda executable, channel, run_dir, **kw: BoardProcess(
            executable, channel, run_dir, interface=interface, bitrate=bitrate, **kw)
    return FirmwareProcess


def executable_of(folder: Path, target: str) -> Path:
    """The node's image in a built firmware folder."""
    return folder / "build" / ("firmware.elf" if target == "cortex-m4" else "firmware")


# ---------------------------------------------------------------------------------------------
# links


class AdapterLink:
    """:class:`hil.link.FrameLink`'s interface on any python-can bus: one ``send`` per frame,
    ``recv`` until the queue is empty; ``system_calls`` counts the python-can calls."""

    def __init__(self, bus: can.BusABC, channel: str):
        self.bus = bus
        self.channel = channel
        self.system_calls = 0

    def send(self, messages) -> None:
        for message in messages:
            self.system_calls += 1
            self.bus.send(message)

    def receive(self, timeout: float | None, *, precise: bool = False) -> list[can.Message]:
        messages = []
        self.system_calls += 1
        message = self.bus.recv(max(timeout, 0.0) if timeout is not None else None)
        while message is not None:
            messages.append(message)
            self.system_calls += 1
            message = self.bus.recv(0.0)
        return messages


def open_link(bus: can.BusABC, channel: str):
    """Batched system calls where the bus is SocketCAN, python-can's calls elsewhere."""
    if type(bus).__name__ == "SocketcanBus":
        from hil.link import FrameLink

        return FrameLink(bus, channel)
    return AdapterLink(bus, channel)


# ---------------------------------------------------------------------------------------------
# configuration check and the board's figures

#: the status fields that say what a node was built for (pages REJ_STEP and CONFIG).
#: TODO(bus helper's 32-bit configuration digest): compare the digest here instead.
CONFIGURATION_FIELDS = ("config_digest", "n", "m", "endpoint_frac", "torque_frac")


def check_node_configuration(status: dict, protocol) -> dict:
    """Whether the node's last status pages (IDENTITY: the 32-bit configuration digest of arm,
    plan and protocol; CONFIG: sizes and formats; CONSTANTS: the digest of its constants, when
    ``protocol`` knows it) match ``protocol``: ``{"checked", "matches",
    "fields", "differs"}`` (``checked`` False when those pages never arrived). The start-up
    exchange already refuses a node of another digest (``codegen.protocol.check_peer_digest``);
    this is the record of what the node said it is."""
    want = {"config_digest": protocol.config_digest, "n": protocol.n, "m": protocol.m,
            "endpoint_frac": protocol.endpoint_frac, "torque_frac": protocol.torque_frac}
    if protocol.constants_digest:  # page CONSTANTS: the digest of the node's constants
        want["constants_digest"] = protocol.constants_digest
    seen = {k: status[k] for k in (*CONFIGURATION_FIELDS, "constants_digest")
            if k in status and k in want}
    differs = {k: {"node": seen[k], "tester": want[k]} for k in seen if seen[k] != want[k]}
    return {"checked": len(seen) == len(want), "matches": not differs and len(seen) == len(want),
            "fields": seen, "differs": differs}


def board_figures(stats_path: Path, steps: int, clock_hz: int = SYSCLK_HZ,
                  mode: str = "lockstep") -> dict | None:
    """Instructions per control step on the board (from its live run) and the worst case's
    share of the period; None when the board wrote no statistics.  In lockstep a SysTick
    period is one answered step; on the wall clock (``mode="realtime"``) the figures are
    per period of 5 ms, with or without a step in it."""
    import json

    if not stats_path.is_file():
        return None
    stats = json.loads(stats_path.read_text())
    periods = stats["instructions_per_period"]
    per_step = periods[:steps] if mode == "lockstep" else periods
    if not per_step:
        return None
    budget = round(clock_hz * PERIOD_S)
    return {"instructions_per_step": {"min": min(per_step),
                                      "median": statistics.median(per_step),
                                      "max": max(per_step), "steps": len(per_step),
                                      "per": ("answered step (one SysTick period each)"
                                              if mode == "lockstep" else
                                              "SysTick period of the wall clock"),
                                      "what": "every instruction the core executed in the "
                                              "control period: SysTick and CAN1_RX0 entries, "
                                              "driver, main loop, ctrl_step, transmission"},
            "clock_hz": clock_hz, "period_cycles": budget,
            "worst_share_of_period": round(max(per_step) / budget, 5),
            "cycle_model": "model, not measured: 1 cycle per instruction (the ART accelerator "
                           "hides the 5 flash wait states on sequential code; branches, "
                           "loads and multiplies cost more on the real core)",
            "boot_instructions": stats["boot_instructions"],
            "exceptions_taken": stats["exceptions_taken"], "bxcan": stats["bxcan"],
            "unmodelled_accesses": stats["unmodelled_accesses"]}
