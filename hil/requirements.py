"""Which system tools a pipeline stage needs, and which Debian package brings each one.

The packages come from the one table, ``codegen/system_packages.tsv`` (read by
:mod:`codegen.system_packages`; ``tools/install-system-packages`` installs every package on
it, and ``tests/needed_tools.py`` names the same ones); the tools of each firmware target are
derived from :data:`codegen.targets.TARGETS` (compiler, make, emulator). A stage whose tool is
missing is skipped with one line naming the tool and its package, never reported as passed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from codegen.system_packages import PACKAGES, package_of, target_tools
from codegen.targets import TARGETS

__all__ = ["PACKAGES", "TARGET_TOOLS", "Missing", "bus_tools", "missing", "present",
           "skip_reason"]

#: the tools each firmware target needs to be built and run
TARGET_TOOLS = {name: target_tools(target) for name, target in TARGETS.items()}


@dataclass(frozen=True)
class Missing:
    """A tool that is not on this machine, and the package that brings it."""

    tool: str

    @property
    def package(self) -> str:
        return package_of(self.tool)

    def __str__(self) -> str:
        noun = "packages" if " " in self.package else "package"
        return f"{self.tool} is not installed ({noun} {self.package})"


def _compiles_32_bit(path: str | None) -> bool:
    """Whether ``gcc -m32`` links a program (gcc-multilib brings the 32-bit libraries)."""
    gcc = shutil.which("gcc", path=path)
    if gcc is None:
        return False
    with tempfile.TemporaryDirectory(prefix="flexarm-m32-") as work:
        source = Path(work) / "probe.c"
        source.write_text("int main(void) { return 0; }\n")
        done = subprocess.run([gcc, "-m32", str(source), "-o", str(Path(work) / "probe")],
                              capture_output=True, check=False)
    return done.returncode == 0


def present(tool: str, path: str | None = None) -> bool:
    """Whether ``tool`` is on ``path`` (default: this process's PATH)."""
    path = os.environ.get("PATH", "") if path is None else path
    if tool == "gcc -m32":
        return _compiles_32_bit(path)
    return shutil.which(tool, path=path) is not None


def missing(tools, path: str | None = None) -> list[Missing]:
    """The tools of ``tools`` that are not installed, in order."""
    return [Missing(tool) for tool in tools if not present(tool, path)]


def bus_tools() -> tuple[str, ...]:
    """What a run on the bus needs besides the host compiler: where the kernel has no CAN and
    the User-Mode Linux guest is not cached yet, ``apt-get`` to download its kernel."""
    from .bus import kernel_has_socketcan
    from .guest.cache import cache_directory, load_cache

    if kernel_has_socketcan() or load_cache(cache_directory()) is not None:
        return ("gcc", "make")
    return ("gcc", "make", "apt-get")


def skip_reason(gaps: list[Missing]) -> str:
    """One line naming every missing tool and its package."""
    return "; ".join(str(gap) for gap in gaps)
