"""Host programs the tests build from generated C (under the sanitizers, with the project's
warning flags): each unit compiled once per content into the session's object folder (the
``object_cache`` fixture), then linked. An object is named by the compiler flags, the unit's
bytes and the bytes of every header in its own folder and its include folders, so the same
generated source in another test's folder is one compile, and a test that changes one file
by one LSB recompiles only the units that file reaches. (ccache does not help here: the
preprocessed text names each folder's absolute path.)"""

from __future__ import annotations

import hashlib
import os
import subprocess
from collections.abc import Sequence
from pathlib import Path


def _key(source: Path, includes: Sequence[Path], flags: Sequence[str]) -> str:
    digest = hashlib.sha256("\0".join(flags).encode() + b"\0" + source.read_bytes())
    for folder in dict.fromkeys([source.parent, *map(Path, includes)]):  # quoted: own folder
        for header in sorted(Path(folder).glob("*.h")):
            digest.update(header.name.encode() + b"\0" + header.read_bytes())
    return digest.hexdigest()


def compiled(source: Path, includes: Sequence[Path], flags: Sequence[str], cache: Path,
             compiler: str = "gcc") -> Path:
    """The object of ``source`` built with ``flags`` and ``-I`` each of ``includes``, from
    ``cache`` when it holds one of this content (written whole under a temporary name and
    renamed, so pytest-xdist workers may share ``cache``)."""
    source = Path(source)
    key = _key(source, includes, flags)
    built = cache / f"{source.stem}-{key[:20]}.o"
    if not built.is_file():
        partial = cache / f".{built.name}.{os.getpid()}"
        subprocess.run([compiler, *flags, *(f"-I{folder}" for folder in includes), "-c",
                        str(source), "-o", str(partial)],
                       check=True, capture_output=True, text=True)
        os.replace(partial, built)
    return built


def program(sources: Sequence[Path], includes: Sequence[Path], flags: Sequence[str],
            out: Path, cache: Path, compiler: str = "gcc") -> Path:
    """``out`` linked from every one of ``sources`` compiled as :func:`compiled` does."""
    objects = [compiled(Path(source), includes, flags, cache, compiler) for source in sources]
    subprocess.run([compiler, *flags, *map(str, objects), "-o", str(out)],
                   check=True, capture_output=True, text=True)
    return Path(out)
