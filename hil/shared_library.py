"""A C shared library compiled once into the user's cache (the compiled plant's, the firmware
core's): named by the caller from a digest of what goes into it, written under a temporary name
and renamed when complete, so concurrent builds (pool workers, threads) never load half a file."""

from __future__ import annotations

import os
import subprocess
import threading
from pathlib import Path


def cache_dir(name: str) -> Path:
    """``~/.cache/flexarm/NAME`` (``XDG_CACHE_HOME`` if set)."""
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "flexarm" / name


def compile_into(target: Path, command: list[str]) -> subprocess.CompletedProcess:
    """Run the compiler ``command`` with ``-o`` a temporary file beside ``target`` and rename
    it to ``target`` when the command succeeds; the temporary file never stays behind. Returns
    the finished process (its return code and output: the caller says what a failure means)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f".{target.name}.{os.getpid()}.{threading.get_ident()}")
    try:
        done = subprocess.run([command[0], "-o", str(partial), *command[1:]],
                              capture_output=True, text=True, stdin=subprocess.DEVNULL)
        if done.returncode == 0:
            os.replace(partial, target)
        return done
    finally:
        partial.unlink(missing_ok=True)
