"""The emulated board on a CAN bus: its bxCAN's frames to and from a python-can interface.

:class:`BoardNode` is the board seen from the bus: :meth:`BoardNode.handle` gives it the
frames the bus carried (each offered to the bxCAN model in order: acceptance filter, FIFO0,
the receive interrupt) and returns the frames its mailboxes put on the bus.  Time:

- lockstep (``lockstep=True``; the firmware's ``firmware_options.lockstep`` is then set
  too): one SysTick period passes after every control step the firmware answered, i.e.
  whenever its main loop's step counter ``g_steps`` (read from RAM at the address the
  image's symbol table gives) moved, so simulated time is the step index, as the host
  build's ``--lockstep`` has it; a HELLO's answer or any other frame moves no time, and a
  plant that falls silent stops time.  Deterministic.
- wall clock: one SysTick period every ``period`` seconds of wall time (:meth:`run_bus`).

:func:`run_bus` is the process ``python -m hil.board`` runs: it prints ``READY ...`` when it
listens and ``STOPPED ...`` when it ends (SIGTERM or SIGINT), the same lines as the host
firmware, writes the firmware's safe-state entries and recoveries on stderr as the host
firmware does, and at the end writes the instructions executed per SysTick period to a
JSON file (``--stats``).
"""

from __future__ import annotations

import gc
import json
import signal
import sys
import time
from pathlib import Path

import can

from reference.fixed.retain import VERDICTS

from ..firmware import DEFAULT_RECOVER_AFTER
from .board import Board, BoardError
from .nodes import open_link
from .peripherals import Frame

PERIOD_S = 0.005
WAIT_S = 0.1  # longest wait for a frame before looking at a stop request again


def to_frame(message: can.Message) -> Frame:
    return Frame(message.arbitration_id, message.is_extended_id, message.is_remote_frame,
                 message.dlc, bytes(message.data[: message.dlc]))


def to_message(frame: Frame, channel: str | None = None) -> can.Message:
    return can.Message(arbitration_id=frame.can_id, is_extended_id=frame.extended,
                       is_remote_frame=frame.remote, dlc=frame.dlc, data=frame.data,
                       channel=channel, check=False)


class BoardNode:
    """The board ``elf`` as a node: frames in, frames out, SysTick periods counted."""

    def __init__(self, elf: str | Path, *, lockstep: bool = True,
                 recover_after: int = DEFAULT_RECOVER_AFTER, sram_file: Path | None = None):
        self.lockstep = lockstep
        self.board = Board(elf, {"firmware_options": [int(lockstep), recover_after]},
                           sram_file=sram_file)
        self.board.run()  # reset to the main loop's first WFI
        if self.board.halted:
            raise BoardError(self.board.halted)
        self.boot_instructions = self.board.instructions
        self.board.period_start = self.board.instructions
        self.frames_in = 0
        self.frames_out = 0
        self._steps_at = self.board.image.address("g_steps")  # the main loop's step counter
        self.steps_answered = self.board.word(self._steps_at)
        self._seen = {"g_safe_entries": 0, "g_recoveries": 0}

    def handle(self, frames: list[Frame]) -> list[Frame]:
        """The frames the bus carried, in order; the frames the board sent in answer.

        They reach FIFO0 in groups of at most its depth (3), the core running after each
        group; in lockstep a group after which the firmware's ``g_steps`` moved (a step
        answered) ends a SysTick period, whose interrupt the core takes when it next runs,
        before the next frames (the main loop looks at the tick before the ring).  As a step
        has at least 3 input frames (N + M + N), a group completes at most one step, so
        every answered step is followed by its own period, as in the host build's
        --lockstep."""
        out: list[Frame] = []
        for start in range(0, len(frames), self.board.can.FIFO_DEPTH):
            group = frames[start:start + self.board.can.FIFO_DEPTH]
            self.frames_in += len(group)
            self.board.deliver(group)
            out += self.board.can.transmit_pending()
            steps = self.board.word(self._steps_at)
            if steps != self.steps_answered:
                self.steps_answered = steps
                if self.lockstep:
                    self.board.advance_period()  # a step answered: taken at the next run
        self.frames_out += len(out)
        return out

    def settle(self) -> list[Frame]:
        """Runs the core until idle (a SysTick still pending is taken); what it sent."""
        self.board.run()
        return self.board.can.transmit_pending()

    def tick(self) -> list[Frame]:
        """One SysTick period passes; the frames the firmware sent for it."""
        self.board.advance_period()
        self.board.run()
        if self.board.halted:
            raise BoardError(self.board.halted)
        return self.board.can.transmit_pending()

    def counter(self, name: str) -> int:
        return self.board.word(self.board.image.address(name))

    def report_transitions(self, stream=sys.stderr) -> None:
        """Lines on stderr when the firmware entered or left SAFE_STATE (as the host's)."""
        for name, line in (("g_safe_entries", "firmware: SAFE_STATE after missing periods"),
                           ("g_recoveries", "firmware: recovered after healthy steps, "
                                            "controller re-initialised")):
            now = self.counter(name)
            for _ in range(now - self._seen[name]):
                print(f"{line} (board period {len(self.board.periods)})", file=stream,
                      flush=True)
            self._seen[name] = now

    def stopped_fields(self, io_calls: int, send_errors: int) -> dict[str, int]:
        return {"steps": self.counter("g_steps"), "fault": self.board.read_u8("g_fault_seen"),
                "send_errors": send_errors + self.counter("g_unsent_frames"),
                "safe_entries": self.counter("g_safe_entries"),
                "recoveries": self.counter("g_recoveries"), "overruns": self.board.can.overruns,
                "io_calls": io_calls, "sensor_faults": self.counter("g_sensor_faults"),
                "retained": self.retained()}

    def retained(self) -> str:
        """What the controller started from (the firmware's g_retain_verdict, retain.h)."""
        if "g_retain_verdict" not in self.board.image.symbols:
            return "no-storage"
        verdict = self.counter("g_retain_verdict")
        return VERDICTS[verdict] if verdict < len(VERDICTS) else "unknown"

    def stats(self) -> dict:
        """Instructions per SysTick period (interrupts, driver and main loop included)."""
        b = self.board
        return {"elf": str(b.elf), "boot_instructions": self.boot_instructions,
                "instructions_per_period": list(b.periods),
                "exceptions_taken": {str(k): v for k, v in b.exceptions_taken.items()},
                "frames_in": self.frames_in, "frames_out": self.frames_out,
                "bxcan": {"accepted": b.can.accepted, "filtered": b.can.rejected,
                          "overruns": b.can.overruns, "fifo1_dropped": b.can.fifo1_dropped},
                "unmodelled_accesses": {p.name: dict(p.unmodelled) for p in b.peripherals
                                        if p.unmodelled}}


def run_bus(elf: Path, *, interface: str = "socketcan", channel: str = "vcan0",
            bitrate: int | None = None, lockstep: bool = True,
            recover_after: int = DEFAULT_RECOVER_AFTER,
            stats_path: Path | None = None, sram_file: Path | None = None) -> int:
    """Runs the board on the bus until SIGTERM or SIGINT; the exit status."""
    stop = []  # set by SIGTERM or SIGINT; the loop looks at it after every wait (<= 0.1 s)
    for number in (signal.SIGTERM, signal.SIGINT):
        signal.signal(number, lambda _signum, _frame: stop.append(True))
    try:
        node = BoardNode(elf, lockstep=lockstep, recover_after=recover_after,
                         sram_file=sram_file)
    except (BoardError, OSError) as error:
        print(f"board: {error}", file=sys.stderr)
        return 1
    kwargs = {"bitrate": bitrate} if bitrate else {}
    send_errors = 0
    try:
        bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False,
                      **kwargs)
    except (can.CanError, OSError, ValueError) as error:
        print(f"board: cannot open {interface} {channel}: {error}", file=sys.stderr)
        return 1
    link = open_link(bus, channel)
    code = 0
    print(f"READY interface={channel} backend={interface} target=cortex-m4 "
          f"elf={Path(elf).name} lockstep={int(lockstep)} period_us={int(PERIOD_S * 1e6)} "
          f"recover_after={recover_after}", flush=True)
    next_tick = time.monotonic() + PERIOD_S
    gc.freeze()  # what exists now is never collected; no collection pauses while running
    gc.disable()
    try:
        while not stop:
            timeout = WAIT_S if lockstep else max(0.0, next_tick - time.monotonic())
            out = node.handle([to_frame(m) for m in link.receive(timeout)
                               if not m.is_error_frame])
            if not lockstep and time.monotonic() >= next_tick:
                out += node.tick()
                next_tick += PERIOD_S
                if time.monotonic() >= next_tick:  # this process fell a period behind
                    next_tick = time.monotonic() + PERIOD_S
            if out:
                try:
                    link.send([to_message(frame, channel) for frame in out])
                except can.CanError as error:
                    send_errors += len(out)
                    print(f"board: {error}", file=sys.stderr, flush=True)
            node.report_transitions()
    except BoardError as error:
        print(f"board: {error}", file=sys.stderr, flush=True)
        code = 1
    finally:
        try:
            node.settle()  # the last period's SysTick, as the host ticks after each step
        except BoardError as error:
            print(f"board: {error}", file=sys.stderr, flush=True)
        bus.shutdown()
        if stats_path is not None:
            Path(stats_path).write_text(json.dumps(node.stats(), indent=1) + "\n")
        fields = node.stopped_fields(link.system_calls, send_errors)
        print("STOPPED " + " ".join(f"{k}={v}" for k, v in fields.items()), flush=True)
    return code
