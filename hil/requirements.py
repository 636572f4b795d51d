"""Which system tools a pipeline stage needs, and which Debian package brings each one.

The package names are those of ``tools/install-system-packages`` (the one apt list, shared with
``.ci/run``; a test checks that every package named here is on it). A stage whose tool is
missing is skipped with one line naming the tool and its package, never reported as passed.

| tool | package | needed by |
|---|---|---|
| ``gcc``, ``make`` | gcc, make | host firmware, HIL, the UML guest's init |
| ``gcc -m32`` | gcc-multilib | i386 firmware |
| ``arm-none-eabi-gcc`` | gcc-arm-none-eabi | Cortex-M4, M0+ and M33 firmware |
| ``qemu-system-arm`` | qemu-system-arm | running Cortex-M firmware |
| ``riscv64-unknown-elf-gcc`` | gcc-riscv64-unknown-elf | RV32IMC firmware |
| ``qemu-system-riscv32`` | qemu-system-misc | running RV32IMC firmware |
| ``valgrind`` | valgrind | instructions per step on host and i386 |
| ``apt-get`` | apt | downloading the UML guest's kernel (once, where the kernel has no CAN) |
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

#: tool -> the apt package that installs it
PACKAGES = {
    "gcc": "gcc",
    "make": "make",
    "gcc -m32": "gcc-multilib",
    "arm-none-eabi-gcc": "gcc-arm-none-eabi",
    "qemu-system-arm": "qemu-system-arm",
    "valgrind": "valgrind",
    "riscv64-unknown-elf-gcc": "gcc-riscv64-unknown-elf",
    "qemu-system-riscv32": "qemu-system-misc",
    "apt-get": "apt",
}

#: the tools each firmware target needs to be built and run
TARGET_TOOLS = {
    "host": ("gcc", "make"),
    "i386": ("gcc", "make", "gcc -m32"),
    "cortex-m4": ("make", "arm-none-eabi-gcc", "qemu-system-arm"),
    "cortex-m0plus": ("make", "arm-none-eabi-gcc", "qemu-system-arm"),
    "cortex-m33": ("make", "arm-none-eabi-gcc", "qemu-system-arm"),
    "riscv32": ("make", "riscv64-unknown-elf-gcc", "qemu-system-riscv32"),
}


@dataclass(frozen=True)
class Missing:
    """A tool that is not on this machine, and the package that brings it."""

    tool: str

    @property
    def package(self) -> str:
        return PACKAGES.get(self.tool, self.tool)

    def __str__(self) -> str:
        return f"{self.tool} is not installed (package {self.package})"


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
