"""The one edge of codegen that runs the Cortex-M4 firmware off target: qemu and unicorn.

- :func:`run_qemu` / :func:`run_verify_elf`: a verification ELF under ``qemu-system-arm -M
  netduinoplus2`` (STM32F405) with ARM semihosting; the ELF's ``hal_verify.c`` takes the file
  names from ``SYS_GET_CMDLINE`` (the ``arg=`` values) and its exit status becomes qemu's.
- :func:`count_instructions`: instructions per call of a function (callees included), by
  running it in unicorn (Cortex-M4, Thumb) on inputs placed in emulated memory; the same run
  gives the outputs and the stack high-water mark. ``method="qemu"`` is the fallback without
  unicorn: a one-instruction-per-block ``-d exec`` trace of the verification ELF.
- :func:`code_size` (arm-none-eabi-size), :func:`float_helpers` (nm) and
  :func:`vfp_instructions` (objdump): static checks of an ELF or object.

Counts are instructions, never cycles (neither emulator models the M4's pipeline, flash wait
states or the 1-3 cycle differences between instructions).
"""

from __future__ import annotations

import os
import re
import select
import shutil
import struct
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from reference.errors import RunFailedError

QEMU = "qemu-system-arm"
MACHINE = "netduinoplus2"
SIZE = "arm-none-eabi-size"
NM = "arm-none-eabi-nm"
OBJDUMP = "arm-none-eabi-objdump"

#: the STM32F405 as firmware_templates/hal/cortex_m4/stm32f405.ld lays it out
FLASH = (0x0800_0000, 1024 * 1024)
RAM = (0x2000_0000, 128 * 1024)
#: where count_instructions puts its argument structs and the return trampoline: the 64 KiB
#: CCM RAM of the real part, which the linker script does not use
SCRATCH = (0x1000_0000, 64 * 1024)
STACK_FILL = 0xA5C3E187  # STACK_FILL_PATTERN of startup.h
DEFAULT_STACK = 8 * 1024  # FLEXARM_STACK_SIZE default of stm32f405.ld


class EmulatorError(RunFailedError):
    """The emulated code faulted, did not return, or the ELF does not fit the memory map."""


# ---------------------------------------------------------------------------------------------
# qemu


def semihosting_config(args: Sequence[str]) -> str:
    """``-semihosting-config`` value passing ``args`` as the semihosting command line.

    qemu joins the ``arg=`` values with single spaces (no quoting), so an argument may not
    contain a space; a comma is doubled (qemu's option escape).
    """
    parts = ["enable=on", "target=native"]
    for arg in args:
        arg = str(arg)
        if not arg or any(c.isspace() for c in arg):
            raise ValueError(f"semihosting argument {arg!r}: empty or contains white space")
        parts.append("arg=" + arg.replace(",", ",,"))
    return ",".join(parts)


def qemu_command(elf: Path | str, args: Sequence[str], *, machine: str = MACHINE,
                 qemu: str = QEMU, extra: Sequence[str] = ()) -> list[str]:
    """The qemu command line: no display, monitor or serial port, semihosting with ``args``."""
    return [qemu, "-M", machine, "-nographic", "-monitor", "none", "-serial", "none",
            *extra, "-semihosting-config", semihosting_config(args), "-kernel", str(elf)]


def run_qemu(elf: Path | str, args: Sequence[str], cwd: Path | str | None = None,
             timeout: float = 60.0, *, machine: str = MACHINE, qemu: str = QEMU,
             extra: Sequence[str] = ()) -> tuple[int, str, str]:
    """Run ``elf`` under qemu; returns (exit status, stdout, stderr).

    ``args`` become the semihosting command line (``args[0]`` is the program name by the
    convention of hal_verify.c); relative file names are relative to ``cwd``. On timeout (or
    any exception, e.g. KeyboardInterrupt) qemu is killed and waited for, then
    :class:`subprocess.TimeoutExpired` is raised (with the output so far): nothing is left
    running.
    """
    if shutil.which(qemu) is None:
        raise FileNotFoundError(f"{qemu} is not installed (apt-get install qemu-system-arm)")
    command = qemu_command(Path(elf).resolve(), args, machine=machine, qemu=qemu, extra=extra)
    process = subprocess.Popen(command, cwd=cwd, stdin=subprocess.DEVNULL,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill(process)
        stdout, stderr = process.communicate()
        raise subprocess.TimeoutExpired(command, timeout, stdout, stderr) from None
    except BaseException:
        _kill(process)
        process.communicate()
        raise
    return process.returncode, stdout, stderr


def _kill(process: subprocess.Popen) -> None:
    """qemu starts no children: killing it is enough. It stays in our process group (no new
    session), so a signal to the caller's group (Ctrl-C, a CI timeout) ends it too."""
    if process.poll() is None:
        process.kill()


def run_verify_elf(elf: Path | str, inputs: Path | str, outputs: Path | str,
                   timeout: float = 60.0) -> None:
    """Run a Cortex-M4 verification harness like a native one (``verify INPUT OUTPUT``).

    The file names are made absolute (qemu's working directory does not matter); a non-zero
    exit status raises :class:`RuntimeError` naming the ELF and qemu's stderr.
    """
    status, _, stderr = run_qemu(elf, [Path(elf).name, str(Path(inputs).resolve()),
                                       str(Path(outputs).resolve())], timeout=timeout)
    if status != 0:
        raise RuntimeError(f"{elf}: exit status {status} under qemu: {stderr.strip()[-500:]}")


def parse_stack_report(stderr: str) -> int | None:
    """Bytes of stack used, from hal_verify.c's ``stack_high_water=N`` line (4th arg "stack")."""
    found = re.findall(r"stack_high_water=(\d+)", stderr)
    return int(found[-1]) if found else None


# ---------------------------------------------------------------------------------------------
# unicorn


@dataclass
class InstructionCount:
    """Instructions per call of ``function`` (callees included), and what the run produced."""

    function: str
    per_call: list[int]
    setup: dict[str, int]
    outputs: list[bytes]
    stack_bytes: int
    seconds: float
    method: str
    per_function: dict[str, int] = field(default_factory=dict)

    @property
    def calls(self) -> int:
        return len(self.per_call)

    @property
    def total(self) -> int:
        return sum(self.per_call)

    @property
    def mean(self) -> float:
        return self.total / self.calls if self.per_call else 0.0

    @property
    def max(self) -> int:
        return max(self.per_call, default=0)

    @property
    def min(self) -> int:
        return min(self.per_call, default=0)

    @property
    def calls_per_second(self) -> float:
        return self.calls / self.seconds if self.seconds > 0 else float("inf")

    def summary(self) -> str:
        return (f"{self.function}: {self.calls} calls, mean {self.mean:.1f}, max {self.max}, "
                f"min {self.min} instructions; stack {self.stack_bytes} B; "
                f"{self.calls_per_second:.0f} calls/s ({self.method})")


@dataclass
class _Image:
    segments: list[tuple[int, int, bytes, int]]  # (vaddr, paddr, file bytes, memsz)
    symbols: dict[str, int]
    functions: list[tuple[int, str]]  # (address without the Thumb bit, name), sorted


def _load_elf(elf: Path) -> _Image:
    try:
        from elftools.elf.elffile import ELFFile
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("count_instructions needs pyelftools (pip install pyelftools)") from exc
    with open(elf, "rb") as stream:
        image = ELFFile(stream)
        if image["e_machine"] != "EM_ARM" or image.elfclass != 32:
            raise EmulatorError(f"{elf}: not a 32-bit ARM ELF")
        segments = [(s["p_vaddr"], s["p_paddr"], s.data(), s["p_memsz"])
                    for s in image.iter_segments() if s["p_type"] == "PT_LOAD"]
        symbols: dict[str, int] = {}
        functions: dict[int, str] = {}
        table = image.get_section_by_name(".symtab")
        if table is None:
            raise EmulatorError(f"{elf}: no symbol table (do not strip the ELF)")
        for sym in table.iter_symbols():
            kind = sym["st_info"]["type"]
            if sym.name and kind in ("STT_FUNC", "STT_OBJECT", "STT_NOTYPE"):
                symbols.setdefault(sym.name, sym["st_value"])
            if sym.name and kind == "STT_FUNC":
                # aliases (weak handlers): keep the strong/global name, else the first
                address = sym["st_value"] & ~1
                if address not in functions or sym["st_info"]["bind"] == "STB_GLOBAL":
                    functions[address] = sym.name
    return _Image(segments, symbols, sorted(functions.items()))


def _thumb_lengths(code: bytes) -> int:
    """Number of Thumb instructions in ``code`` (a halfword 0b11101/0b11110/0b11111... is the
    first half of a 32-bit instruction)."""
    count = 0
    i = 0
    while i + 1 < len(code):
        first = code[i + 1] >> 3
        i += 4 if first in (0b11101, 0b11110, 0b11111) else 2
        count += 1
    return count


def _records(inputs, calls, n, m, out_size):
    """Per call: the argument buffers (bytes) and the output size."""
    if inputs is None:
        if calls is None or n is None or m is None:
            raise ValueError("count_instructions: give inputs, or calls with n and m")
        inputs = [bytes(4 * (2 * n + m))] * calls
    elif calls is not None:
        inputs = list(inputs)[:calls]
    split = None if n is None or m is None else 4 * (n + m)
    if out_size is None:
        if n is None:
            raise ValueError("count_instructions: give n (torque_cmd size) or out_size")
        out_size = 4 * n
    buffers = []
    for item in inputs:
        if isinstance(item, bytes | bytearray | memoryview):
            item = bytes(item)
            if split is None:
                raise ValueError("count_instructions: a record input needs n and m to split")
            if len(item) != split + 4 * n:
                raise ValueError(f"count_instructions: record of {len(item)} bytes, "
                                 f"expected {split + 4 * n} (q[N], delta[M], p[N] as int32)")
            buffers.append((item[:split], item[split:]))
        else:
            buffers.append(tuple(bytes(b) for b in item))
    return buffers, out_size


def count_instructions(elf: Path | str, inputs: Sequence[bytes] | None = None, *,
                       n: int | None = None, m: int | None = None, calls: int | None = None,
                       function: str = "ctrl_step", setup: Sequence[str] = ("ctrl_init",),
                       out_size: int | None = None, method: str = "block",
                       max_instructions: int = 10_000_000, profile: bool = False,
                       timeout: float = 600.0) -> InstructionCount:
    """Instructions per call of ``function`` in ``elf`` on Cortex-M4, callees included.

    The ELF's load segments are placed as after reset (``.data`` copied, ``.bss`` zero), the
    ``setup`` functions are called once (no arguments), then ``function`` once per input with
    the AAPCS pointer arguments r0.. to the input buffers followed by a pointer to an output
    buffer of ``out_size`` bytes (default ``4 * n``: ``torque_cmd``); ``sp`` starts at the
    top of RAM (``_estack``) on every call. An input is either a verification record (bytes:
    ``q[N], delta[M], p[N]`` little-endian int32, split into ``sensor_sample`` and
    ``setpoint`` with ``n``, ``m``) or a tuple of byte strings, one per pointer argument.
    Without inputs, ``calls`` zero records are used.

    ``method``: ``"block"`` (unicorn block hook, instructions per block from the Thumb-2
    encoding lengths; fast; counts every instruction the core steps through, including those
    in an IT block whose condition fails, as the architecture does and as a qemu trace
    does), ``"code"`` (unicorn hook on every instruction; slower, and unicorn skips the hook
    for condition-failed IT-block instructions, so it counts only those that took effect) or
    ``"qemu"`` (no unicorn: a one-instruction-per-block qemu trace of the verification ELF
    run on the records, identical to ``"block"``; ``setup`` is then whatever its main calls,
    and outputs and stack are not measured).
    ``profile``: also count the instructions executed in each function symbol (``block``,
    ``code``), for finding what dominates. ``timeout``: seconds for the qemu run
    (``"qemu"``; qemu is killed after it).

    Returns per-call counts, setup counts, the output buffers, the stack high-water mark in
    bytes (over setup and all calls; the stack is filled with ``STACK_FILL`` first) and the
    wall time of the calls.
    """
    elf = Path(elf)
    buffers, out_size = _records(inputs, calls, n, m, out_size)
    if method == "qemu":
        return _count_with_qemu(elf, buffers, function, max_instructions, timeout)
    if method not in ("block", "code"):
        raise ValueError(f"count_instructions: method {method!r} is not block, code or qemu")
    try:
        import unicorn
        from unicorn import arm_const
    except ImportError as exc:
        raise ImportError("count_instructions needs unicorn (pip install unicorn) or "
                          "method='qemu'") from exc

    image = _load_elf(elf)
    for name in (function, *setup):
        if name not in image.symbols:
            raise EmulatorError(f"{elf}: no symbol {name!r}")
    uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
    uc.ctl_set_cpu_model(arm_const.UC_CPU_ARM_CORTEX_M4)
    regions = (FLASH, RAM, SCRATCH)
    for base, size in regions:
        uc.mem_map(base, size)

    def inside(address: int, length: int) -> bool:
        return any(b <= address and address + length <= b + s for b, s in regions)

    for vaddr, paddr, data, memsz in image.segments:
        for where, length in ((paddr, len(data)), (vaddr, memsz)):
            if length and not inside(where, length):
                raise EmulatorError(f"{elf}: segment at {where:#x} (+{length}) outside the "
                                    "STM32F405 map (FLASH 0x08000000, RAM 0x20000000)")
        if data:
            uc.mem_write(paddr, data)
            uc.mem_write(vaddr, data)  # .data as Reset_Handler leaves it; .bss stays zero

    stack_top = image.symbols.get("_estack", RAM[0] + RAM[1])
    stack_bottom = image.symbols.get("_sstack", stack_top - DEFAULT_STACK)
    if not inside(stack_bottom, stack_top - stack_bottom):
        raise EmulatorError(f"{elf}: stack {stack_bottom:#x}..{stack_top:#x} outside RAM")
    uc.mem_write(stack_bottom, struct.pack("<I", STACK_FILL) * ((stack_top - stack_bottom) // 4))

    trampoline = SCRATCH[0] + SCRATCH[1] - 0x100
    uc.mem_write(trampoline, b"\xfe\xe7")  # b . (never executed: emulation stops there)

    state = {"count": 0, "limit": False}
    blocks: dict[tuple[int, int], int] = {}
    per_function: dict[str, int] = {}
    starts = image.functions

    def owner(address: int) -> str:
        lo, hi = 0, len(starts)
        while lo < hi:
            mid = (lo + hi) // 2
            if starts[mid][0] <= address:
                lo = mid + 1
            else:
                hi = mid
        return starts[lo - 1][1] if lo else "?"

    def on_block(mu, address, size, _data):
        if address == trampoline:
            return
        key = (address, size)
        k = blocks.get(key)
        if k is None:
            k = blocks[key] = _thumb_lengths(bytes(mu.mem_read(address, size)))
        state["count"] += k
        if profile:
            name = owner(address)
            per_function[name] = per_function.get(name, 0) + k
        if state["count"] > max_instructions:
            state["limit"] = True
            mu.emu_stop()

    def on_code(mu, address, _size, _data):
        if address == trampoline:
            return
        state["count"] += 1
        if profile:
            name = owner(address)
            per_function[name] = per_function.get(name, 0) + 1
        if state["count"] > max_instructions:
            state["limit"] = True
            mu.emu_stop()

    if method == "block":
        uc.hook_add(unicorn.UC_HOOK_BLOCK, on_block)
    else:
        uc.hook_add(unicorn.UC_HOOK_CODE, on_code)

    def call(name: str, pointers: Sequence[int]) -> int:
        state["count"] = 0
        state["limit"] = False
        for register, value in zip((arm_const.UC_ARM_REG_R0, arm_const.UC_ARM_REG_R1,
                                    arm_const.UC_ARM_REG_R2, arm_const.UC_ARM_REG_R3),
                                   pointers, strict=False):
            uc.reg_write(register, value)
        uc.reg_write(arm_const.UC_ARM_REG_SP, stack_top)
        uc.reg_write(arm_const.UC_ARM_REG_LR, trampoline | 1)
        try:
            uc.emu_start(image.symbols[name] | 1, trampoline)
        except unicorn.UcError as exc:
            pc = uc.reg_read(arm_const.UC_ARM_REG_PC)
            raise EmulatorError(f"{elf}: {name} faulted at pc {pc:#x} ({owner(pc)}): {exc}") \
                from exc
        if state["limit"]:
            raise EmulatorError(f"{elf}: {name} did not return within {max_instructions} "
                                "instructions")
        pc = uc.reg_read(arm_const.UC_ARM_REG_PC)
        if pc & ~1 != trampoline:
            raise EmulatorError(f"{elf}: {name} stopped at pc {pc:#x} ({owner(pc)}), not at "
                                "its return address")
        return state["count"]

    setup_counts = {name: call(name, ()) for name in setup}
    if len(buffers) and len(buffers[0]) > 3:
        raise ValueError("count_instructions: at most 3 input buffers (r0-r2) plus the output")
    per_call: list[int] = []
    outputs: list[bytes] = []
    start = time.perf_counter()
    for args in buffers:
        pointers = []
        at = SCRATCH[0]
        for buffer in args:
            uc.mem_write(at, buffer)
            pointers.append(at)
            at += (len(buffer) + 7) & ~7
        out_at = at
        if out_size:
            uc.mem_write(out_at, bytes(out_size))
            pointers.append(out_at)
        per_call.append(call(function, pointers))
        outputs.append(bytes(uc.mem_read(out_at, out_size)) if out_size else b"")
    seconds = time.perf_counter() - start

    stack = bytes(uc.mem_read(stack_bottom, stack_top - stack_bottom))
    fill = struct.pack("<I", STACK_FILL)
    untouched = 0
    while untouched < len(stack) and stack[untouched:untouched + 4] == fill:
        untouched += 4
    return InstructionCount(function, per_call, setup_counts, outputs,
                            stack_top - stack_bottom - untouched, seconds, method,
                            dict(sorted(per_function.items(), key=lambda kv: -kv[1])))


def stack_high_water(elf: Path | str, inputs: Sequence[bytes] | None = None, **kwargs) -> int:
    """Bytes of stack used by the setup functions and ``function`` (see count_instructions)."""
    return count_instructions(elf, inputs, **kwargs).stack_bytes


# ---------------------------------------------------------------------------------------------
# qemu trace fallback


def _qemu_single_step_flags() -> list[str]:
    """One guest instruction per translation block: ``-singlestep`` before qemu 8.1."""
    completed = subprocess.run([QEMU, "--version"], capture_output=True, text=True, check=False)
    found = re.search(r"version (\d+)\.(\d+)", completed.stdout)
    version = (int(found.group(1)), int(found.group(2))) if found else (7, 2)
    return (["-accel", "tcg,one-insn-per-tb=on"] if version >= (8, 1) else ["-singlestep"])


def _count_with_qemu(elf: Path, buffers, function: str, limit: int,
                     timeout: float = 600.0) -> InstructionCount:
    """Count from a ``-d exec,nochain`` trace, one line per executed instruction.

    The trace (about 80 bytes per instruction) is streamed through a FIFO, never stored. A
    call starts where the pc reaches ``function``'s entry and ends where it reaches the
    return address (the instruction after the preceding ``bl``/``blx``).
    """
    image = _load_elf(elf)
    if function not in image.symbols:
        raise EmulatorError(f"{elf}: no symbol {function!r}")
    if shutil.which(QEMU) is None:
        raise FileNotFoundError(f"{QEMU} is not installed (apt-get install qemu-system-arm)")
    entry = image.symbols[function] & ~1
    code = [(paddr, data) for _vaddr, paddr, data, _memsz in image.segments if data]

    def wide(address: int) -> bool:
        for base, data in code:
            if base <= address < base + len(data) - 1:
                return (data[address - base + 1] >> 3) in (0b11101, 0b11110, 0b11111)
        raise EmulatorError(f"{elf}: no code at {address:#x}")

    pattern = re.compile(rb"Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/")
    per_call: list[int] = []
    tracker = {"previous": None, "back": None, "count": 0}

    def feed(line: bytes) -> None:
        found = pattern.match(line)
        if not found:
            return
        pc = int(found.group(1), 16)
        back = tracker["back"]
        if back is None:
            previous = tracker["previous"]
            if pc == entry and previous is not None:
                tracker["back"] = previous + (4 if wide(previous) else 2)
                tracker["count"] = 1
        elif pc == back:
            per_call.append(tracker["count"])
            tracker["back"] = None
        else:
            tracker["count"] += 1
            if tracker["count"] > limit:
                raise EmulatorError(f"{elf}: {function} did not return within {limit}")
        tracker["previous"] = pc

    with tempfile.TemporaryDirectory(prefix="flexarm-qemu-count-") as tmp:
        folder = Path(tmp)
        (folder / "in.bin").write_bytes(b"".join(b"".join(args) for args in buffers))
        fifo = folder / "trace.fifo"
        os.mkfifo(fifo)
        command = qemu_command(elf.resolve(), ["verify", "in.bin", "out.bin"], extra=[
            *_qemu_single_step_flags(), "-d", "exec,nochain", "-D", str(fifo)])
        start = time.perf_counter()
        process = subprocess.Popen(command, cwd=folder, stdin=subprocess.DEVNULL,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)  # qemu may not have opened it yet
        try:
            pending = b""
            while True:
                if time.perf_counter() - start > timeout:
                    raise EmulatorError(f"{elf}: qemu trace did not finish in {timeout} s")
                try:
                    chunk = os.read(fd, 1 << 20)
                except BlockingIOError:  # qemu is writing, nothing to read yet
                    select.select([fd], [], [], 0.1)
                    continue
                if chunk:
                    lines = (pending + chunk).split(b"\n")
                    pending = lines.pop()
                    for line in lines:
                        feed(line)
                    continue
                # end of file: qemu closed the log (or has not opened it yet)
                if process.poll() is not None:
                    break
                time.sleep(0.005)
            feed(pending)
            stderr = process.communicate(timeout=timeout)[1].decode(errors="replace")
        finally:
            os.close(fd)
            if process.poll() is None:
                _kill(process)
            process.communicate()
        seconds = time.perf_counter() - start
    if process.returncode != 0:
        raise EmulatorError(f"{elf}: exit status {process.returncode} under qemu: "
                            f"{stderr[-500:]}")
    if len(per_call) != len(buffers):
        raise EmulatorError(f"{elf}: traced {len(per_call)} calls of {function}, "
                            f"expected {len(buffers)}")
    return InstructionCount(function, per_call, {}, [], 0, seconds, "qemu")


# ---------------------------------------------------------------------------------------------
# binutils


def _binutil(tool: str, *args: str) -> str:
    if shutil.which(tool) is None:
        raise FileNotFoundError(f"{tool} is not installed (apt-get install binutils-arm-none-eabi)")
    completed = subprocess.run([tool, *args], capture_output=True, text=True, check=False)
    if completed.returncode != 0:
        raise RuntimeError(f"{tool} {' '.join(args)}: {completed.stderr.strip()}")
    return completed.stdout


def code_size(elf: Path | str) -> dict[str, int]:
    """``arm-none-eabi-size`` (Berkeley): text (code + rodata + vectors), data, bss; with
    flash = text + data and ram = data + bss (the stack is not included)."""
    lines = _binutil(SIZE, "-B", str(elf)).splitlines()
    text, data, bss = (int(v) for v in lines[1].split()[:3])
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


#: names of GCC's soft-float helpers (single, double, conversions, comparisons)
FLOAT_HELPER = re.compile(
    r"^(__aeabi_[fd]\w*|__aeabi_c[fd]\w*|__aeabi_u?[il]2[fd]|"
    r"__(add|sub|mul|div|neg|cmp|eq|ne|lt|le|gt|ge|unord)[sdtx]f[23]|"
    r"__float\w*|__fix\w*|__extend\w*|__trunc\w*|__pow[isd]f2)$")


def float_helpers(*paths: Path | str) -> list[str]:
    """Soft-float helper symbols (defined or referenced) in ELF or object files; [] = none."""
    found = set()
    for path in paths:
        for line in _binutil(NM, str(path)).splitlines():
            fields = line.split()
            if fields and FLOAT_HELPER.match(fields[-1]):
                found.add(fields[-1])
    return sorted(found)


def vfp_instructions(path: Path | str) -> list[str]:
    """Disassembled lines using VFP/NEON registers or instructions (``v...``); [] = none."""
    bad = []
    for line in _binutil(OBJDUMP, "-d", str(path)).splitlines():
        fields = line.split("\t")
        if len(fields) >= 3 and re.match(r"\s*[0-9a-f]+:$", fields[0]):
            mnemonic = fields[2].strip().split(" ")[0]
            # drop comments and branch targets ("d8 <f+0xd8>" is an address, not d8)
            operands = re.sub(r"@.*|[0-9a-f]*\s*<[^>]*>", "",
                              fields[3] if len(fields) > 3 else "")
            if mnemonic.startswith(("b", "cb")):
                operands = ""
            if mnemonic.startswith(("v", "fl", "fst", "fmr", "fmx")) or re.search(
                    r"\b([sd]\d+|fpscr|fpexc)\b", operands):
                bad.append(line.strip())
    return bad
