"""Ctrl-C on a command a test started: start it, wait for a sign that it is under way, send
SIGINT, collect what it printed; a command still running on the way out is killed."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path


def ctrl_c_when(command: list[str], under_way: Callable[[], bool], *, cwd: Path,
                wait_s: float, stop_s: float) -> subprocess.CompletedProcess:
    """Run ``command``; once ``under_way()`` (or after ``wait_s``, or if it ended first) send
    SIGINT and give it ``stop_s`` to finish.  Its stdout and stderr are text."""
    process = subprocess.Popen(command, cwd=cwd, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        give_up = time.monotonic() + wait_s
        while time.monotonic() < give_up and process.poll() is None and not under_way():
            time.sleep(0.05)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=stop_s)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return subprocess.CompletedProcess(command, process.returncode, stdout, stderr)
