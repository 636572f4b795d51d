"""What differs per target: compiler, flags, HAL sources, how the verification harness runs.

``host``: Linux, gcc; ``i386``: the same built -m32 -march=i386 (the paper's 80386, integer
only, no cmov); ``cortex-m4``: bare metal STM32F405 (arm-none-eabi-gcc, Thumb-2, soft float,
freestanding), run under qemu-system-arm with semihosting.
"""

from __future__ import annotations

from dataclasses import dataclass, field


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
    emulated: bool = False
    #: files copied from firmware_templates/hal/<hal>/ (plain) and rendered (.j2)
    hal_files: tuple[str, ...] = field(default=())

    def as_json(self) -> dict:
        return {"name": self.name, "cc": self.cc, "cflags": list(self.cflags),
                "hal": self.hal, "verify_sources": list(self.verify_sources),
                "firmware_sources": list(self.firmware_sources),
                "ldflags": list(self.ldflags), "ldlibs": list(self.ldlibs),
                "sanitize": self.sanitize, "exe_suffix": self.exe_suffix}


TARGETS = {
    "host": Target(
        name="host", cc="gcc", cflags=("-O3", "-g"), hal="host",
        verify_sources=("hal/host/hal_verify.c",), sanitize=True,
        firmware_sources=("protocol/can_protocol.c", "hal/host/main.c"),
        hal_files=("hal_verify.c", "main.c")),
    "i386": Target(
        name="i386", cc="gcc", cflags=("-m32", "-march=i386", "-mtune=i386", "-O3", "-g"),
        hal="host", verify_sources=("hal/host/hal_verify.c",), ldflags=("-m32",),
        firmware_sources=("protocol/can_protocol.c", "hal/host/main.c"),
        hal_files=("hal_verify.c", "main.c")),
    "cortex-m4": Target(
        name="cortex-m4", cc="arm-none-eabi-gcc",
        cflags=("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O3", "-ffreestanding",
                "-ffunction-sections", "-fdata-sections", "-g"),
        hal="cortex_m4",
        verify_sources=("hal/cortex_m4/startup.c", "hal/cortex_m4/semihost.c",
                        "hal/cortex_m4/hal_verify.c", "hal/cortex_m4/libc_min.c"),
        firmware_sources=("protocol/can_protocol.c", "hal/cortex_m4/startup.c",
                          "hal/cortex_m4/can_bxcan.c", "hal/cortex_m4/main_firmware.c",
                          "hal/cortex_m4/libc_min.c"),
        ldflags=("-nostdlib", "-T", "hal/cortex_m4/stm32f405.ld", "-Wl,--gc-sections"),
        ldlibs=("-lgcc",), exe_suffix=".elf", emulated=True,
        hal_files=("startup.c", "startup.h", "semihost.c", "semihost.h", "hal_verify.c",
                   "libc_min.c", "can_frame.h", "can_bxcan.c", "can_bxcan.h",
                   "main_firmware.c", "stm32f405.ld")),
}


def get_target(name: str) -> Target:
    try:
        return TARGETS[name]
    except KeyError:
        raise ValueError(f"target: {name!r} is not one of {', '.join(TARGETS)}") from None
