"""Starting and stopping the generated host firmware as a process bound to a CAN interface.

:class:`FirmwareProcess` runs ``build/firmware --interface IF [--lockstep] [--period-us US]
[--recover-after N] [--retain RUN_DIR/NAME.retain]`` with its stdout and stderr in files of
the run folder (``firmware.stdout``, ``firmware.stderr``), waits for its ``READY ...`` line
(the readiness handshake, with a timeout), and stops it with SIGTERM, then SIGKILL if it
does not end in time. It is a context manager: on any error, and on Ctrl-C, the process is
stopped before the exception goes on; the child also gets SIGKILL if this process dies
(``PR_SET_PDEATHSIG``), so nothing is ever left running. :meth:`FirmwareProcess.halt` ends a
run mid-session (SIGTERM, or SIGKILL as a crash would) so that the same object can start the
firmware again (fault injection: a restart), keeping the ended run's output files and
description.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from codegen.safe_state import DEFAULT_RECOVER_AFTER, SAFE_RAMP_PERIODS  # noqa: F401 (re-exported)
from reference.errors import RunFailedError

READY_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 3.0
POLL_S = 0.002
PR_SET_PDEATHSIG = 1
DEFAULT_PERIOD_US = 5000


class FirmwareError(RunFailedError):
    """The firmware could not be started, did not become ready, or ended on its own."""


def firmware_executable(folder: str | os.PathLike[str]) -> Path:
    """``folder/build/firmware`` of a generated and built host folder, or FileNotFoundError."""
    path = Path(folder) / "build" / "firmware"
    if not path.is_file() or not os.access(path, os.X_OK):
        raise FileNotFoundError(f"{path}: no firmware executable (flexarm generate --target host "
                                f"then flexarm build)")
    return path


def parse_fields(line: str) -> dict[str, str]:
    """``'READY interface=vcan0 n=2'`` -> ``{'interface': 'vcan0', 'n': '2'}``."""
    return dict(word.split("=", 1) for word in line.split()[1:] if "=" in word)


try:
    _LIBC: ctypes.CDLL | None = ctypes.CDLL(None, use_errno=True)
except OSError:  # pragma: no cover - every Linux has a libc
    _LIBC = None


def _die_with_parent() -> None:
    """Runs in the child between fork and exec: SIGKILL when this process dies."""
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)


def _die_with_parent_batch() -> None:
    """As :func:`_die_with_parent`, and SCHED_BATCH (see :attr:`FirmwareProcess.batch`)."""
    _die_with_parent()
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except OSError:
        pass


@contextmanager
def batch_scheduling(enabled: bool = True) -> Iterator[None]:
    """This thread under SCHED_BATCH for the block (woken tasks do not preempt it), then back.

    Lockstep runs use it on both sides: the plant sends a step's frames without being
    preempted at each one by the firmware, which then reads them all and answers: two context
    switches per step instead of one per frame (it matters most in the UML guest, where a
    switch costs tens of microseconds).
    """
    if not enabled:
        yield
        return
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except OSError:
        yield
        return
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


@dataclass
class FirmwareProcess:
    """One run of the firmware; ``with FirmwareProcess(...) as fw:`` starts and stops it."""

    executable: Path
    channel: str
    run_dir: Path
    lockstep: bool = True
    period_us: int = DEFAULT_PERIOD_US
    recover_after: int = DEFAULT_RECOVER_AFTER
    ready_timeout_s: float = READY_TIMEOUT_S
    stop_timeout_s: float = STOP_TIMEOUT_S
    name: str = "firmware"
    #: run under SCHED_BATCH (lockstep throughput; see :func:`batch_scheduling`)
    batch: bool = False
    #: keep the controller's learning state across a restart in :attr:`retain_path`
    #: (``--retain``): the first start removes it (a power-on), a restart finds what the
    #: last run wrote (as a board's .noinit RAM after a reset)
    retain: bool = True
    process: subprocess.Popen | None = field(default=None, init=False, repr=False)
    ready: dict[str, str] = field(default_factory=dict, init=False)
    stopped: dict[str, str] = field(default_factory=dict, init=False)
    returncode: int | None = field(default=None, init=False)
    killed: bool = field(default=False, init=False)
    #: earlier runs of this firmware in the same session (:meth:`halt`), oldest first
    previous: list[dict] = field(default_factory=list, init=False)

    @property
    def stdout_path(self) -> Path:
        return self.run_dir / f"{self.name}.stdout"

    @property
    def stderr_path(self) -> Path:
        return self.run_dir / f"{self.name}.stderr"

    @property
    def retain_path(self) -> Path:
        """The retained-state file of this firmware (``--retain``)."""
        return self.run_dir / f"{self.name}.retain"

    def retain_args(self) -> list[str]:
        return ["--retain", str(self.retain_path)] if self.retain else []

    def command(self) -> list[str]:
        argv = [str(self.executable), "--interface", self.channel,
                "--period-us", str(self.period_us), "--recover-after", str(self.recover_after),
                *self.retain_args()]
        if self.lockstep:
            argv.append("--lockstep")
        return argv

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self) -> FirmwareProcess:
        """Starts the process and waits for its READY line; raises FirmwareError otherwise."""
        if self.process is not None:
            raise FirmwareError(f"{self.executable}: already started")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if not self.previous:        # a power-on: nothing retained
            self.retain_path.unlink(missing_ok=True)
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            try:
                self.process = subprocess.Popen(
                    self.command(), stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                    start_new_session=True,  # Ctrl-C reaches us, and we stop it in order
                    preexec_fn=_die_with_parent_batch if self.batch else _die_with_parent)
            except OSError as error:
                raise FirmwareError(f"{self.executable}: cannot start: {error}") from error
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_ready(self) -> None:
        give_up = time.monotonic() + self.ready_timeout_s
        while True:
            line = self._first_line("READY")
            if line is not None:
                self.ready = parse_fields(line)
                return
            code = self.process.poll()
            if code is not None:
                raise FirmwareError(
                    f"{self.executable} ended with status {code} before READY: "
                    f"{self.stderr_tail() or '(no output)'} (see {self.stderr_path})")
            if time.monotonic() > give_up:
                raise FirmwareError(
                    f"{self.executable}: no READY line within {self.ready_timeout_s:g} s "
                    f"(see {self.stdout_path}, {self.stderr_path})")
            time.sleep(POLL_S)

    def _first_line(self, keyword: str) -> str | None:
        try:
            text = self.stdout_path.read_text(errors="replace")
        except OSError:
            return None
        for line in text.splitlines():
            if line.startswith(keyword + " ") or line == keyword:
                return line
        return None

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def stop(self) -> int | None:
        """SIGTERM, wait ``stop_timeout_s``, then SIGKILL; returns the exit status."""
        process = self.process
        if process is None:
            return None
        if process.poll() is None:
            try:
                process.send_signal(signal.SIGCONT)  # a stopped process cannot act on SIGTERM
                process.terminate()
                process.wait(self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.killed = True
                process.kill()
                process.wait()
            except ProcessLookupError:
                pass
        self.returncode = process.returncode
        line = self._first_line("STOPPED")
        self.stopped = parse_fields(line) if line else {}
        return self.returncode

    def halt(self, how: str = "term") -> dict:
        """Ends this run mid-session (``"term"``: SIGTERM, as at the end of a session;
        ``"kill"``: SIGKILL, as a crash or a power cut would) so that :meth:`start` can start
        the firmware again.  The ended run's output files are renamed ``NAME.K.stdout`` and
        ``NAME.K.stderr`` (K = 0, 1, ...), its :meth:`describe` is appended to ``previous``
        and returned."""
        if how not in ("term", "kill"):
            raise ValueError(f"how: {how!r} is not 'term' or 'kill'")
        if self.process is None:
            raise FirmwareError(f"{self.executable}: not running")
        if how == "kill" and self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.stop()
        index = len(self.previous)
        ended = self.describe()
        for key, path in (("stdout", self.stdout_path), ("stderr", self.stderr_path)):
            kept = path.with_name(f"{self.name}.{index}.{key}")
            path.replace(kept)
            ended[key] = kept.name
        ended["halted"] = how
        ended.pop("previous", None)
        self.previous.append(ended)
        self.process, self.ready, self.stopped = None, {}, {}
        self.returncode, self.killed = None, False
        return ended

    def stderr_tail(self, lines: int = 5) -> str:
        try:
            text = self.stderr_path.read_text(errors="replace").strip()
        except OSError:
            return ""
        return " | ".join(text.splitlines()[-lines:])

    def describe(self) -> dict:
        """For summary.json: the command, the READY and STOPPED fields, the exit status."""
        described = {"command": self.command(), "ready": self.ready, "stopped": self.stopped,
                     "returncode": self.returncode, "killed": self.killed,
                     "stdout": self.stdout_path.name, "stderr": self.stderr_path.name}
        if self.previous:
            described["previous"] = list(self.previous)
        return described

    def __enter__(self) -> FirmwareProcess:
        return self.start()

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.stop()
