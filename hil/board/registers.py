"""Memory-mapped registers described as data: one :class:`Register` per RM0090 register.

A peripheral (:class:`Peripheral`) is a base address and a table of registers; each register
has an offset, a reset value, an access kind and, where the hardware does more than store
the word, a ``read`` or ``write`` function of the peripheral's model.  The board dispatches
every guest access in the peripheral's window to the table (:meth:`Peripheral.read`,
:meth:`Peripheral.write`); an access to an offset that is not in the table is counted in
``unmodelled`` (reads answer 0), never silently stored.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

#: access kinds (RM0090 1.1): rw store; r read-only (writes ignored); rc_w1 bits cleared by
#: writing 1; w write-only (reads answer 0)
ACCESS = ("rw", "r", "rc_w1", "w")


@dataclass(frozen=True)
class Register:
    """One register: ``name`` as RM0090 spells it, byte ``offset``, ``reset`` value."""

    name: str
    offset: int
    reset: int = 0
    access: str = "rw"
    doc: str = ""
    read: Callable[[], int] | None = None           # computed value (else the stored word)
    write: Callable[[int, int], None] | None = None  # (new, old) after the access rule
    width: int = 4                                   # bytes; 1 for the NVIC priority bytes

    def __post_init__(self) -> None:
        if self.access not in ACCESS:
            raise ValueError(f"{self.name}: access {self.access!r} is not one of {ACCESS}")


@dataclass
class Peripheral:
    """A window of ``size`` bytes at ``base`` holding ``registers``; ``value`` the stored words."""

    name: str
    base: int
    size: int
    registers: list[Register] = field(default_factory=list)
    value: dict[int, int] = field(default_factory=dict, init=False)
    unmodelled: Counter = field(default_factory=Counter, init=False)

    def __post_init__(self) -> None:
        self._by_offset: dict[int, Register] = {}
        for reg in self.registers:
            self.add(reg)

    def add(self, reg: Register) -> None:
        if reg.offset in self._by_offset:
            raise ValueError(f"{self.name}: {reg.name} and {self._by_offset[reg.offset].name} "
                             f"share offset {reg.offset:#x}")
        self._by_offset[reg.offset] = reg
        self.value[reg.offset] = reg.reset

    def reset(self) -> None:
        for offset, reg in self._by_offset.items():
            self.value[offset] = reg.reset

    def register(self, name: str) -> Register:
        for reg in self._by_offset.values():
            if reg.name == name:
                return reg
        raise KeyError(f"{self.name} has no register {name}")

    def __getitem__(self, name: str) -> int:
        """The stored word of register ``name`` (model-side access, not counted)."""
        return self.value[self.register(name).offset]

    def __setitem__(self, name: str, word: int) -> None:
        self.value[self.register(name).offset] = word & 0xFFFFFFFF

    def reader(self, offset: int) -> Callable[[int], int]:
        """:meth:`read` at ``offset`` as a function of the access size, the register looked
        up once (the board calls it on every guest access: one Python call, no lookup)."""
        reg, slow = self._by_offset.get(offset), self.read
        if reg is None or reg.access == "w":
            return lambda size: slow(offset, size)
        width, compute, value = reg.width, reg.read, self.value
        if compute is not None:
            return lambda size: compute() if size == width else slow(offset, size)
        return lambda size: value[offset] if size == width else slow(offset, size)

    def writer(self, offset: int) -> Callable[[int, int], None]:
        """:meth:`write` at ``offset`` as a function of (size, data), as :meth:`reader`."""
        reg, slow = self._by_offset.get(offset), self.write
        if reg is None or reg.access == "r":
            return lambda size, data: slow(offset, size, data)
        width, behaviour, value = reg.width, reg.write, self.value
        mask = (1 << (8 * width)) - 1
        clear = reg.access == "rc_w1"

        def write(size: int, data: int) -> None:
            if size != width:
                slow(offset, size, data)
                return
            old = value[offset]
            new = old & ~data if clear else data & mask
            value[offset] = new
            if behaviour is not None:
                behaviour(new, old)

        return write

    def read(self, offset: int, size: int) -> int:
        reg = self._by_offset.get(offset)
        if reg is not None and size == reg.width:  # the common case, kept short
            if reg.read is not None:
                return reg.read()
            return 0 if reg.access == "w" else self.value[offset]
        base = offset & ~3
        reg = self._by_offset.get(offset) or self._by_offset.get(base)
        if reg is None:
            self.unmodelled[f"read {self.base + offset:#010x}"] += 1
            return 0
        if reg.access == "w":
            return 0
        word = reg.read() if reg.read is not None else self.value[reg.offset]
        if reg.offset != offset:  # a byte or halfword inside a word register
            word >>= 8 * (offset - reg.offset)
        return word & ((1 << (8 * size)) - 1)

    def write(self, offset: int, size: int, data: int) -> None:
        reg = self._by_offset.get(offset)
        if reg is None and size < 4 and (offset & ~3) in self._by_offset:
            reg = self._by_offset[offset & ~3]  # narrow store into a word register
            shift = 8 * (offset - reg.offset)
            mask = ((1 << (8 * size)) - 1) << shift
            data = (self.value[reg.offset] & ~mask) | ((data << shift) & mask)
        if reg is None:
            self.unmodelled[f"write {self.base + offset:#010x}"] += 1
            return
        old = self.value[reg.offset]
        if reg.access == "r":
            return
        new = old & ~data if reg.access == "rc_w1" else data & ((1 << (8 * reg.width)) - 1)
        self.value[reg.offset] = new
        if reg.write is not None:
            reg.write(new, old)

    def table(self) -> list[tuple[str, int, int, str, str]]:
        """(name, address, reset, access, doc) of every register, by address."""
        return [(r.name, self.base + r.offset, r.reset, r.access, r.doc)
                for r in sorted(self._by_offset.values(), key=lambda r: r.offset)]
