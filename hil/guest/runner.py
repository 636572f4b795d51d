"""Runs one command inside a User-Mode Linux guest that has a real SocketCAN ``vcan0``.

The guest's root is the host's ``/`` (hostfs), so the venv, the repo and the
built firmware are all there under the same paths; only ``/proc``, ``/sys``,
``/dev`` and ``/run`` are the guest's own.  The guest has its own kernel and
network stack: ``lo`` and the requested vcan interfaces, no outside network.
Each call boots a fresh guest (about a second) in its own run directory, so
several guests can run side by side, each with a private ``vcan0``.

The command's stdin is ``/dev/null``; its stdout and stderr come back as
bytes (or text), and can also be copied live to this process's own streams.
"""

from __future__ import annotations

import codecs
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO

from reference.errors import RunFailedError

from .cache import CACHE_ROOT_ENV, GuestCache, cache_root, ensure_cache

RUNS_DIR_NAME = "runs"
RUN_PREFIX = "run-"
POLL_SECONDS = 0.01
STREAM_EVERY_SECONDS = 0.1
KILL_GRACE_SECONDS = 5.0
CONSOLE_TAIL_BYTES = 4000

# Mounted afresh inside the guest: host paths below them are not visible there.
GUEST_OWN_MOUNTS = (Path("/proc"), Path("/sys"), Path("/dev"), Path("/run"))
MEMORY_FILE_DIRS = (Path("/dev/shm"),)
MEM_PATTERN = re.compile(r"^(\d+)([KMG]?)$")


class GuestError(RunFailedError):
    """The guest could not run the command: it failed to boot, or its init failed."""


def _say_building(line: str) -> None:
    """First use only: what building the guest cache is doing (it takes tens of seconds)."""
    print(f"uml guest (first use, building {cache_root()}): {line}", file=sys.stderr,
          flush=True)


def run_in_guest(
    argv: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike[str] | None = None,
    timeout: float | None = None,
    mem: str = "1024M",
    interfaces: Sequence[str] = ("vcan0",),
    stream: bool = False,
    text: bool = False,
    cache: GuestCache | None = None,
) -> subprocess.CompletedProcess:
    """Boots a guest, runs ``argv`` in it and returns how it ended.

    ``env`` and ``cwd`` default to this process's.  ``returncode`` is the
    command's exit status, or minus the signal that killed it, as with
    :func:`subprocess.run`.  ``stream`` also copies the command's output live
    to ``sys.stdout`` and ``sys.stderr``.  On ``timeout`` (seconds, for the
    whole boot-run-power-off round trip) raises :class:`subprocess.TimeoutExpired`
    carrying the output so far.  On a timeout, an exception or Ctrl-C every
    host process of the guest is killed; the run directory is always removed.
    """
    command = [os.fspath(arg) for arg in argv]
    if not command:
        raise ValueError("run_in_guest needs a command")
    environment = dict(os.environ if env is None else env)
    directory = Path(os.getcwd() if cwd is None else cwd).absolute()
    if _hidden_in_guest(directory):
        hidden = ", ".join(map(str, GUEST_OWN_MOUNTS))
        raise ValueError(f"{directory} is not visible in the guest, which mounts its own {hidden}")
    memory_bytes = _parse_mem(mem)
    cache = cache or ensure_cache(log=_say_building)

    runs = cache_root() / RUNS_DIR_NAME
    runs.mkdir(parents=True, exist_ok=True)
    _remove_abandoned_runs(runs)
    run_dir = Path(tempfile.mkdtemp(prefix=f"{RUN_PREFIX}{os.getpid()}-", dir=runs))
    try:
        _check_kernel_cmdline_paths(cache.init, run_dir)
        _write_request(run_dir, cache, command, environment, directory, interfaces)
        process, console = _boot(cache, run_dir, mem, memory_bytes)
        with console:
            try:
                _wait(process, run_dir, command, timeout, stream)
            finally:
                _kill_process_group(process, run_dir.name)
            return _result(run_dir, command, process.returncode, text)
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)


def _hidden_in_guest(path: Path) -> bool:
    return any(path == mount or mount in path.parents for mount in GUEST_OWN_MOUNTS)


def _parse_mem(mem: str) -> int:
    match = MEM_PATTERN.match(mem)
    if match is None:
        raise ValueError(f"mem must look like 1024M, 2G or 524288K, not {mem!r}")
    number, unit = match.groups()
    return int(number) * 1024 ** " KMG".index(unit or " ")


def _check_kernel_cmdline_paths(*paths: Path) -> None:
    for path in paths:
        if any(character.isspace() for character in str(path)) or _hidden_in_guest(path):
            raise GuestError(
                f"{path} cannot go on the UML kernel command line (whitespace, or hidden "
                f"in the guest): point {CACHE_ROOT_ENV} somewhere else"
            )


def _remove_abandoned_runs(runs: Path) -> None:
    """Cleans up after callers that were killed: their guests' leftovers, their run dirs.

    linux.uml dies with its caller (see :func:`_boot`), but its helper
    processes can outlive it; they are found by the ``umid=`` in their
    command line, which names the run dir.
    """
    for run_dir in runs.glob(RUN_PREFIX + "*"):
        owner = run_dir.name[len(RUN_PREFIX) :].split("-", 1)[0]
        if owner.isdigit() and not _process_exists(int(owner)):
            for pid in _live_guest_processes(run_dir.name):
                _kill(pid)
            shutil.rmtree(run_dir, ignore_errors=True)


def _process_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def _live_guest_processes(umid: str) -> list[int]:
    """Host processes of the guest ``umid`` that are still running (zombies do not count)."""
    argument = f"umid={umid}".encode()
    pids = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
            arguments = (proc / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError):
            continue
        if argument in arguments and state not in ("Z", "X"):
            pids.append(int(proc.name))
    return pids


def _write_request(
    run_dir: Path,
    cache: GuestCache,
    command: list[str],
    environment: dict[str, str],
    directory: Path,
    interfaces: Sequence[str],
) -> None:
    """The files guest_init.c reads: lists of NUL-terminated entries."""
    request = run_dir / "request"
    request.mkdir()
    entries = {
        "modules": [str(module) for module in cache.modules],
        "interfaces": list(interfaces),
        "argv": command,
        "env": [f"{name}={value}" for name, value in environment.items()],
        "cwd": [str(directory)],
    }
    for name, values in entries.items():
        encoded = [os.fsencode(value) for value in values]
        if any(b"\0" in value for value in encoded):
            raise ValueError(f"a NUL byte in the guest's {name}")
        (request / name).write_bytes(b"".join(value + b"\0" for value in encoded))
    (run_dir / "stdout").touch()
    (run_dir / "stderr").touch()


def _boot(
    cache: GuestCache, run_dir: Path, mem: str, memory_bytes: int
) -> tuple[subprocess.Popen[bytes], IO[bytes]]:
    """Starts linux.uml in a process group of its own; its console goes to console.log.

    With util-linux's ``setpriv`` at hand linux.uml gets SIGKILL when the thread
    that started it dies, so even a killed caller leaves no guest running.
    """
    uml_dir = run_dir / "uml"
    uml_dir.mkdir()
    kernel_command = [
        str(cache.kernel),
        f"mem={mem}",
        "rootfstype=hostfs",
        "rootflags=/",
        "rw",
        "quiet",
        f"init={cache.init}",
        f"uml_dir={uml_dir}",
        f"umid={run_dir.name}",
        "con=null",
        "ssl=null",
        "con0=null,fd:1",
        "initcall_blacklist=raid6_select_algo",  # a RAID6 speed test: most of the boot time
        "--",  # the rest goes to init's argv; UML appends its own root= and console= here too
        str(run_dir),
    ]
    setpriv = shutil.which("setpriv")  # util-linux: the guest dies with this process
    if setpriv is not None:
        kernel_command[:0] = [setpriv, "--pdeathsig", "KILL", "--"]
    uml_environment = dict(os.environ)
    uml_environment["TMPDIR"] = str(_memory_file_dir(memory_bytes))
    uml_environment["LD_PRELOAD"] = str(cache.shim)
    console = open(run_dir / "console.log", "wb")
    try:
        process = subprocess.Popen(
            kernel_command,
            stdin=subprocess.DEVNULL,
            stdout=console,
            stderr=subprocess.STDOUT,
            env=uml_environment,
            start_new_session=True,
        )
    except BaseException:
        console.close()
        raise
    return process, console


def _memory_file_dir(memory_bytes: int) -> Path:
    """Where UML keeps the guest's memory: RAM (/dev/shm) when it fits and allows exec."""
    for candidate in MEMORY_FILE_DIRS:
        try:
            stats = os.statvfs(candidate)
        except OSError:
            continue
        if not stats.f_flag & os.ST_NOEXEC and stats.f_bavail * stats.f_frsize >= memory_bytes:
            return candidate
    return Path(tempfile.gettempdir())


def _wait(
    process: subprocess.Popen[bytes],
    run_dir: Path,
    command: list[str],
    timeout: float | None,
    stream: bool,
) -> None:
    """Waits for linux.uml to end, without reaping it, so its process group stays ours."""
    started = last_pump = time.monotonic()
    pump = _OutputPump(run_dir) if stream else None
    try:
        while os.waitid(os.P_PID, process.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is None:
            now = time.monotonic()
            if timeout is not None and now >= started + timeout:
                raise subprocess.TimeoutExpired(
                    command,
                    timeout,
                    output=(run_dir / "stdout").read_bytes(),
                    stderr=(run_dir / "stderr").read_bytes(),
                )
            if pump is not None and now - last_pump >= STREAM_EVERY_SECONDS:
                pump.copy_new_output()
                last_pump = now
            time.sleep(POLL_SECONDS)
    finally:
        if pump is not None:
            pump.copy_new_output()
            pump.close()


def _kill_process_group(process: subprocess.Popen[bytes], umid: str) -> None:
    """Kills every host process of the guest and reaps linux.uml itself.

    linux.uml has not been reaped yet, so its pid, which is also the group's
    id, cannot have been reused by anything else.
    """
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()
    give_up = time.monotonic() + KILL_GRACE_SECONDS
    while time.monotonic() < give_up and _live_guest_processes(umid):
        time.sleep(POLL_SECONDS)


def _result(
    run_dir: Path, command: list[str], uml_status: int | None, text: bool
) -> subprocess.CompletedProcess:
    status_file = run_dir / "status"
    status = status_file.read_text().strip() if status_file.exists() else ""
    kind, _, detail = status.partition(" ")
    if kind == "exit":
        returncode = int(detail)
    elif kind == "signal":
        returncode = -int(detail)
    else:
        console = (run_dir / "console.log").read_bytes()[-CONSOLE_TAIL_BYTES:]
        problem = detail if kind == "error" else f"linux.uml ended ({uml_status}) without a status"
        raise GuestError(
            f"the guest could not run {command[0]}: {problem}\n"
            f"--- guest console ---\n{console.decode(errors='replace')}"
        )
    stdout = (run_dir / "stdout").read_bytes()
    stderr = (run_dir / "stderr").read_bytes()
    if text:
        return subprocess.CompletedProcess(
            command, returncode, os.fsdecode(stdout), os.fsdecode(stderr)
        )
    return subprocess.CompletedProcess(command, returncode, stdout, stderr)


class _OutputPump:
    """Copies what the guest command has written so far to this process's stdout/stderr."""

    def __init__(self, run_dir: Path) -> None:
        self._copies = [
            (open(run_dir / "stdout", "rb"), _binary_writer(sys.stdout)),
            (open(run_dir / "stderr", "rb"), _binary_writer(sys.stderr)),
        ]

    def copy_new_output(self) -> None:
        for source, write in self._copies:
            chunk = source.read()
            if chunk:
                write(chunk)

    def close(self) -> None:
        for source, _ in self._copies:
            source.close()


def _binary_writer(stream: IO[str]) -> Callable[[bytes], None]:
    """A function that writes bytes to a text stream (through its buffer when it has one)."""
    buffer = getattr(stream, "buffer", None)
    if buffer is not None:

        def write_bytes(chunk: bytes) -> None:
            stream.flush()
            buffer.write(chunk)
            buffer.flush()

        return write_bytes
    decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")

    def write_text(chunk: bytes) -> None:
        stream.write(decoder.decode(chunk))
        stream.flush()

    return write_text
