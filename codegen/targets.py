"""What differs per target: compiler, flags, HAL sources, how the verification harness runs.

``host``: Linux, gcc; ``i386``: the same built -m32 -march=i386 (the paper's 80386, integer
only, no cmov). The bare-metal targets are freestanding (no libc, ``-lgcc`` only), soft float,
and run their verification harness under qemu with semihosting (:class:`Machine`):

| target | core | qemu machine | HAL folder |
|---|---|---|---|
| ``cortex-m0plus`` | ARMv6-M: no long multiply or divide | ``microbit`` (M0) | ``microbit.ld`` |
| ``cortex-m4`` | ARMv7E-M, STM32F405 | ``netduinoplus2`` | ``hal/cortex_m4`` |
| ``cortex-m33`` | ARMv8-M Mainline | ``mps2-an505`` | ``an505.ld`` |
| ``riscv32`` | RV32IMC | ``virt -bios none`` | start-up, semihosting |

The Cortex-M family's HAL (vectors, reset, semihosting, the harness's I/O) is
``hal/cortex_m4``; the M0+ and M33 folders add only their memory maps, and ``riscv32`` uses the
family's semihosting wrappers and harness I/O (``hal_verify.c``) with its own start-up and
trap.

A new target is one entry of :data:`TARGETS` plus a HAL folder holding what its part adds (a
linker script for its memory map, and for a new architecture its start-up and semihosting
trap); the core (``firmware_templates/core``) is the same on every target.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .system_packages import package_of


@dataclass(frozen=True)
class Machine:
    """How an emulated target runs: qemu verifies it, unicorn counts its instructions.

    ``flash`` and ``ram`` are (base, size) as the target's linker script lays them out;
    ``scratch`` is a region free in that map where the instruction counter puts its argument
    buffers and return trampoline. ``unicorn_cpu`` names a ``UC_CPU_*`` constant;
    ``unicorn_mclass`` asks for unicorn's M-profile mode, which (unicorn 2.1) forces a
    Cortex-M33 whatever model is asked for, so cores that are not an M33 run without it.
    """

    qemu: str
    board: str
    arch: str                                   # "arm" (Thumb) or "riscv"
    unicorn_cpu: str
    flash: tuple[int, int]
    ram: tuple[int, int]
    scratch: tuple[int, int]
    tools: str                                  # binutils prefix: nm, objdump, size
    qemu_args: tuple[str, ...] = ()
    unicorn_mclass: bool = False

    @property
    def package(self) -> str:
        """The Debian package that brings :attr:`qemu` (codegen/system_packages.tsv)."""
        return package_of(self.qemu)


@dataclass(frozen=True)
class Target:
    name: str
    cc: str
    cflags: tuple[str, ...]
    hal: str
    verify_sources: tuple[str, ...]
    firmware_sources: tuple[str, ...] = ()
    ldflags: tuple[str, ...] = ()
    ldlibs: tuple[str, ...] = ()
    sanitize: bool = False
    exe_suffix: str = ""
    #: None: the harness runs natively
    machine: Machine | None = None
    #: files copied from firmware_templates/hal/<hal>/ (plain) and rendered (.j2)
    hal_files: tuple[str, ...] = field(default=())
    #: files of another HAL folder of the same family, as ``folder/name`` under hal/ (copied
    #: to the same place; that folder is on the include path after the target's own)
    family_files: tuple[str, ...] = field(default=())
    #: libgcc helpers the image must not call: the core's products and divisions are done by
    #: qmath.h where the core has no instruction for them
    forbidden_helpers: tuple[str, ...] = field(default=())

    @property
    def emulated(self) -> bool:
        return self.machine is not None

    @property
    def hal_dirs(self) -> tuple[str, ...]:
        """The HAL folders on the include path: the target's own first."""
        return tuple(dict.fromkeys((self.hal, *(f.split("/")[0] for f in self.family_files))))

    def as_json(self) -> dict:
        return {"name": self.name, "cc": self.cc, "cflags": list(self.cflags),
                "hal": self.hal, "hal_dirs": list(self.hal_dirs),
                "verify_sources": list(self.verify_sources),
                "firmware_sources": list(self.firmware_sources),
                "ldflags": list(self.ldflags), "ldlibs": list(self.ldlibs),
                "sanitize": self.sanitize, "exe_suffix": self.exe_suffix}


#: libgcc's 64-bit division helpers (ARM EABI and generic names)
DIV64_HELPERS = ("__aeabi_ldivmod", "__aeabi_uldivmod", "__divdi3", "__udivdi3", "__moddi3",
                 "__umoddi3", "__divmoddi4", "__udivmoddi4")
#: libgcc's 64-bit multiply (ARMv6-M calls it for every 32 x 32 -> 64 product)
MUL64_HELPERS = ("__aeabi_lmul", "__muldi3")

_FREESTANDING = ("-O3", "-ffreestanding", "-ffunction-sections", "-fdata-sections", "-g")
#: the Cortex-M family's verification HAL (hal/cortex_m4): vectors and reset, semihosting,
#: the harness's I/O, memcpy and friends
_CORTEX_M_VERIFY = ("startup.c", "startup_memory.c", "semihost.c", "hal_verify.c",
                    "libc_min.c")
_CORTEX_M_FILES = ("startup.c", "startup_memory.c", "startup.h", "semihost.c", "semihost.h",
                   "hal_verify.c", "libc_min.c")


#: the retained-state unit (firmware_templates/retain) and its storage: a file mapped with
#: mmap on the host builds, .noinit RAM on the board
_RETAIN_FILE = ("retain/retain.c", "retain/retain_file.c")
_RETAIN_NOINIT = ("retain/retain.c", "retain/retain_noinit.c")


def _cortex_m(name: str, cpu: str, hal: str, script: str, machine: Machine,
              forbidden: tuple[str, ...] = DIV64_HELPERS, tuning: tuple[str, ...] = ()) -> Target:
    """A Cortex-M core that shares the family's HAL and adds its linker script (``tuning``:
    optimisation flags of its own, after the common ones)."""
    return Target(
        name=name, cc="arm-none-eabi-gcc",
        cflags=(f"-mcpu={cpu}", "-mthumb", "-mfloat-abi=soft", *_FREESTANDING, *tuning),
        hal=hal,
        verify_sources=tuple(f"hal/cortex_m4/{f}" for f in _CORTEX_M_VERIFY),
        ldflags=("-nostdlib", "-T", f"hal/{hal}/{script}", "-Wl,--gc-sections"),
        ldlibs=("-lgcc",), exe_suffix=".elf", machine=machine, hal_files=(script,),
        family_files=tuple(f"cortex_m4/{f}" for f in _CORTEX_M_FILES),
        forbidden_helpers=forbidden)


TARGETS = {
    "host": Target(
        name="host", cc="gcc", cflags=("-O3", "-g"), hal="host",
        verify_sources=("hal/host/hal_verify.c",), sanitize=True,
        firmware_sources=("protocol/can_protocol.c", "safe_state/safe_state.c", "hal/host/main.c",
                          *_RETAIN_FILE),
        hal_files=("hal_verify.c", "main.c")),
    "i386": Target(
        name="i386", cc="gcc", cflags=("-m32", "-march=i386", "-mtune=i386", "-O3", "-g"),
        hal="host", verify_sources=("hal/host/hal_verify.c",), ldflags=("-m32",),
        firmware_sources=("protocol/can_protocol.c", "safe_state/safe_state.c", "hal/host/main.c",
                          *_RETAIN_FILE),
        hal_files=("hal_verify.c", "main.c")),
    "cortex-m4": Target(
        name="cortex-m4", cc="arm-none-eabi-gcc",
        cflags=("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", *_FREESTANDING),
        hal="cortex_m4",
        verify_sources=tuple(f"hal/cortex_m4/{f}" for f in _CORTEX_M_VERIFY),
        firmware_sources=("protocol/can_protocol.c", "safe_state/safe_state.c",
                          "hal/cortex_m4/startup.c",
                          "hal/cortex_m4/startup_memory.c", "hal/cortex_m4/can_bxcan.c",
                          "hal/cortex_m4/main_firmware.c", "hal/cortex_m4/libc_min.c",
                          *_RETAIN_NOINIT),
        ldflags=("-nostdlib", "-T", "hal/cortex_m4/stm32f405.ld", "-Wl,--gc-sections"),
        ldlibs=("-lgcc",), exe_suffix=".elf",
        machine=Machine(qemu="qemu-system-arm", board="netduinoplus2", arch="arm",
                        unicorn_cpu="UC_CPU_ARM_CORTEX_M4", flash=(0x0800_0000, 1024 * 1024),
                        ram=(0x2000_0000, 128 * 1024), scratch=(0x1000_0000, 64 * 1024),
                        tools="arm-none-eabi-"),
        hal_files=("startup.c", "startup_memory.c", "startup.h", "semihost.c", "semihost.h",
                   "hal_verify.c", "libc_min.c", "can_frame.h", "can_bxcan.c", "can_bxcan.h",
                   "main_firmware.c", "stm32f405.ld"),
        forbidden_helpers=DIV64_HELPERS),
    "cortex-m0plus": _cortex_m(
        "cortex-m0plus", "cortex-m0plus", "cortex_m0plus", "microbit.ld",
        Machine(qemu="qemu-system-arm", board="microbit", arch="arm",
                unicorn_cpu="UC_CPU_ARM_CORTEX_M0", flash=(0x0000_0000, 256 * 1024),
                ram=(0x2000_0000, 32 * 1024), scratch=(0x3000_0000, 64 * 1024),
                tools="arm-none-eabi-",
                # the nRF51822's 32 KiB variant (qemu's default is the 16 KiB one, too small
                # for the (6,6) controller: 12.9 KiB of data and records, a 5.5 KiB stack)
                qemu_args=("-global", "nrf51-soc.sram-size=32768")),
        forbidden=DIV64_HELPERS + MUL64_HELPERS,
        # Thumb-1 has eight low registers, and every 64-bit sum takes two: no partial
        # redundancy elimination (it keeps values alive across the unrolled sums), one
        # allocation region, loop pressure counted (paper law (2,1) 6,148 -> 6,020
        # instructions per step, measured in unicorn)
        tuning=("-fno-tree-pre", "-fira-region=one", "-fira-loop-pressure")),
    "cortex-m33": _cortex_m(
        "cortex-m33", "cortex-m33", "cortex_m33", "an505.ld",
        Machine(qemu="qemu-system-arm", board="mps2-an505", arch="arm",
                unicorn_cpu="UC_CPU_ARM_CORTEX_M33", flash=(0x1000_0000, 4 * 1024 * 1024),
                ram=(0x3800_0000, 4 * 1024 * 1024), scratch=(0x2000_0000, 64 * 1024),
                tools="arm-none-eabi-", unicorn_mclass=True)),
    "riscv32": Target(
        name="riscv32", cc="riscv64-unknown-elf-gcc",
        # -mtune=size: gcc's cost model of instruction count (a multiply by a constant stays
        # one MUL); -fsched-pressure: schedule without spilling (3,385 -> 3,205 instructions
        # per paper-arm step, measured in unicorn); no temporary expression replacement and
        # no partial redundancy elimination (paper law (2,1) 2,815 -> 2,794, unicorn)
        cflags=("-march=rv32imc", "-mabi=ilp32", "-mtune=size", "-fsched-pressure",
                *_FREESTANDING, "-fno-tree-ter", "-fno-tree-pre"), hal="riscv32",
        verify_sources=("hal/riscv32/crt0.S", "hal/riscv32/startup.c",
                        "hal/cortex_m4/startup_memory.c",
                        "hal/riscv32/semihost_trap.c", "hal/cortex_m4/semihost.c",
                        "hal/cortex_m4/hal_verify.c", "hal/cortex_m4/libc_min.c"),
        ldflags=("-nostdlib", "-T", "hal/riscv32/virt.ld", "-Wl,--gc-sections"),
        ldlibs=("-lgcc",), exe_suffix=".elf",
        machine=Machine(qemu="qemu-system-riscv32", board="virt", arch="riscv",
                        unicorn_cpu="UC_CPU_RISCV32_BASE32", qemu_args=("-bios", "none"),
                        flash=(0x8000_0000, 512 * 1024), ram=(0x8008_0000, 128 * 1024),
                        scratch=(0x9000_0000, 64 * 1024), tools="riscv64-unknown-elf-"),
        hal_files=("crt0.S", "startup.c", "semihost_trap.c", "virt.ld"),
        family_files=("cortex_m4/semihost.h", "cortex_m4/semihost.c", "cortex_m4/startup.h",
                      "cortex_m4/startup_memory.c", "cortex_m4/hal_verify.c",
                      "cortex_m4/libc_min.c"),
        forbidden_helpers=DIV64_HELPERS),
}


def get_target(name: str) -> Target:
    try:
        return TARGETS[name]
    except KeyError:
        raise ValueError(f"target: {name!r} is not one of {', '.join(TARGETS)}") from None
