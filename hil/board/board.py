"""The emulated STM32F405: a Cortex-M4 core (unicorn) running an unchanged firmware ELF.

:class:`Board` loads the ELF's PT_LOAD segments into flash (the startup code copies .data
itself), maps the memory (flash 1 MiB at 0x08000000, SRAM 128 KiB at 0x20000000) and the
peripheral windows of :mod:`hil.board.peripherals`, starts the core at the reset vector, and
from then on runs it only up to the next WFI (:meth:`Board.run`): the firmware's idle point.

Interrupts: unicorn has no NVIC and does not handle EXC_RETURN, so the board takes
exceptions itself, as the core would (PM0214 2.3.7): it pushes the 8-word frame (4 more
bytes and xPSR bit 9 to keep SP 8-byte aligned), sets LR = 0xFFFFFFF9, IPSR and PC =
the vector; the handler's ``bx lr`` to EXC_RETURN arrives as unicorn's exception-exit
interrupt, where the board pops the frame and either tail-chains the next pending
exception or returns to the thread.  Exceptions are taken only where the core is idle
(WFI) or at a handler's return, never in the middle of thread code, and never nested;
an interrupt pending while PRIMASK = 1 at the WFI wakes the core and is taken right after
the ``cpsie i`` that follows it (the firmware's wait_for_event).

Time: the core runs as fast as the host lets it; simulated time moves by whole SysTick
periods (:meth:`Board.advance_period`).  Instructions are counted per block (a block hook,
each block's Thumb instructions counted once), so every period's count is exact.
"""

from __future__ import annotations

import ctypes
import hashlib
import mmap
import os
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

from reference.errors import RunFailedError

from . import peripherals as ph
from .registers import Peripheral

FLASH_BASE, FLASH_SIZE = 0x08000000, 1 << 20
SRAM_BASE, SRAM_SIZE = 0x20000000, 128 << 10
PAGE = 0x1000
TCG_BUFFER = 32 << 20  # unicorn's translated-code cache; the firmware needs well under 1 MiB
EXC_RETURN_THREAD_MSP = 0xFFFFFFF9
EXCP_EXCEPTION_EXIT = 8  # unicorn's interrupt number for a branch to EXC_RETURN
WFI, CPSIE_I = 0xBF30, 0xB662
RUN_LIMIT = 50_000_000  # instructions per run before the board calls it a runaway
COUNTER_SOURCE = Path(__file__).with_name("block_counter.c")
CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "flexarm" / "board"


class BoardError(RunFailedError):
    """The emulated firmware did something the board cannot go on from (the message says
    what and where: a fault, an unmapped access, a runaway loop, a halt)."""


@dataclass(frozen=True)
class Image:
    """An ELF's loadable segments and its symbols (name -> (address, size))."""

    segments: list[tuple[int, bytes]]  # (load address, bytes)
    symbols: dict[str, tuple[int, int]]

    @classmethod
    def load(cls, path: str | Path) -> Image:
        from elftools.elf.elffile import ELFFile

        with open(path, "rb") as stream:
            elf = ELFFile(stream)
            if elf["e_machine"] != "EM_ARM" or elf.elfclass != 32:
                raise BoardError(f"{path}: not a 32-bit ARM ELF")
            segments = [(s["p_paddr"], s.data()) for s in elf.iter_segments()
                        if s["p_type"] == "PT_LOAD" and s["p_filesz"]]
            table = elf.get_section_by_name(".symtab")
            if table is None:
                raise BoardError(f"{path}: no symbol table (do not strip the ELF)")
            symbols = {}
            for sym in table.iter_symbols():
                if sym.name and sym["st_info"]["type"] in ("STT_OBJECT", "STT_FUNC"):
                    symbols.setdefault(sym.name, (sym["st_value"], sym["st_size"]))
        for address, data in segments:
            if not FLASH_BASE <= address < address + len(data) <= FLASH_BASE + FLASH_SIZE:
                raise BoardError(f"{path}: a segment at {address:#x} is outside the flash")
        return cls(segments, symbols)

    def address(self, name: str) -> int:
        if name not in self.symbols:
            raise BoardError(f"the firmware has no symbol {name}")
        return self.symbols[name][0]


#: unicorn's uc_cb_mmio_read_t and uc_cb_mmio_write_t
_MMIO_READ = ctypes.CFUNCTYPE(ctypes.c_uint64, ctypes.c_void_p, ctypes.c_uint64, ctypes.c_uint,
                              ctypes.c_void_p)
_MMIO_WRITE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_uint64, ctypes.c_uint,
                               ctypes.c_uint64, ctypes.c_void_p)
#: unicorn's uc_cb_hookintr_t
_HOOK_INTR = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_uint32, ctypes.c_void_p)


class _Counter(ctypes.Structure):
    """block_counter.c's ``block_counter``."""

    _fields_ = [("instructions", ctypes.c_uint64), ("blocks", ctypes.c_uint64),
                ("outside", ctypes.c_uint64), ("flash", ctypes.c_void_p),
                ("flash_base", ctypes.c_uint64), ("flash_size", ctypes.c_uint64),
                ("limit", ctypes.c_uint64), ("stop", ctypes.c_void_p),
                ("limited", ctypes.c_uint32), ("known", ctypes.c_void_p)]


def _counter_library() -> ctypes.CDLL:
    """block_counter.c compiled once into the cache (keyed by its source's hash)."""
    source = COUNTER_SOURCE.read_bytes()
    library = CACHE / f"block_counter-{hashlib.sha256(source).hexdigest()[:16]}.so"
    if not library.is_file():
        CACHE.mkdir(parents=True, exist_ok=True)
        partial = library.with_suffix(f".{os.getpid()}.tmp")
        try:
            subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(partial),
                            str(COUNTER_SOURCE)], check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError) as error:
            raise BoardError(f"cannot compile {COUNTER_SOURCE.name} (needs a C compiler, "
                             f"cc): {error}") from error
        partial.replace(library)
    return ctypes.CDLL(str(library))


class _Batch:
    """Registers read or written together in one call of the C API (uc_reg_*_batch)."""

    def __init__(self, board: Board, registers: list[int]):
        n = len(registers)
        self._board = board
        self._n = n
        self._ids = (ctypes.c_int * n)(*registers)
        self._values = (ctypes.c_uint32 * n)()
        base = ctypes.addressof(self._values)
        self._pointers = (ctypes.c_void_p * n)(*[base + 4 * i for i in range(n)])

    def read(self) -> list[int]:
        self._board._uclib.uc_reg_read_batch(self._board._uch, self._ids, self._pointers,
                                             self._n)
        return list(self._values)

    def write(self, *values: int) -> None:
        for i, value in enumerate(values):
            self._values[i] = value & 0xFFFFFFFF
        self._board._uclib.uc_reg_write_batch(self._board._uch, self._ids, self._pointers,
                                              self._n)


def sram_backing(path: str | Path) -> tuple[mmap.mmap, int]:
    """The board's SRAM as a file mapped shared (created, or resized to 128 KiB: new bytes
    read 0), and its address: what the firmware writes there outlives this process, as SRAM
    outlives a reset of the part (a new file is a power-on). The firmware's start-up then
    re-initialises .data, .bss and the stack, and its .noinit section (the retained controller
    state) is what the last run left."""
    with open(path, "a+b") as handle:
        if os.fstat(handle.fileno()).st_size != SRAM_SIZE:
            handle.truncate(SRAM_SIZE)
        backing = mmap.mmap(handle.fileno(), SRAM_SIZE, mmap.MAP_SHARED,
                            mmap.PROT_READ | mmap.PROT_WRITE)
    return backing, ctypes.addressof(ctypes.c_char.from_buffer(backing))


class Board:
    """One STM32F405 running ``elf``; ``flash_words`` patches named words of the flash image
    (e.g. the firmware's option words) before reset."""

    def __init__(self, elf: str | Path, flash_words: dict[str, list[int]] | None = None,
                 sram_file: str | Path | None = None):
        import unicorn
        from unicorn import arm_const as arm

        self._uc_mod, self._arm = unicorn, arm
        self.image = Image.load(elf)
        self.elf = Path(elf)
        uc = self.uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB
                                  | unicorn.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(arm.UC_CPU_ARM_CORTEX_M4)
        uc.ctl_set_tcg_buffer_size(TCG_BUFFER)  # the default (1 GiB) fails in a small guest
        from unicorn.unicorn_py3.unicorn import uclib

        self._uclib, self._uch = uclib, uc._uch
        self._word = ctypes.c_uint32()
        self._word_ref = ctypes.byref(self._word)
        self._frame = ctypes.create_string_buffer(32)  # one exception frame
        self._bytes4 = ctypes.create_string_buffer(4)  # one word of memory
        r = arm
        self._entry_regs = _Batch(self, [r.UC_ARM_REG_SP, r.UC_ARM_REG_XPSR, r.UC_ARM_REG_R0,
                                         r.UC_ARM_REG_R1, r.UC_ARM_REG_R2, r.UC_ARM_REG_R3,
                                         r.UC_ARM_REG_R12, r.UC_ARM_REG_LR])
        self._entry_set = _Batch(self, [r.UC_ARM_REG_SP, r.UC_ARM_REG_LR, r.UC_ARM_REG_IPSR])
        self._exit_regs = _Batch(self, [r.UC_ARM_REG_PC, r.UC_ARM_REG_SP])
        self._exit_set = _Batch(self, [r.UC_ARM_REG_R0, r.UC_ARM_REG_R1, r.UC_ARM_REG_R2,
                                       r.UC_ARM_REG_R3, r.UC_ARM_REG_R12, r.UC_ARM_REG_LR,
                                       r.UC_ARM_REG_SP, r.UC_ARM_REG_XPSR, r.UC_ARM_REG_IPSR,
                                       r.UC_ARM_REG_PC])
        self._flash = ctypes.create_string_buffer(FLASH_SIZE)  # erased flash reads 0xFF
        ctypes.memset(self._flash, 0xFF, FLASH_SIZE)
        for address, data in self.image.segments:
            ctypes.memmove(ctypes.addressof(self._flash) + address - FLASH_BASE, data, len(data))
        for name, words in (flash_words or {}).items():
            packed = struct.pack(f"<{len(words)}I", *words)
            at, size = self.image.symbols.get(name, (0, 0))
            if not (FLASH_BASE <= at and at + len(packed) <= FLASH_BASE + FLASH_SIZE
                    and len(packed) <= size):
                raise BoardError(f"{self.elf}: {name} is not a flash object of at least "
                                 f"{len(packed)} bytes")
            ctypes.memmove(ctypes.addressof(self._flash) + self.image.address(name) - FLASH_BASE,
                           packed, len(packed))
        uc.mem_map_ptr(FLASH_BASE, FLASH_SIZE, unicorn.UC_PROT_READ | unicorn.UC_PROT_EXEC,
                       ctypes.addressof(self._flash))
        self._sram = None
        if sram_file is None:
            uc.mem_map(SRAM_BASE, SRAM_SIZE)        # power-on: zeroed
        else:                                       # kept across a reset (see sram_backing)
            self._sram, address = sram_backing(sram_file)
            uc.mem_map_ptr(SRAM_BASE, SRAM_SIZE, unicorn.UC_PROT_ALL, address)
        self.scs = ph.SystemControl()
        self.can = ph.BxCan()
        self.peripherals: list[Peripheral] = [
            ph.rcc(), ph.flash_interface(), ph.gpio("A", 0x40020000), ph.gpio("B", 0x40020400),
            self.can.peripheral, self.scs.peripheral]
        self.scs.lines[ph.CAN1_RX0_IRQ] = self.can.rx0_line
        self._map_peripherals()
        self._intr_callback = _HOOK_INTR(self._on_interrupt_guarded)
        self._add_native_hook(unicorn.UC_HOOK_INTR, self._intr_callback, None)
        uc.hook_add(unicorn.UC_HOOK_MEM_UNMAPPED | unicorn.UC_HOOK_MEM_PROT, self._on_bad_access)
        stop = ctypes.cast(uclib.uc_emu_stop, ctypes.c_void_p).value
        self._known = (ctypes.c_uint32 * (FLASH_SIZE // 2))()  # block_counter.c's cache
        self._count = _Counter(0, 0, 0, ctypes.addressof(self._flash), FLASH_BASE, FLASH_SIZE,
                               RUN_LIMIT, stop, 0, ctypes.addressof(self._known))
        self._add_native_block_hook()
        self.period_start = 0         # self.instructions at the last period boundary
        self.periods: list[int] = []  # instructions executed in each period that ended
        self.exceptions_taken = {ph.SYSTICK_EXCEPTION: 0, ph.IRQ_BASE + ph.CAN1_RX0_IRQ: 0}
        self.sleeping = False
        self.halted: str | None = None
        self._fault: str | None = None
        vector = FLASH_BASE  # BOOT0 = 0: flash aliased at 0, the vector table at its start
        sp, reset = struct.unpack("<II", uc.mem_read(vector, 8))
        uc.reg_write(arm.UC_ARM_REG_MSP, sp)
        uc.reg_write(arm.UC_ARM_REG_SP, sp)
        self.pc = reset | 1

    # --- memory map -------------------------------------------------------------------------

    def _map_peripherals(self) -> None:
        """One mmio window per 4 KiB page holding peripherals.  The callbacks are ctypes
        functions given to the C API, dispatching by a table from the page offset to the
        register's reader or writer (:meth:`Peripheral.reader`; about 50 accesses per
        control step)."""
        pages: dict[int, tuple[dict, dict]] = {}
        for p in self.peripherals:
            for address in range(p.base, p.base + p.size):
                page = address & ~(PAGE - 1)
                readers, writers = pages.setdefault(page, ({}, {}))
                readers[address - page] = p.reader(address - p.base)
                writers[address - page] = p.writer(address - p.base)
        self._mmio_callbacks = []  # ctypes keeps no reference of its own
        for page, (readers, writers) in pages.items():
            def read(_uc, offset, size, _data, page=page, readers=readers):
                reader = readers.get(offset)
                if reader is None:
                    return self._unmapped("read", page + offset)
                return reader(size)

            def write(_uc, offset, size, value, _data, page=page, writers=writers):
                writer = writers.get(offset)
                if writer is None:
                    self._unmapped("write", page + offset)
                else:
                    writer(size, value)

            callbacks = (_MMIO_READ(read), _MMIO_WRITE(write))
            self._mmio_callbacks.append(callbacks)
            status = self._uclib.uc_mmio_map(self._uch, page, PAGE,
                                             ctypes.cast(callbacks[0], ctypes.c_void_p), None,
                                             ctypes.cast(callbacks[1], ctypes.c_void_p), None)
            if status != 0:
                raise BoardError(f"unicorn: cannot map the peripherals at {page:#x} "
                                 f"(error {status})")

    def _unmapped(self, what: str, address: int) -> int:
        self._fault = f"{what} of {address:#010x}: no peripheral modelled there"
        self._uclib.uc_emu_stop(self._uch)
        return 0

    def _on_bad_access(self, uc, access, address, size, value, _data) -> bool:
        self._fault = (f"access to unmapped memory at {address:#010x} (size {size}) near pc "
                       f"{uc.reg_read(self._arm.UC_ARM_REG_PC):#010x}")
        return False

    def _add_native_block_hook(self) -> None:
        """block_counter.c's hook on every block, registered through the C API (no Python
        runs per block)."""
        self._counter_lib = _counter_library()
        self._add_native_hook(self._uc_mod.UC_HOOK_BLOCK, self._counter_lib.block_counter_hook,
                              ctypes.pointer(self._count))

    def _add_native_hook(self, kind: int, callback, data) -> None:
        """``callback`` (a C function or a ctypes one) as a hook of ``kind`` on all addresses,
        through the C API: no binding wrapper runs per call."""
        handle = ctypes.c_size_t()
        status = self._uclib.uc_hook_add(self._uch, ctypes.byref(handle), kind,
                                         ctypes.cast(callback, ctypes.c_void_p),
                                         ctypes.cast(data, ctypes.c_void_p), 1, 0)
        if status != 0:
            raise BoardError(f"unicorn: cannot add hook {kind} (error {status})")

    @property
    def instructions(self) -> int:
        """Instructions executed since reset (every block counted once per execution)."""
        return self._count.instructions

    # --- registers (the C API through ctypes: a quarter of the binding's cost per call) -------

    def _reg(self, reg: int) -> int:
        self._uclib.uc_reg_read(self._uch, reg, self._word_ref)
        return self._word.value

    def _set(self, reg: int, value: int) -> None:
        self._word.value = value & 0xFFFFFFFF
        self._uclib.uc_reg_write(self._uch, reg, self._word_ref)

    def _halfword(self, address: int) -> int:
        """A Thumb halfword of the code: from the flash image, else through unicorn."""
        if FLASH_BASE <= address < FLASH_BASE + FLASH_SIZE - 1:
            return struct.unpack_from("<H", self._flash, address - FLASH_BASE)[0]
        return struct.unpack("<H", self.uc.mem_read(address, 2))[0]

    # --- symbols ---------------------------------------------------------------------------

    def word(self, address: int) -> int:
        """The 32-bit word at ``address`` (one C API call: cheap enough for every frame)."""
        self._uclib.uc_mem_read(self._uch, address, self._bytes4, 4)
        return int.from_bytes(self._bytes4.raw, "little")

    def read_u32(self, name: str) -> int:
        return struct.unpack("<I", self.uc.mem_read(self.image.address(name), 4))[0]

    def read_u8(self, name: str) -> int:
        return self.uc.mem_read(self.image.address(name), 1)[0]

    # --- exceptions -------------------------------------------------------------------------

    def _enter(self, exception: int, return_pc: int) -> None:
        """Pushes the exception frame (PM0214 2.3.7) and starts the handler."""
        self.scs.acknowledge(exception)
        self.exceptions_taken[exception] = self.exceptions_taken.get(exception, 0) + 1
        sp, xpsr, r0, r1, r2, r3, r12, lr = self._entry_regs.read()
        xpsr |= 1 << 24
        pad = sp & 4
        sp -= 32 + pad
        if pad:
            xpsr |= 1 << 9
        struct.pack_into("<8I", self._frame, 0, r0, r1, r2, r3, r12, lr, return_pc & ~1, xpsr)
        self._uclib.uc_mem_write(self._uch, sp, self._frame, 32)
        self._entry_set.write(sp, EXC_RETURN_THREAD_MSP, exception)
        handler = struct.unpack_from("<I", self._flash, 4 * exception)[0]
        self.pc = handler | 1
        self.sleeping = False

    def _on_interrupt_guarded(self, _uc, intno: int, _data) -> None:
        """The hook as unicorn calls it: an error in the model stops the core and is named
        (ctypes would only print it and let the core run on)."""
        try:
            self._on_interrupt(intno)
        except Exception as error:  # noqa: BLE001 - reported by run() as the board's error
            self._fault = f"board model error at an exception return: {error!r}"
            self._uclib.uc_emu_stop(self._uch)

    def _on_interrupt(self, intno: int) -> None:
        arm = self._arm
        if intno != EXCP_EXCEPTION_EXIT:
            self._fault = (f"CPU exception {intno} at pc "
                           f"{self._reg(arm.UC_ARM_REG_PC):#010x} (a fault the firmware "
                           f"has no handler for)")
            self._uclib.uc_emu_stop(self._uch)
            return
        exc_return, sp = self._exit_regs.read()
        if exc_return | 1 != EXC_RETURN_THREAD_MSP:
            self._fault = f"EXC_RETURN {exc_return | 1:#010x}: only 0xFFFFFFF9 is modelled"
            self._uclib.uc_emu_stop(self._uch)
            return
        self._uclib.uc_mem_read(self._uch, sp, self._frame, 32)
        r0, r1, r2, r3, r12, lr, pc, xpsr = struct.unpack_from("<8I", self._frame)
        sp += 32 + (4 if xpsr & 1 << 9 else 0)
        pending = self.scs.pending()
        self._exit_set.write(r0, r1, r2, r3, r12, lr, sp, xpsr & ~(1 << 9), xpsr & 0x1FF,
                             pc | 1)
        if pending:  # tail-chain: the next handler starts without returning to the thread
            self._enter(pending[0], pc)
            self._set(arm.UC_ARM_REG_PC, self.pc)

    # --- running ----------------------------------------------------------------------------

    def run(self) -> None:
        """Runs the core until it sleeps (WFI) with no interrupt it could take."""
        arm = self._arm
        if self.halted:
            return
        while True:
            if self.sleeping:
                pending = self.scs.pending()
                if not pending:
                    return
                primask = self._reg(arm.UC_ARM_REG_PRIMASK) & 1
                at = self.pc & ~1
                if primask:
                    following = self._halfword(at)
                    if following != CPSIE_I:
                        self.halted = (f"the firmware halted: WFI with interrupts masked at "
                                       f"{at - 2:#010x} (firmware_halt)")
                        return
                    self._set(arm.UC_ARM_REG_PRIMASK, 0)  # the cpsie i ...
                    at += 2                                  # ... then the interrupt
                self._enter(pending[0], at)
            self._count.limit = self.instructions + RUN_LIMIT
            status = self._uclib.uc_emu_start(self._uch, self.pc, 0, 0, 0)
            if status != 0:
                raise BoardError(self._fault or f"unicorn: {self._uc_mod.UcError(status)} at "
                                 f"pc {self._reg(arm.UC_ARM_REG_PC):#010x}")
            if self._fault:
                raise BoardError(self._fault)
            self.pc = self._reg(arm.UC_ARM_REG_PC) | 1
            previous = self._halfword((self.pc & ~1) - 2)
            if previous != WFI:
                if self._count.limited:
                    raise BoardError(f"runaway: {RUN_LIMIT:,} instructions without a WFI, "
                                     f"pc {self.pc & ~1:#010x}")
                raise BoardError(f"the core stopped at {self.pc & ~1:#010x}, not at a WFI")
            self.sleeping = True

    def advance_period(self) -> int:
        """Simulated time moves to the next SysTick expiry; returns the instructions the core
        executed in the period that ended (``periods`` keeps them all)."""
        executed = self.instructions - self.period_start
        self.periods.append(executed)
        self.period_start = self.instructions
        self.scs.systick_expired()
        return executed

    def deliver(self, frames: list[ph.Frame]) -> dict[str, int]:
        """Frames from the bus, in order: each waits for room in FIFO0 (the core runs, and
        its interrupt empties the FIFO, between arrivals, as at 1 Mbit/s a frame takes 135 us
        against a few microseconds of ISR); returns how each fared (:meth:`BxCan.receive`)."""
        fates: dict[str, int] = {}
        for frame in frames:
            if not self.can.fifo_room():
                self.run()
            fate = self.can.receive(frame)
            fates[fate] = fates.get(fate, 0) + 1
        self.run()
        return fates
