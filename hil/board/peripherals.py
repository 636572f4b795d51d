"""The STM32F405's peripherals that the firmware touches, modelled register by register.

Register names, offsets and reset values are RM0090's (Rev 19): RCC (6.3), FLASH (3.9),
GPIO (8.4), the Cortex-M4 system control space (SysTick, NVIC, SCB: PM0214 4.2-4.5) and bxCAN
(32.9).  Each model is a :class:`~hil.board.registers.Peripheral` (a table of registers) plus
the little behaviour the hardware adds to storing a word; the table in this package's
README lists every register.  What is not modelled is said in each class.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from .registers import Peripheral, Register

# ---------------------------------------------------------------------------------------------
# clocks and flash


def rcc() -> Peripheral:
    """RCC at 0x40023800: the oscillators and the PLL are ready as soon as they are switched
    on (a real HSE takes about 2 ms, the PLL about 100 us); the system clock switch reports
    the selected source at once.  The enable registers only store (no clock gating)."""
    p = Peripheral("RCC", 0x40023800, 0x400)

    def cr_written(new: int, _old: int) -> None:
        ready = 0
        for on, rdy in ((0, 1), (16, 17), (24, 25)):  # HSION/HSIRDY, HSEON/HSERDY, PLL
            if new >> on & 1:
                ready |= 1 << rdy
        p["CR"] = (new & ~((1 << 1) | (1 << 17) | (1 << 25))) | ready

    def cfgr_written(new: int, _old: int) -> None:
        p["CFGR"] = (new & ~0xC) | ((new & 0x3) << 2)  # SWS = SW

    for reg in (
        Register("CR", 0x00, 0x00000083, doc="HSEON 16 -> HSERDY 17, PLLON 24 -> PLLRDY 25, "
                                             "HSION 0 -> HSIRDY 1 at once", write=cr_written),
        Register("PLLCFGR", 0x04, 0x24003010, doc="stored (PLLM/N/P/Q, PLLSRC)"),
        Register("CFGR", 0x08, 0x00000000, doc="SWS (3:2) = SW (1:0) at once; prescalers "
                                               "stored", write=cfgr_written),
        Register("AHB1ENR", 0x30, 0x00100000, doc="stored (GPIOBEN 1)"),
        Register("APB1ENR", 0x40, 0x00000000, doc="stored (CAN1EN 25)"),
    ):
        p.add(reg)
    return p


def flash_interface() -> Peripheral:
    """FLASH interface at 0x40023C00: ACR stored (LATENCY 2:0 = wait states; PRFTEN, ICEN,
    DCEN); the wait states are read by the cycle model, not applied to the core."""
    return Peripheral("FLASH", 0x40023C00, 0x400, [
        Register("ACR", 0x00, 0x00000000, doc="LATENCY (2:0) wait states, PRFTEN 8, ICEN 9, "
                                              "DCEN 10: stored")])


def gpio(port: str, base: int) -> Peripheral:
    """GPIOx: storage only (the CAN pins' alternate function; no pin levels)."""
    reset = {"A": (0xA8000000, 0x00000000, 0x64000000),
             "B": (0x00000280, 0x000000C0, 0x00000100)}[port]
    return Peripheral(f"GPIO{port}", base, 0x400, [
        Register("MODER", 0x00, reset[0], doc="stored"),
        Register("OTYPER", 0x04, 0, doc="stored"),
        Register("OSPEEDR", 0x08, reset[1], doc="stored"),
        Register("PUPDR", 0x0C, reset[2], doc="stored"),
        Register("IDR", 0x10, 0, "r", doc="reads 0"),
        Register("ODR", 0x14, 0, doc="stored"),
        Register("BSRR", 0x18, 0, "w", doc="ignored"),
        Register("LCKR", 0x1C, 0, doc="stored"),
        Register("AFRL", 0x20, 0, doc="stored"),
        Register("AFRH", 0x24, 0, doc="stored (AF9 = CAN1 on PB8/PB9)"),
    ])


# ---------------------------------------------------------------------------------------------
# the core's system control space: SysTick, NVIC, SCB

#: exception numbers (PM0214 2.3.2)
SYSTICK_EXCEPTION = 15
IRQ_BASE = 16
CAN1_RX0_IRQ = 20


class SystemControl:
    """SysTick, NVIC and the SCB registers at 0xE000E000 (one 4 KiB window).

    SysTick (PM0214 4.5) does not count with the instructions: the board advances simulated
    time a period at a time (:meth:`Board.advance_period`), which sets COUNTFLAG and, with
    TICKINT, pends exception 15.  The NVIC keeps enable, pending and priority per IRQ; an
    interrupt line of a peripheral model (``lines``) is level-sensitive: the IRQ is pending
    while the line is high, as the bxCAN's are.  SCB: ICSR's PENDSTSET/PENDSTCLR, VTOR and
    SHPR3 (SysTick's priority); the rest of the SCB is not modelled (the firmware never
    touches it: no FPU, no fault handlers, no PendSV)."""

    def __init__(self) -> None:
        self.systick_pending = False
        self.enabled = 0       # ISER0..2 as one 96-bit mask
        self.soft_pending = 0  # ISPR0..2 bits set by software
        self.lines: dict[int, object] = {}  # IRQ -> callable() -> bool (level)
        p = self.peripheral = Peripheral("SCS", 0xE000E000, 0x1000)

        def csr_read() -> int:
            word = p.value[0x010]
            p.value[0x010] = word & ~(1 << 16)  # COUNTFLAG clears on read
            return word

        def set_enable(new: int, old: int, index: int, setting: bool) -> None:
            bits = new << (32 * index)
            self.enabled = self.enabled | bits if setting else self.enabled & ~bits
            word = (self.enabled >> (32 * index)) & 0xFFFFFFFF
            p.value[0x100 + 4 * index] = p.value[0x180 + 4 * index] = word

        def set_pending(new: int, index: int, setting: bool) -> None:
            bits = new << (32 * index)
            self.soft_pending = self.soft_pending | bits if setting else \
                self.soft_pending & ~bits
            word = (self.soft_pending >> (32 * index)) & 0xFFFFFFFF
            p.value[0x200 + 4 * index] = p.value[0x280 + 4 * index] = word

        def icsr_written(new: int, _old: int) -> None:
            if new >> 26 & 1:
                self.systick_pending = True
            if new >> 25 & 1:
                self.systick_pending = False
            p.value[0xD04] = 0

        def icsr_read() -> int:
            return int(self.systick_pending) << 26

        p.add(Register("SYST_CSR", 0x010, 0, doc="ENABLE 0, TICKINT 1, CLKSOURCE 2 stored; "
                                                 "COUNTFLAG 16 set per period, cleared on read",
                       read=csr_read))
        p.add(Register("SYST_RVR", 0x014, 0, doc="RELOAD (23:0): the period is RELOAD + 1 "
                                                 "core cycles"))
        p.add(Register("SYST_CVR", 0x018, 0, doc="any write clears it; reads the stored word "
                                                 "(time moves a period at a time)",
                       write=lambda new, old: p.value.__setitem__(0x018, 0)))
        p.add(Register("SYST_CALIB", 0x01C, 0x40002904, "r", doc="read-only (TENMS 0x2904)"))
        for i in range(3):
            p.add(Register(f"NVIC_ISER{i}", 0x100 + 4 * i, 0, doc="write 1: enable IRQ",
                           write=lambda new, old, i=i: set_enable(new, old, i, True)))
            p.add(Register(f"NVIC_ICER{i}", 0x180 + 4 * i, 0, doc="write 1: disable IRQ",
                           write=lambda new, old, i=i: set_enable(new, old, i, False)))
            p.add(Register(f"NVIC_ISPR{i}", 0x200 + 4 * i, 0, doc="write 1: pend IRQ",
                           write=lambda new, old, i=i: set_pending(new, i, True)))
            p.add(Register(f"NVIC_ICPR{i}", 0x280 + 4 * i, 0, doc="write 1: unpend IRQ",
                           write=lambda new, old, i=i: set_pending(new, i, False)))
        for i in range(21):  # IPR0..IPR20: 82 priority bytes (IRQ 4i .. 4i+3)
            p.add(Register(f"NVIC_IPR{i}", 0x400 + 4 * i, 0, doc="priority bytes, stored"))
        p.add(Register("ICSR", 0xD04, 0, doc="PENDSTSET 26 / PENDSTCLR 25 pend or unpend "
                                             "SysTick", read=icsr_read, write=icsr_written))
        p.add(Register("VTOR", 0xD08, 0, doc="vector table offset; 0: the flash alias"))
        p.add(Register("SHPR3", 0xD20, 0, doc="SysTick priority in bits 31:24"))

    def priority(self, exception: int) -> int:
        if exception == SYSTICK_EXCEPTION:
            return self.peripheral.value[0xD20] >> 24
        irq = exception - IRQ_BASE
        word = self.peripheral.value[0x400 + 4 * (irq // 4)]
        return (word >> (8 * (irq % 4))) & 0xF0  # STM32F4: 4 priority bits

    def pending(self) -> list[int]:
        """Exceptions pending and enabled, highest priority (lowest value) first."""
        found = [SYSTICK_EXCEPTION] if self.systick_pending else []
        for irq, line in self.lines.items():
            if self.enabled >> irq & 1 and line():
                found.append(IRQ_BASE + irq)
        soft = self.soft_pending & self.enabled
        while soft:
            irq = (soft & -soft).bit_length() - 1
            soft &= soft - 1
            if IRQ_BASE + irq not in found:
                found.append(IRQ_BASE + irq)
        return sorted(found, key=lambda e: (self.priority(e), e))

    def acknowledge(self, exception: int) -> None:
        """The core takes ``exception``: its pending state clears (a level line stays)."""
        if exception == SYSTICK_EXCEPTION:
            self.systick_pending = False
        else:
            self.soft_pending &= ~(1 << (exception - IRQ_BASE))

    def systick_period(self) -> int | None:
        """Core cycles per SysTick period, None while SysTick is off or its interrupt is."""
        csr = self.peripheral.value[0x010]
        if csr & 0b11 != 0b11:
            return None
        return (self.peripheral.value[0x014] & 0xFFFFFF) + 1

    def systick_expired(self) -> None:
        """One period has passed: COUNTFLAG, and the exception when TICKINT is set."""
        csr = self.peripheral.value[0x010]
        self.peripheral.value[0x010] = csr | (1 << 16)
        if csr & 0b11 == 0b11:
            self.systick_pending = True


# ---------------------------------------------------------------------------------------------
# bxCAN


@dataclass(frozen=True)
class Frame:
    """A classic CAN frame: identifier (11 or 29 bits), IDE, RTR, DLC and up to 8 data bytes."""

    can_id: int
    extended: bool = False
    remote: bool = False
    dlc: int = 0
    data: bytes = b""

    def identifier_word(self) -> int:
        """The frame in the layout of CAN_RIxR / CAN_TIxR and of the 32-bit filters:
        STID 31:21 (or EXID 31:3), IDE 2, RTR 1."""
        if self.extended:
            return (self.can_id & 0x1FFFFFFF) << 3 | 1 << 2 | int(self.remote) << 1
        return (self.can_id & 0x7FF) << 21 | int(self.remote) << 1

    def identifier_half(self) -> int:
        """The 16-bit filter layout: STID 15:5, RTR 4, IDE 3, EXID[17:15] 2:0."""
        if self.extended:
            exid = self.can_id & 0x1FFFFFFF
            return (exid >> 18) << 5 | int(self.remote) << 4 | 1 << 3 | (exid >> 15) & 0x7
        return (self.can_id & 0x7FF) << 5 | int(self.remote) << 4


def _le_word(data: bytes) -> int:
    return int.from_bytes(data[:4].ljust(4, b"\0"), "little")


class BxCan:
    """CAN1 at 0x40006400 (RM0090 32): 3 transmit mailboxes, receive FIFO0 (3 deep) with
    overrun, the 28 filter banks (scale, mode, FIFO assignment, activation), the MCR/MSR
    mode handshake and the interrupt lines of FIFO0.

    The bus side: :meth:`receive` offers a frame from the bus (filtered, then into FIFO0 or
    an overrun).  A transmission request (TXRQ) completes at once, as on an idle bus whose
    nodes acknowledge (the mailbox is free again, RQCPx/TXOKx set, the frame waits in
    ``outbox``); with ``stalled = True`` no node acknowledges and the mailboxes stay busy
    until :meth:`transmit_pending`, which hands every requested frame to the bus, in request
    order (MCR.TXFP = 1) or identifier order, and returns the outbox.  Not modelled: FIFO1
    (a frame a FIFO1 filter accepts is counted in ``fifo1_dropped``), bit timing (BTR only
    stored), error counters and bus-off (ESR reads 0), sleep/wake-up interrupts,
    time-triggered mode, loopback and silent modes (stored in BTR; the board never hears its
    own frames)."""

    FIFO_DEPTH = 3

    def __init__(self) -> None:
        self.fifo0: deque[tuple[Frame, int]] = deque()  # (frame, filter match index)
        self.tx_requests: list[int] = []                 # mailboxes in request order
        self.outbox: list[Frame] = []                    # transmitted, not yet on the bus
        self.stalled = False
        self._overrun_flag = False                       # RF0R.FOVR0
        self.overruns = 0       # frames lost to a full FIFO0
        self.rejected = 0       # frames no active filter accepted
        self.fifo1_dropped = 0
        self.accepted = 0
        p = self.peripheral = Peripheral("CAN1", 0x40006400, 0x400)
        R = Register
        for reg in (
            R("CAN_MCR", 0x000, 0x00010002, doc="INRQ 0, SLEEP 1, TXFP 2, RFLM 3 used; "
                                                "others stored", write=self._mcr_written),
            R("CAN_MSR", 0x004, 0x00000C02, "r", doc="INAK 0 = INRQ, SLAK 1 = SLEEP and not "
                                                    "INRQ (at once); SAMP, RX 1", read=self._msr),
            R("CAN_TSR", 0x008, 0x1C000000, doc="TME0-2 26-28 free mailboxes, CODE 25:24; "
                                                "RQCPx/TXOKx rc_w1; ABRQx aborts",
              read=self._tsr, write=self._tsr_written),
            R("CAN_RF0R", 0x00C, 0, doc="FMP0 1:0 frames queued, FULL0 3, FOVR0 4 (rc_w1); "
                                        "RFOM0 5 releases the output mailbox",
              write=self._rf0r_written),
            R("CAN_RF1R", 0x010, 0, "r", doc="FIFO1 not modelled: reads 0"),
            R("CAN_IER", 0x014, 0, doc="FMPIE0 1, FFIE0 2, FOVIE0 3 drive CAN1_RX0 (IRQ 20)"),
            R("CAN_ESR", 0x018, 0, doc="stored; no error counters"),
            R("CAN_BTR", 0x01C, 0x01230000, doc="stored (1 Mbit/s: 0x001A0002)"),
            R("CAN_FMR", 0x200, 0x2A1C0E01, doc="FINIT 0: filter init mode, no reception"),
            R("CAN_FM1R", 0x204, 0, doc="bank x: 0 mask, 1 identifier list"),
            R("CAN_FS1R", 0x20C, 0, doc="bank x: 0 dual 16-bit, 1 single 32-bit"),
            R("CAN_FFA1R", 0x214, 0, doc="bank x: 0 FIFO0, 1 FIFO1"),
            R("CAN_FA1R", 0x21C, 0, doc="bank x active"),
        ):
            p.add(reg)
        for box in range(3):
            base = 0x180 + 0x10 * box
            p.add(R(f"CAN_TI{box}R", base, 0, doc="STID/EXID, IDE, RTR; TXRQ 0 requests "
                                                  "the transmission",
                    write=lambda new, old, box=box: self._tir_written(box, new)))
            p.add(R(f"CAN_TDT{box}R", base + 4, 0, doc="DLC 3:0"))
            p.add(R(f"CAN_TDL{box}R", base + 8, 0, doc="data bytes 0-3, little-endian"))
            p.add(R(f"CAN_TDH{box}R", base + 12, 0, doc="data bytes 4-7"))
        for name, offset, doc in (("RI0R", 0, "head of FIFO0: STID/EXID, IDE 2, RTR 1"),
                                  ("RDT0R", 4, "DLC 3:0, FMI 15:8 (the filter that matched)"),
                                  ("RDL0R", 8, "data bytes 0-3"), ("RDH0R", 12, "data 4-7")):
            p.add(R(f"CAN_{name}", 0x1B0 + offset, 0, "r", doc=doc))
        for name, offset in (("RI1R", 0), ("RDT1R", 4), ("RDL1R", 8), ("RDH1R", 12)):
            p.add(R(f"CAN_{name}", 0x1C0 + offset, 0, "r", doc="FIFO1 not modelled: 0"))
        for bank in range(28):
            for k in (1, 2):
                p.add(R(f"CAN_F{bank}R{k}", 0x240 + 8 * bank + 4 * (k - 1), 0,
                        doc="filter bank: identifier / mask (stored; read when matching)"))

    # --- the registers' behaviour ------------------------------------------------------------

    def _mcr_written(self, new: int, _old: int) -> None:
        if new >> 15 & 1:  # RESET: master reset, back to sleep mode
            self.peripheral.reset()
            self.fifo0.clear()
            self.tx_requests.clear()
            self._overrun_flag = False
            self._sync_fifo()

    def _msr(self) -> int:
        mcr = self.peripheral.value[0x000]
        inrq, sleep = mcr & 1, mcr >> 1 & 1
        return (1 << 11) | (1 << 10) | inrq | (int(sleep and not inrq) << 1)

    def _tsr(self) -> int:
        word = self.peripheral.value[0x008] & ~(0x7 << 26 | 0x3 << 24)
        free = [box for box in range(3) if box not in self.tx_requests]
        for box in free:
            word |= 1 << (26 + box)
        return word | ((free[0] if free else 0) << 24)

    def _tsr_written(self, new: int, old: int) -> None:
        status = 0x0F0F0F  # RQCP, TXOK, ALST, TERR of each mailbox: rc_w1
        kept = old & ~(new & status) & status
        for box in range(3):
            if new >> (7 + 8 * box) & 1 and box in self.tx_requests:  # ABRQx
                self.tx_requests.remove(box)
                self.peripheral.value[0x180 + 0x10 * box] &= ~1
        self.peripheral.value[0x008] = kept

    def _tir_written(self, box: int, new: int) -> None:
        if new & 1 and box not in self.tx_requests:
            self.tx_requests.append(box)
            if not self.stalled:
                self._complete()

    def _rf0r(self) -> int:
        return self.peripheral.value[0x00C]

    def _rf0r_written(self, new: int, old: int) -> None:
        if new >> 4 & 1:
            self._overrun_flag = False  # FOVR0: rc_w1 (FULL0 follows the fill level here)
        if new >> 5 & 1 and self.fifo0:  # RFOM0
            self.fifo0.popleft()
        self._sync_fifo()

    def _sync_fifo(self) -> None:
        """RF0R and the output mailbox (RI0R, RDT0R, RDL0R, RDH0R) as the FIFO now is: kept
        as stored words, so that the driver's reads cost no computation."""
        v = self.peripheral.value
        count = len(self.fifo0)
        v[0x00C] = count | (int(count == self.FIFO_DEPTH) << 3) | int(self._overrun_flag) << 4
        if not self.fifo0:
            v[0x1B0] = v[0x1B4] = v[0x1B8] = v[0x1BC] = 0
            return
        frame, fmi = self.fifo0[0]
        data = frame.data.ljust(8, b"\0")
        v[0x1B0] = frame.identifier_word()
        v[0x1B4] = frame.dlc & 0xF | (fmi & 0xFF) << 8
        v[0x1B8], v[0x1BC] = _le_word(data[0:4]), _le_word(data[4:8])

    # --- the bus side ------------------------------------------------------------------------

    def reception_on(self) -> bool:
        """Normal mode (INRQ = 0, SLEEP = 0) and filters out of init mode (FINIT = 0)."""
        return (self.peripheral.value[0x000] & 0b11) == 0 and \
            not self.peripheral.value[0x200] & 1

    def filter_match(self, frame: Frame) -> tuple[int, int] | None:
        """(FIFO, filter match index) of the first active filter that accepts ``frame``
        (RM0090 32.7.4), or None.  Filters are numbered per FIFO over all banks; the
        priority rules between scales and modes only change which index is reported."""
        v = self.peripheral.value
        fm1r, fs1r, ffa1r, fa1r = v[0x204], v[0x20C], v[0x214], v[0x21C]
        word, half = frame.identifier_word(), frame.identifier_half()
        numbers = [0, 0]
        for bank in range(28):
            fifo = ffa1r >> bank & 1
            r1, r2 = v[0x240 + 8 * bank], v[0x244 + 8 * bank]
            if fs1r >> bank & 1:  # one 32-bit filter (mask) or two (list); bit 0 reserved
                candidates = ([r1 & ~1 == word & ~1, r2 & ~1 == word & ~1] if fm1r >> bank & 1
                              else [(word ^ r1) & r2 & ~1 == 0])
            elif fm1r >> bank & 1:  # four 16-bit identifiers
                candidates = [half == r & 0xFFFF for r in (r1, r1 >> 16, r2, r2 >> 16)]
            else:  # two 16-bit identifier/mask pairs
                candidates = [(half ^ r) & (r >> 16) & 0xFFFF == 0 for r in (r1, r2)]
            for hit in candidates:
                if fa1r >> bank & 1 and hit:
                    return fifo, numbers[fifo]
                numbers[fifo] += 1
        return None

    def receive(self, frame: Frame) -> str:
        """A frame on the bus reaches this controller: ``"fifo0"``, ``"overrun"`` (FIFO0 was
        full: FOVR0, and with MCR.RFLM = 0 the newest frame replaces the last one),
        ``"filtered"`` (no filter accepted it), ``"fifo1"`` (not modelled, dropped) or
        ``"off"`` (not in normal mode, or filters in init mode)."""
        if not self.reception_on():
            return "off"
        match = self.filter_match(frame)
        if match is None:
            self.rejected += 1
            return "filtered"
        fifo, fmi = match
        if fifo == 1:
            self.fifo1_dropped += 1
            return "fifo1"
        if len(self.fifo0) == self.FIFO_DEPTH:
            self.overruns += 1
            self._overrun_flag = True  # FOVR0
            if not self.peripheral.value[0x000] >> 3 & 1:  # RFLM = 0: overwrite the last
                self.fifo0[-1] = (frame, fmi)
            self._sync_fifo()
            return "overrun"
        self.fifo0.append((frame, fmi))
        self.accepted += 1
        self._sync_fifo()
        return "fifo0"

    def fifo_room(self) -> int:
        return self.FIFO_DEPTH - len(self.fifo0)

    def rx0_line(self) -> bool:
        """CAN1_RX0 interrupt line: FMPIE0 and a frame queued, FFIE0 and full, FOVIE0 and
        an overrun."""
        ier, rf0r = self.peripheral.value[0x014], self._rf0r()
        return bool((ier >> 1 & 1 and rf0r & 3) or (ier >> 2 & 1 and rf0r >> 3 & 1)
                    or (ier >> 3 & 1 and rf0r >> 4 & 1))

    def transmit_pending(self) -> list[Frame]:
        """Every requested transmission completes; the frames transmitted since the last
        call, in bus order."""
        self._complete()
        sent, self.outbox = self.outbox, []
        return sent

    def _complete(self) -> None:
        order = list(self.tx_requests)
        if not self.peripheral.value[0x000] >> 2 & 1:  # TXFP = 0: identifier priority
            order.sort(key=lambda box: (self.peripheral.value[0x180 + 0x10 * box] >> 1, box))
        v = self.peripheral.value
        for box in order:
            base = 0x180 + 0x10 * box
            tir, dlc = v[base], v[base + 4] & 0xF
            data = (v[base + 8].to_bytes(4, "little") + v[base + 12].to_bytes(4, "little"))
            extended = bool(tir >> 2 & 1)
            can_id = tir >> 3 if extended else tir >> 21
            remote = bool(tir >> 1 & 1)
            self.outbox.append(Frame(can_id, extended, remote, dlc,
                                     b"" if remote else data[:min(dlc, 8)]))
            v[base] = tir & ~1
            v[0x008] |= 0b11 << (8 * box)  # RQCPx, TXOKx
        self.tx_requests.clear()
