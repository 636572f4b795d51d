"""The CAN protocol between the Python plant and the firmware: the one description of every frame.

Both the C generator (``firmware_templates/protocol/*.j2``, fed by
:meth:`Protocol.template_context`) and the Python HIL side (:meth:`Protocol.encode`,
:meth:`Protocol.decode`, :class:`Assembler`) use the :class:`Protocol` built by
:func:`describe_protocol`; :func:`write_dbc` writes the same description as a DBC file for
``python -m cantools decode`` and other bus tools.

Bus
---
Classic CAN 2.0A: 11-bit identifiers, data frames only, DLC 8 on every frame, nominal
1 Mbit/s, one control period T = 5 ms.  Multi-byte fields are little-endian (Intel byte order,
like every other binary file of the project); signed fields are two's complement.

Frames
------
One frame carries one 32-bit value (angles need all 32 bits), so a step takes N + M sensor
frames and N setpoint frames from the plant, and N torque frames back.  Every frame has the
same 8-byte layout::

    byte 0      CRC-8 SAE J1850 (E2E, see below)
    byte 1      bits 0-3: alive counter (0..15)   bits 4-7: signal index (status: page)
    bytes 2-3   step index: low 16 bits of the control step counter, uint16
    bytes 4-7   the value: int32 (status: the page's fields)

The signal index repeats the position of the value in its vector (Q1 -> 1, TORQUE_3 -> 3) and
must match the identifier; a mismatch is rejected as ``BAD_INDEX``.

Identifiers are in fixed blocks of 8, so a frame's identifier depends only on its name, never
on N and M (a (2, 1) log decodes with the (6, 6) DBC); N, M <= 8::

    0x100 + i   TORQUE_i      firmware -> plant   tau[i], Q format "torque"        i < N
    0x110 + i   SENSOR_Qi     plant -> firmware   q[i], binary angle 2^32/turn     i < N
    0x118 + j   SENSOR_Dj     plant -> firmware   delta[j], binary angle           j < M
    0x120 + i   SETPOINT_Pi   plant -> firmware   p[i], Q format "endpoint"        i < N
    0x130       STATUS        firmware -> plant   multiplexed by the page nibble

Priorities (lower identifier wins arbitration) are deadline monotonic.  In lockstep the plant
sends the inputs of step k, the firmware answers the torques of step k, and only then may the
plant send step k + 1, so data frames never contend with each other when everybody is on time.
When they do contend, a torque frame is the one closest to its deadline (the end of the chain,
applied at the next zero-order-hold instant; a pending torque next to inputs of step k + 1 is
already late) and goes first; sensors come next (sampled at t_k, everything waits for them);
setpoints are known in advance and may be sent early, so they come after the sensors; status is
diagnostic and lowest.

Status pages (byte 1 bits 4-7 select the page; fields from byte 4 on; counters 16-bit and
saturating; a page outside 0..11 is rejected as ``BAD_INDEX``)::

    0 STATE       fault u8 (Fault), missing_periods u8, saturations u16 (sum over the sites)
    1 ADAPT       rlse_resets u16, steps_dropped u16 (incomplete steps abandoned)
    2 REJ_FRAME   rej_bad_dlc u16, rej_bad_crc u16
    3 REJ_ALIVE   rej_alive_stale u16, rej_alive_skipped u16
    4 REJ_ROUTE   rej_unknown_id u16, rej_bad_index u16
    5 REJ_STEP    rej_wrong_step u16, resyncs u16 (sequences lost, see the step rule)
    6 CONFIG      n u8, m u8, endpoint_frac u8, torque_frac u8
    7 IDENTITY    config_digest u32 (:attr:`Protocol.config_digest`)
    8 STATE_DIGEST state_digest u32 (:func:`state_digest` of the controller state)
    9 PEER        rej_not_paired u16, hellos u16
   10 CONSTANTS   constants_digest u32 (:attr:`Protocol.constants_digest`)
   11 SAFETY      safe_reason u8 (``codegen.safe_state.SafeReason``), frozen_signal u8,
                  sensor_faults u16 (frozen joint encoders detected)

The firmware sends one status page every ``status_period_steps`` steps, cycling through the
pages; the step field carries the step counter of the last completed step.  Its alive counter
counts status frames (all pages together).

End-to-end protection (after AUTOSAR E2E profiles 1 and 11)
------------------------------------------------------------
- CRC: CRC-8 SAE J1850 (polynomial 0x1D, initial value 0xFF, final xor 0xFF, no reflection;
  check value of ``b"123456789"`` is 0x4B) over ``[data_id & 0xFF, data_id >> 8, bytes 1..7]``.
  The 16-bit data ID is never transmitted.
- Data ID: ``config_tag << 11 | can_id`` for torque, sensor and setpoint frames, where
  ``config_tag`` is the low 5 bits of the J1850 CRC of ``[version, n, m, endpoint_frac,
  torque_frac]``: a peer built for other sizes or other Q formats sees bad CRCs instead of
  silently misread values (5 bits: 1 pair in 32 shares them; the HELLO digest below is what
  keeps every mismatched pair apart).  STATUS, HELLO and DUMP use ``data_id = can_id`` in
  every configuration, so such a peer can still read them and say what is wrong.
- Alive counter: 4 bits, one sequence per identifier (the sender increments it by one mod 16
  for every frame it sends with that identifier).  The receiver accepts the first frame of an
  identifier (it synchronises to it) and then only ``counter == last + 1 mod 16``.  The same
  counter again is ``ALIVE_STALE`` (a repeated frame; rejected, nothing changes).  Any other
  counter is a gap: ``ALIVE_SKIPPED``, the frame is rejected and the receiver resynchronises
  (``last = counter``), so the next frame in sequence is accepted again: one lost frame costs
  the step it belonged to and the next.
- Step index: lockstep.  The assembler (:class:`Assembler`, C ``protocol_rx``) collects, for one
  step index s, a value from every input frame; it completes when all have arrived with the same
  s.  A step may start only ``1..STEP_WINDOW`` (16) steps after the last completed one.  A frame
  of a newer step inside that window abandons the incomplete step (``steps_dropped``) and starts
  the new one; a frame of an older step, of a step outside the window, or a second frame of the
  same identifier for the pending step is ``WRONG_STEP``.  "Newer" is serial-number arithmetic
  on 16 bits: ``0 < (a - b) mod 2^16 < 2^15``.
- Re-synchronisation (no frame can lock the receiver out): when K = one step's worth of input
  frames (2N + M) in a row are rejected for their step and agree (each the same step as the
  one before or the next), the K-th is accepted: the pending step is abandoned and, if that
  step is outside the window, the last completed step is forgotten (``resyncs`` + 1) and the
  fault state becomes ``SAFE_STATE`` (unless still ``WAITING``), left by the HAL's recovery
  rule.  A completed step clears the count.  So a corrupted step index costs its own step (or,
  inside the window, its own and the next), and a plant that restarts its step counter is
  answered from its second step.
- Pairing: HELLO (0x128, plant to firmware) carries the plant's 32-bit
  :attr:`Protocol.config_digest`.  A receiver with ``require_hello`` (the host firmware's)
  takes no data frame (``NOT_PAIRED``) before a HELLO carrying its own digest, and the HAL
  answers every HELLO with STATUS page IDENTITY (its digest), STATUS page CONSTANTS (the
  CRC-32 of every constant the controller holds, ``ctrl_constant_words``, then of every
  protocol macro and table, :meth:`Protocol.constant_words`, computed by the firmware from its
  own arrays and macros) and one DUMP frame (0x131) per controller state
  word, so a plant and a firmware of different arms, plans or protocols refuse each other
  every time, a binary whose constants are not its description's (one LSB of a torque limit)
  is refused too (:func:`check_peer_digest` on the plant's side), and the plant checks every
  state word against its model.
- Checks run in this order and the first failure is the one counted: unknown identifier,
  length (DLC != 8), CRC, signal index, pairing, alive counter, step.  A frame that fails the
  step check still advanced its alive counter.

Fault state (status page 0, :class:`Fault`), advanced once per control period by the
firmware's timer through ``protocol_tick`` / :meth:`Assembler.tick`: ``WAITING`` until the
first complete step; then ``OK`` in a period in which a step completed; ``DEGRADED`` after a
period without one; ``SAFE_STATE`` after ``safe_after_missing`` consecutive such periods or
a lost sequence, latched until the receiver is re-initialised (or the HAL recovers); what the
torque does meanwhile is the safe-state unit's policy (firmware_templates/safe_state: the held
torque ramped to zero, then a recovery window: README "Faults and the safe state").

Bus load
--------
:func:`bus_load`: a classic data frame with an 11-bit identifier is ``47 + 8 DLC`` bits
(interframe space included) plus at most ``floor((34 + 8 DLC - 1) / 4)`` stuff bits (Davis,
Burns, Bril, Lukkien 2007), 135 bits for DLC 8.  Per period: ``3N + M`` data frames plus one
status frame in the worst period.  (2, 1): 8 frames, 1080 bits, 21.6 % at 1 Mbit/s and 5 ms;
(6, 6): 25 frames, 3375 bits, 67.5 %.  A start-up or end exchange is no control period (no
step runs during it) and is bounded apart: HELLO, STATUS IDENTITY and CONSTANTS and one DUMP
per state word, ``3 + W`` frames; (2, 1), W = 64: 67 frames, 9,045 bits, 9.05 ms of bus.
"""

from __future__ import annotations

import functools
import math
import re
import struct
import sys
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum
from pathlib import Path

from reference.errors import BadInputError, RunFailedError

from .safe_state import SafeReason, fold_digest

PROTOCOL_VERSION = 3
#: a step may start only 1..STEP_WINDOW steps after the last completed one (see Step index)
STEP_WINDOW = 16
DLC = 8
BITRATE = 1_000_000
PERIOD_S = 0.005
MAX_VECTOR = 8  # block size of the identifier ranges: N, M <= 8

# byte layout shared by every frame
CRC_BYTE = 0
COUNTER_BYTE = 1
STEP_BYTE = 2
VALUE_BYTE = 4

ID_TORQUE = 0x100
ID_SENSOR_Q = 0x110
ID_SENSOR_D = 0x118
ID_SETPOINT = 0x120
ID_HELLO = 0x128
ID_STATUS = 0x130
ID_DUMP = 0x131

PLANT = "PLANT"
FIRMWARE = "FIRMWARE"

TURN = 2**32
INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
U16_MAX = 0xFFFF


class Fault(IntEnum):
    """Fault state of the firmware's receiver (status page 0, ``fault``)."""

    WAITING = 0  # no complete input set yet
    OK = 1  # a step completed in the last period
    DEGRADED = 2  # at least one period without a complete step
    SAFE_STATE = 3  # safe_after_missing periods without one, or a lost sequence: latched


class Reject(IntEnum):
    """Why a received frame was rejected; the index of the C ``rejected[]`` counters."""

    BAD_DLC = 0
    BAD_CRC = 1
    ALIVE_STALE = 2
    ALIVE_SKIPPED = 3
    UNKNOWN_ID = 4
    BAD_INDEX = 5
    WRONG_STEP = 6
    NOT_PAIRED = 7  # a data frame before a HELLO with this side's configuration digest


class ProtocolError(BadInputError):
    """A received frame is rejected; ``reason`` says which check failed."""

    reason: Reject


class BadLength(ProtocolError):
    reason = Reject.BAD_DLC


class BadCrc(ProtocolError):
    reason = Reject.BAD_CRC


class AliveStale(ProtocolError):
    reason = Reject.ALIVE_STALE


class AliveSkipped(ProtocolError):
    reason = Reject.ALIVE_SKIPPED


class UnknownId(ProtocolError):
    reason = Reject.UNKNOWN_ID


class BadIndex(ProtocolError):
    reason = Reject.BAD_INDEX


class WrongStep(ProtocolError):
    reason = Reject.WRONG_STEP


class NotPaired(ProtocolError):
    reason = Reject.NOT_PAIRED


# ---------------------------------------------------------------------------------------------
# CRC-8 SAE J1850


CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF


def crc8_j1850_bitwise(data: bytes | Iterable[int]) -> int:
    """CRC-8 SAE J1850 one bit at a time (the specification; :func:`crc8_j1850` is the table)."""
    crc = CRC8_INIT
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ CRC8_XOR_OUT


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE = _crc8_table()


def crc8_j1850(data: bytes | Iterable[int]) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF; ``b"123456789"`` gives 0x4B."""
    crc = CRC8_INIT
    for byte in data:
        crc = CRC8_TABLE[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


def _crc32_table() -> tuple[int, ...]:
    """CRC-32 (IEEE 802.3, zlib's; reflected polynomial 0xEDB88320) of each byte value: the
    firmware's ``crc32_table``, one lookup a byte in ``protocol_crc32``."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


CRC32_TABLE = _crc32_table()


#: a data frame's bytes 1-7: alive and index nibbles, the step's low 16 bits, the int32 value
_DATA_PAYLOAD = struct.Struct("<BHi")
#: a data frame as a SocketCAN ``struct can_frame`` record (identifier, length, 3 padding bytes,
#: then the frame: CRC, alive and index nibbles, step, value); the identifier is in the host's
#: byte order there, the frame's fields little-endian: one format for both on a little-endian
#: host (on another, the identifier is packed apart: ``_RECORD_HEAD``)
_RECORD = struct.Struct("<IB3xBBHi")
_RECORD_HEAD = struct.Struct("=IB3x")
_LITTLE_ENDIAN = sys.byteorder == "little"


def _frame_word(name: str, angle: bool, value: int) -> int:
    """The int32 word data frame ``name`` carries for ``value`` (a binary angle given as its
    unsigned pattern comes back signed); a value out of int32 is a ValueError naming it."""
    value = int(value)
    if angle and INT32_MAX < value < TURN:
        value -= TURN
    if not INT32_MIN <= value <= INT32_MAX:
        raise ValueError(f"{name}: value {value} is not int32")
    return value


def _check_counters(alive: int, step: int) -> None:
    """A data frame's alive counter (0..15) and step (not negative), else a ValueError."""
    if not 0 <= alive <= 15:
        raise ValueError(f"alive counter {alive} not in 0..15")
    if step < 0:
        raise ValueError(f"step {step} is negative")


def e2e_crc(data_id: int, payload: bytes) -> int:
    """The frame CRC: J1850 over ``[data_id_lo, data_id_hi, *payload]`` (payload: bytes 1..7)."""
    return _crc8_from(_crc8_after_data_id(data_id), payload)


def _crc8_from(register: int, payload: bytes) -> int:
    """:func:`crc8_j1850` continued from ``register`` over ``payload``, then the xor-out (a
    frame's seven bytes after the CRC: one table lookup each, written out)."""
    t = CRC8_TABLE
    if len(payload) == DLC - 1:
        b = payload
        return t[t[t[t[t[t[t[register ^ b[0]] ^ b[1]] ^ b[2]] ^ b[3]] ^ b[4]] ^ b[5]]
                 ^ b[6]] ^ CRC8_XOR_OUT
    crc = register
    for byte in payload:
        crc = t[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


@functools.lru_cache(maxsize=256)
def _crc8_after_data_id(data_id: int) -> int:
    """:func:`crc8_j1850`'s register after ``data_id``'s two bytes (before the xor-out): each
    frame's CRC starts from it (a protocol has a few dozen data IDs)."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data ID {data_id} is not 16 bits")
    return crc8_j1850(bytes((data_id & 0xFF, data_id >> 8))) ^ CRC8_XOR_OUT


def config_tag(n: int, m: int, endpoint_frac: int, torque_frac: int) -> int:
    """5 bits identifying the sizes and Q formats, mixed into the data IDs of the data frames."""
    return crc8_j1850(bytes((PROTOCOL_VERSION, n, m, endpoint_frac, torque_frac))) & 0x1F


def config_digest(n: int, m: int, endpoint_frac: int, torque_frac: int,
                  status_period_steps: int, safe_after_missing: int,
                  identity: Mapping | None = None) -> int:
    """32 bits naming everything both peers must agree on: CRC-32 (zlib, IEEE 802.3) of the
    canonical JSON (sorted keys, no spaces) of ``{"protocol": {version, sizes, Q formats,
    status period, safe_after_missing, step window}, "identity": identity}``.

    ``identity`` is the firmware's intermediate description without its ``target`` (arm,
    plan, gains, options: what ``intermediate.json`` holds), so every target built from one
    description has the same digest, and any other arm, plan or protocol another one
    (CRC-32 detects every change of up to 3 bits in such a text, and any other change is
    missed with probability 2^-32)."""
    import json
    import zlib

    body = {"protocol": {"version": PROTOCOL_VERSION, "n": n, "m": m,
                         "endpoint_frac": endpoint_frac, "torque_frac": torque_frac,
                         "status_period_steps": status_period_steps,
                         "safe_after_missing": safe_after_missing, "step_window": STEP_WINDOW},
            "identity": {k: v for k, v in (identity or {}).items() if k != "target"}}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return zlib.crc32(text.encode()) & 0xFFFFFFFF


class PeerMismatch(RunFailedError):
    """The other side's configuration digest is not ours: built from another arm, plan or
    protocol; the message names both digests."""


def check_peer_digest(protocol: Protocol, fields: Mapping[str, int], who: str = "firmware",
                      constants: Mapping[str, int] | None = None) -> None:
    """Raises :class:`PeerMismatch` unless the decoded STATUS page IDENTITY (``fields``, as
    :meth:`Protocol.decode` gives them) carries ``protocol.config_digest`` and, when this side
    knows the constants (``protocol.constants_digest``), page CONSTANTS (``constants``) carries
    their digest; the one check every plant-side node makes before it sends a data frame."""
    check_config_digest(protocol, fields, who)
    check_constants_digest(protocol, constants, who)


def check_config_digest(protocol: Protocol, fields: Mapping[str, int],
                        who: str = "firmware") -> None:
    """The IDENTITY half of :func:`check_peer_digest`: the same arm, plan and protocol."""
    if fields.get("page") != IDENTITY_PAGE or "config_digest" not in fields:
        raise PeerMismatch(f"{who}: STATUS page {fields.get('page')} is not IDENTITY")
    _same_digest(f"{who}: configuration digest", int(fields["config_digest"]),
                 "this side", protocol.config_digest,
                 "built from another arm, plan or protocol (regenerate and rebuild the firmware "
                 "from the same description)")


def check_constants_digest(protocol: Protocol, constants: Mapping[str, int] | None,
                           who: str = "firmware") -> None:
    """Raises :class:`PeerMismatch` unless STATUS page CONSTANTS (``constants``) carries
    ``protocol.constants_digest`` (nothing to check when this side has none: a protocol
    described without the firmware's intermediate)."""
    if not protocol.constants_digest:
        return
    if constants is None or constants.get("page") != CONSTANTS_PAGE:
        raise PeerMismatch(f"{who}: no STATUS page CONSTANTS in answer to the HELLO (a firmware "
                           f"without the constants digest)")
    _same_digest(f"{who}: constants digest", int(constants["constants_digest"]),
                 "the description's", protocol.constants_digest,
                 "a constant of the binary is not the one its intermediate.json gives (an "
                 "edited or corrupted build: rebuild it)")


def _same_digest(what: str, theirs: int, ours_name: str, ours: int, meaning: str) -> None:
    if theirs != ours:
        raise PeerMismatch(f"{what} 0x{theirs:08X}, {ours_name} 0x{ours:08X}: {meaning}")


# ---------------------------------------------------------------------------------------------
# The data model


_C_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary".split()
)


def c_identifier(name: str) -> str:
    """``name`` if it is a valid C identifier (not a keyword, not reserved), else ValueError."""
    if not _C_IDENTIFIER.match(name) or name in _C_KEYWORDS or name.startswith("__") or (
        name.startswith("_") and name[1:2].isupper()
    ):
        raise ValueError(f"{name!r} is not a usable C identifier")
    return name


@dataclass(frozen=True)
class Signal:
    """One field of a frame: bits ``start .. start + length - 1`` (little-endian numbering).

    ``kind``: ``crc``, ``alive``, ``index`` (the signal index nibble), ``page`` (the status
    multiplexer), ``step``, ``angle`` (binary angle, 2^32 per turn), ``q`` (Q format with
    ``frac_bits``), ``enum`` (``choices``), ``counter`` or ``constant``.  ``scale`` is the
    physical value of one count (DBC factor); ``page`` is the status page the field belongs to.
    """

    name: str
    start: int
    length: int
    kind: str
    signed: bool = False
    scale: float = 1.0
    unit: str = ""
    frac_bits: int | None = None
    choices: Mapping[int, str] | None = None
    page: int | None = None
    comment: str = ""

    def __post_init__(self) -> None:
        c_identifier(self.name)
        if self.start < 0 or self.length <= 0 or self.start + self.length > 8 * DLC:
            raise ValueError(f"signal {self.name}: bits {self.start}+{self.length} outside frame")

    @property
    def byte_offset(self) -> int:
        return self.start // 8

    @property
    def byte_size(self) -> int:
        return self.length // 8

    @property
    def minimum(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def maximum(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1


@dataclass(frozen=True)
class Page:
    """One page of the multiplexed status frame: its index (the mux value) and fields."""

    index: int
    name: str
    fields: tuple[Signal, ...]


@dataclass(frozen=True)
class Frame:
    """One CAN message: identifier, E2E data ID, who sends it and what it carries.

    ``kind``: ``sensor_q``, ``sensor_delta``, ``setpoint``, ``torque`` or ``status``; ``index``
    is the position of the value in its vector (the signal index nibble).  ``signals`` lists
    every field as written to the DBC (status: the common header, then every page's fields).
    """

    name: str
    can_id: int
    data_id: int
    kind: str
    index: int
    sender: str
    receiver: str
    signals: tuple[Signal, ...]
    pages: tuple[Page, ...] = ()
    cycle_steps: int = 1

    def __post_init__(self) -> None:
        c_identifier(self.name)
        if not 0 <= self.can_id <= 0x7FF:
            raise ValueError(f"frame {self.name}: identifier {self.can_id:#x} is not 11 bits")
        if not 0 <= self.data_id <= 0xFFFF:
            raise ValueError(f"frame {self.name}: data ID {self.data_id:#x} is not 16 bits")

    @functools.cached_property
    def value_signal(self) -> Signal | None:
        """The int32 value of a data frame (None for status); looked up once (a frame's
        signals never change)."""
        for s in self.signals:
            if s.kind in ("angle", "q"):
                return s
        return None

    @property
    def c_name(self) -> str:
        return self.name.lower()

    def signal(self, name: str) -> Signal:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(f"frame {self.name} has no signal {name!r}")


@dataclass(frozen=True)
class Decoded:
    """A frame that passed the stateless checks (identifier, length, CRC, index/page).

    ``fields`` holds every signal by its DBC name as a raw integer: ``crc``, ``alive``,
    ``index`` or ``page``, ``step``, and the value (``q0``, ``delta1``, ``p2``, ``tau0``) or
    the page's fields.
    """

    frame: Frame
    step: int
    alive: int
    index: int
    value: int | None
    fields: dict[str, int]


def _header(index_kind: str) -> list[Signal]:
    return [
        Signal("crc", 0, 8, "crc", comment="CRC-8 SAE J1850 over data ID (lo, hi) and bytes 1-7"),
        Signal("alive", 8, 4, "alive", comment="alive counter, +1 mod 16 per frame of this ID"),
        Signal(index_kind, 12, 4, index_kind,
               comment="status page" if index_kind == "page" else "position in the vector"),
        Signal("step", 16, 16, "step", comment="low 16 bits of the control step counter k "
               "(STATUS: the last completed step; the page is sent with its torques)"),
    ]


def _u8(name: str, byte: int, page: int, kind: str = "counter", **kw) -> Signal:
    return Signal(name, 8 * byte, 8, kind, page=page, **kw)


def _u16(name: str, byte: int, page: int, **kw) -> Signal:
    return Signal(name, 8 * byte, 16, "counter", page=page, **kw)


_SO_FAR = ", since start, up to and including step k, saturating at 65535"


def _rejected(why: str) -> str:
    return f"input frames rejected: {why}{_SO_FAR}"


def _status_pages() -> tuple[Page, ...]:
    fault_choices = {int(f): f.name for f in Fault}
    raw = [
        ("STATE", [_u8("fault", 4, 0, "enum", choices=fault_choices,
                       comment="fault state of the last period's tick, which comes after the "
                               "page of step k (the page of step 0 reads WAITING)"),
                   _u8("missing_periods", 5, 0, comment="consecutive periods without a step"),
                   _u16("saturations", 6, 0, comment="saturation events, all sites")]),
        ("ADAPT", [_u16("rlse_resets", 4, 1, comment=f"estimator covariance resets{_SO_FAR}"),
                   _u16("steps_dropped", 6, 1, comment=f"incomplete steps abandoned{_SO_FAR}")]),
        ("REJ_FRAME", [_u16("rej_bad_dlc", 4, 2, comment=_rejected("DLC != 8")),
                       _u16("rej_bad_crc", 6, 2, comment=_rejected("CRC-8 mismatch"))]),
        ("REJ_ALIVE", [_u16("rej_alive_stale", 4, 3, comment=_rejected("alive counter repeated")),
                       _u16("rej_alive_skipped", 6, 3,
                            comment=_rejected("alive counter skipped"))]),
        ("REJ_ROUTE", [_u16("rej_unknown_id", 4, 4, comment=_rejected("unknown identifier")),
                       _u16("rej_bad_index", 6, 4, comment=_rejected("signal index"))]),
        ("REJ_STEP", [_u16("rej_wrong_step", 4, 5,
                           comment=_rejected("step outside the window or repeated")),
                      _u16("resyncs", 6, 5, comment="sequences lost and re-synchronised "
                           "(SAFE_STATE each time)")]),
        ("CONFIG", [_u8("n", 4, 6, "constant", comment="actual joints N (CTRL_N)"),
                    _u8("m", 5, 6, "constant", comment="fictitious joints M (CTRL_M)"),
                    _u8("endpoint_frac", 6, 6, "constant",
                        comment="fraction bits of the SETPOINT words"),
                    _u8("torque_frac", 7, 6, "constant",
                        comment="fraction bits of the TORQUE words")]),
        ("IDENTITY", [Signal("config_digest", 32, 32, "constant", page=7,
                             comment="CRC-32 of the arm, plan and protocol the firmware was "
                                     "built for (Protocol.config_digest)")]),
        ("STATE_DIGEST", [Signal("state_digest", 32, 32, "digest", page=8,
                                 comment="CRC-32 of every controller state word (int32 little-"
                                         "endian, state_layout order) after this step")]),
        ("PEER", [_u16("rej_not_paired", 4, 9, comment="data frames before a matching HELLO"),
                  _u16("hellos", 6, 9, comment="HELLO frames received (any digest)")]),
        ("CONSTANTS", [Signal("constants_digest", 32, 32, "constant", page=10,
                              comment="CRC-32 of every controller constant the firmware holds "
                                      "(ctrl_constant_words: ctrl.c, trig.c, estimator.c) and "
                                      "of every protocol macro and table, computed from its own "
                                      "arrays and macros (codegen.constant_words, "
                                      "Protocol.constant_words)")]),
        ("SAFETY", [_u8("safe_reason", 4, 11, "enum",
                        choices={int(r): r.name for r in SafeReason},
                        comment="why SAFE_STATE was last entered: 0 never, 1 missing periods, "
                                "2 lost sequence, 3 frozen joint encoder "
                                "(codegen.safe_state.SafeReason)"),
                    _u8("frozen_signal", 5, 11, comment="the joint whose encoder word was last "
                        "found frozen (0 until one is)"),
                    _u16("sensor_faults", 6, 11, comment="frozen joint encoders detected (a "
                         "word bit-identical for SAFE_FROZEN_PERIODS periods while the "
                         "setpoint moves)" + _SO_FAR)]),
    ]
    pages = tuple(Page(i, name, tuple(fields)) for i, (name, fields) in enumerate(raw))
    for page in pages:  # every page fills bytes 4..7 exactly: no byte is left unwritten
        bits = sorted(b for f in page.fields for b in range(f.start, f.start + f.length))
        if bits != list(range(8 * VALUE_BYTE, 8 * DLC)):
            raise AssertionError(f"status page {page.name} does not cover bytes 4..7")
    return pages


STATUS_PAGES = _status_pages()
IDENTITY_PAGE = 7
STATE_DIGEST_PAGE = 8
CONSTANTS_PAGE = 10


def state_digest(words: Iterable[int]) -> int:
    """The STATUS ``state_digest``: CRC-32 (zlib) of the int32 words, little-endian."""
    words = [int(w) & 0xFFFFFFFF for w in words]
    return zlib.crc32(struct.pack(f"<{len(words)}I", *words))
STATUS_FIELDS = tuple(f for page in STATUS_PAGES for f in page.fields)
REJECT_FIELDS = {reason: f"rej_{reason.name.lower()}" for reason in Reject}
_REJECT_NAMES = tuple(REJECT_FIELDS.values())


def _endpoint_unit(n: int, i: int) -> str:
    if i < 2:
        return "m"
    return "rad" if n == 3 and i == 2 else ""


@dataclass(frozen=True)
class Protocol:
    """The frames of one configuration (N joints, M fictitious joints, Q formats)."""

    n: int
    m: int
    endpoint_frac: int
    torque_frac: int
    status_period_steps: int
    safe_after_missing: int
    frames: tuple[Frame, ...]  # the data frames and STATUS
    config_digest: int = 0  # CRC-32 of arm, plan and protocol (:func:`config_digest`)
    service_frames: tuple[Frame, ...] = ()  # HELLO and DUMP (the start-up exchange)
    constants_digest: int = 0  # CRC-32 of the controller's and the protocol's constants
    state_words: int = 0  # DUMP frames in a HELLO's answer (controller state words)
    _by_id: dict[int, Frame] = field(default_factory=dict, repr=False, compare=False)
    _by_name: dict[str, Frame] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        every = self.all_frames
        self._by_id.update({f.can_id: f for f in every})
        self._by_name.update({f.name: f for f in every})
        if len(self._by_id) != len(every) or len(self._by_name) != len(every):
            raise ValueError("frame identifiers and names must be unique")
        if len({f.data_id for f in every}) != len(every):
            raise ValueError("data IDs must be unique")

    @functools.cached_property
    def all_frames(self) -> tuple[Frame, ...]:
        """:attr:`frames` and :attr:`service_frames`, by identifier."""
        return tuple(sorted((*self.frames, *self.service_frames), key=lambda f: f.can_id))

    # --- lookup ------------------------------------------------------------------------------

    @property
    def config_tag(self) -> int:
        return config_tag(self.n, self.m, self.endpoint_frac, self.torque_frac)

    def frame(self, name: str) -> Frame:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no frame named {name!r}") from None

    def by_id(self, can_id: int) -> Frame | None:
        return self._by_id.get(can_id)

    def of_kind(self, *kinds: str) -> tuple[Frame, ...]:
        return tuple(f for f in self.frames if f.kind in kinds)

    @functools.cached_property
    def input_frames(self) -> tuple[Frame, ...]:
        """What the firmware assembles, in this order: Q0.., D0.., P0.. (the C slot order)."""
        return (*self.of_kind("sensor_q"), *self.of_kind("sensor_delta"),
                *self.of_kind("setpoint"))

    @functools.cached_property
    def torque_frames(self) -> tuple[Frame, ...]:
        return self.of_kind("torque")

    @functools.cached_property
    def status_frame(self) -> Frame:
        return self.frame("STATUS")

    # --- encoding ----------------------------------------------------------------------------

    def encode(self, name: str, value: int, *, step: int, alive: int) -> bytes:
        """The 8 data bytes of data frame ``name`` carrying ``value`` at ``step``.

        ``value``: int32; binary angles may also be given as their unsigned pattern
        (``0 .. 2^32 - 1``, as :func:`reference.fixed.trig.rad_to_binary` returns them).
        ``step``: the step counter, of which the low 16 bits are sent.  ``alive``: 0..15.
        """
        frame = self.frame(name)
        if frame.value_signal is None:
            raise ValueError(f"{name} is not a data frame: use encode_status")
        return self._encode_value(frame, value, step, alive)

    @functools.cached_property
    def _sendable(self) -> dict[int, tuple[int, int, bool]]:
        """Each data frame's CRC register after its data ID, its index nibble (byte 1's high
        half) and whether its value is a binary angle, by identifier (looked up once)."""
        return {f.can_id: (_crc8_after_data_id(f.data_id), f.index << 4,
                    f.value_signal.kind == "angle")
                for f in self.frames if f.value_signal is not None}

    def _encode_value(self, frame: Frame, value: int, step: int, alive: int) -> bytes:
        """:meth:`encode` of data frame ``frame``: the same bytes and checks, one pack."""
        register, index, angle = self._sendable[frame.can_id]
        value = _frame_word(frame.name, angle, value)
        _check_counters(alive, step)
        payload = _DATA_PAYLOAD.pack(alive | index, step & 0xFFFF, value)
        return bytes((_crc8_from(register, payload),)) + payload

    def encode_status(self, page: int | str, fields: Mapping[str, int], *, step: int,
                      alive: int) -> bytes:
        """The status frame for ``page`` (index or name); ``fields`` may hold every page's."""
        pages = self.status_frame.pages
        if isinstance(page, str):
            matches = [p for p in pages if p.name == page]
            if not matches:
                raise KeyError(f"no status page {page!r}")
            chosen = matches[0]
        else:
            if not 0 <= page < len(pages):
                raise ValueError(f"status page {page} not in 0..{len(pages) - 1}")
            chosen = pages[page]
        body = bytearray(4)
        for f in chosen.fields:
            v = int(fields[f.name])
            if not f.minimum <= v <= f.maximum:
                raise ValueError(f"status field {f.name}: {v} outside {f.minimum}..{f.maximum}")
            body[f.byte_offset - VALUE_BYTE: f.byte_offset - VALUE_BYTE + f.byte_size] = (
                v.to_bytes(f.byte_size, "little"))
        return self._seal(self.status_frame, chosen.index, step, alive, bytes(body))

    def encode_hello(self, digest: int | None = None, *, alive: int = 0) -> bytes:
        """HELLO carrying ``digest`` (default: this configuration's)."""
        digest = self.config_digest if digest is None else digest
        if not 0 <= digest <= 0xFFFFFFFF:
            raise ValueError(f"HELLO: digest {digest} is not 32 bits")
        return self._seal(self.frame("HELLO"), 0, 0, alive, digest.to_bytes(4, "little"))

    def encode_dump(self, index: int, word: int, *, alive: int) -> bytes:
        """DUMP frame of state word ``index`` (what the firmware sends after a HELLO)."""
        return self._seal(self.frame("DUMP"), 0, index, alive,
                          (int(word) & 0xFFFFFFFF).to_bytes(4, "little"))

    def _seal(self, frame: Frame, index: int, step: int, alive: int, body: bytes) -> bytes:
        if not 0 <= alive <= 15:
            raise ValueError(f"alive counter {alive} not in 0..15")
        if step < 0:
            raise ValueError(f"step {step} is negative")
        payload = bytes((alive | index << 4, step & 0xFF, step >> 8 & 0xFF)) + body
        return bytes((e2e_crc(frame.data_id, payload),)) + payload

    def encode_inputs(self, q: Sequence[int], delta: Sequence[int], p: Sequence[int], *,
                      step: int, alive: int) -> list[tuple[int, bytes]]:
        """Every input frame of one step, in :attr:`input_frames` order: (can_id, data)."""
        values = [*q, *delta, *p]
        frames = self.input_frames
        if (len(q), len(delta), len(p)) != (self.n, self.m, self.n):
            raise ValueError(f"need {self.n} q, {self.m} delta, {self.n} p values")
        return [(f.can_id, self._encode_value(f, v, step, alive))
                for f, v in zip(frames, values, strict=True)]

    @functools.cached_property
    def _input_layout(self) -> tuple[tuple[int, tuple[int, ...], int, bool, str], ...]:
        """Per input frame, in :attr:`input_frames` order: its identifier, the CRC register
        after its data ID and byte 1 for each alive counter (16), its index nibble, whether
        its value is a binary angle, its name (looked up once)."""
        t = CRC8_TABLE
        layout = []
        for f in self.input_frames:
            register, index, angle = self._sendable[f.can_id]
            layout.append((f.can_id, tuple(t[register ^ (alive | index)] for alive in range(16)),
                           index, angle, f.name))
        return tuple(layout)

    def input_records(self, q: Sequence[int], delta: Sequence[int], p: Sequence[int], *,
                      step: int, alive: int) -> tuple[bytes, tuple[int, ...]]:
        """:meth:`encode_inputs`'s frames as SocketCAN ``struct can_frame`` records (identifier
        u32, length 8, three zero bytes, the 8 data bytes: what ``sendmmsg`` hands the kernel,
        ``hil.link.CAN_FRAME``), with the same checks and errors, and the int32 values they
        carry (binary angles given as their unsigned pattern come back signed): the bytes of
        ``CAN_FRAME.pack(can_id, 8, data)`` of every ``(can_id, data)`` of
        :meth:`encode_inputs` (tests/test_protocol_fast.py), in one pass."""
        if (len(q), len(delta), len(p)) != (self.n, self.m, self.n):
            raise ValueError(f"need {self.n} q, {self.m} delta, {self.n} p values")
        t = CRC8_TABLE
        lo, hi, low16 = step & 0xFF, step >> 8 & 0xFF, step & 0xFFFF
        layout = self._input_layout
        out = bytearray(_RECORD.size * len(layout))
        words = []
        pack, size = _RECORD.pack_into, _RECORD.size
        for k, ((can_id, after_alive, index, angle, name), value) in enumerate(
                zip(layout, (*q, *delta, *p), strict=True)):
            value = _frame_word(name, angle, value)
            if not k:  # checked as _encode_value checks them: after the first frame's value
                _check_counters(alive, step)
            w = value & 0xFFFFFFFF
            crc = t[t[t[t[t[t[after_alive[alive] ^ lo] ^ hi] ^ (w & 0xFF)] ^ (w >> 8 & 0xFF)]
                      ^ (w >> 16 & 0xFF)] ^ (w >> 24)] ^ CRC8_XOR_OUT
            if _LITTLE_ENDIAN:
                pack(out, k * size, can_id, DLC, crc, alive | index, low16, value)
            else:
                _RECORD_HEAD.pack_into(out, k * size, can_id, DLC)
                out[k * size + 8:(k + 1) * size] = bytes((crc,)) + _DATA_PAYLOAD.pack(
                    alive | index, low16, value)
            words.append(value)
        return bytes(out), tuple(words)

    def encode_torque(self, tau: Sequence[int], *, step: int,
                      alive: int) -> list[tuple[int, bytes]]:
        """The N torque frames of one step (what ``protocol_pack_torque`` produces)."""
        if len(tau) != self.n:
            raise ValueError(f"need {self.n} torques")
        return [(f.can_id, self._encode_value(f, v, step, alive))
                for f, v in zip(self.torque_frames, tau, strict=True)]

    # --- decoding ----------------------------------------------------------------------------

    @functools.cached_property
    def _receivable(self) -> dict[int, tuple[Frame, int]]:
        """Each identifier's frame and its CRC register after the data ID (looked up once)."""
        return {f.can_id: (f, _crc8_after_data_id(f.data_id)) for f in self.all_frames}

    def _checked_bytes(self, can_id: int, data: bytes) -> tuple[Frame, bytes]:
        """The identifier, length and CRC checks of :meth:`decode`, in its order."""
        entry = self._receivable.get(can_id)
        if entry is None:
            raise UnknownId(f"identifier {can_id:#x} is not in the protocol")
        frame, register = entry
        if type(data) is not bytes:
            data = bytes(data)
        if len(data) != DLC:
            raise BadLength(f"{frame.name}: {len(data)} data bytes, expected {DLC}")
        crc = _crc8_from(register, data[1:])
        if crc != data[CRC_BYTE]:
            raise BadCrc(f"{frame.name}: CRC {data[0]:#04x}, expected {crc:#04x}")
        return frame, data

    def decode_value(self, can_id: int, data: bytes) -> tuple[Frame, int, int, int]:
        """A data frame's (frame, step, alive, int32 value) after :meth:`decode`'s checks, with
        its errors, without the fields (what :class:`Assembler` needs, for every frame)."""
        frame, data = self._checked_bytes(can_id, data)
        counter = data[COUNTER_BYTE]
        if frame.kind in ("status", "hello", "dump"):
            raise ValueError(f"{frame.name} is not a data frame: use decode")
        if counter >> 4 != frame.index:
            raise BadIndex(f"{frame.name}: signal index {counter >> 4}, expected {frame.index}")
        return (frame, data[STEP_BYTE] | data[STEP_BYTE + 1] << 8, counter & 0x0F,
                int.from_bytes(data[VALUE_BYTE:], "little", signed=True))

    def decode(self, can_id: int, data: bytes) -> Decoded:
        """Stateless checks and fields of a received frame.

        Raises :class:`UnknownId`, :class:`BadLength`, :class:`BadCrc`, :class:`BadIndex` (in
        this order).  The alive counter and step are checked by :class:`Assembler`.
        """
        frame, data = self._checked_bytes(can_id, data)
        alive = data[COUNTER_BYTE] & 0x0F
        index = data[COUNTER_BYTE] >> 4
        step = int.from_bytes(data[STEP_BYTE:VALUE_BYTE], "little")
        fields = {"crc": data[CRC_BYTE], "alive": alive, "step": step}
        if frame.kind == "status":
            if index >= len(frame.pages):
                raise BadIndex(f"STATUS: page {index} does not exist")
            fields["page"] = index
            for f in frame.pages[index].fields:
                fields[f.name] = int.from_bytes(
                    data[f.byte_offset: f.byte_offset + f.byte_size], "little")
            return Decoded(frame, step, alive, index, None, fields)
        if index != frame.index:
            raise BadIndex(f"{frame.name}: signal index {index}, expected {frame.index}")
        value = int.from_bytes(data[VALUE_BYTE:], "little", signed=frame.kind != "hello")
        if frame.kind in ("hello", "dump"):
            fields["index"] = index
            fields["peer_digest" if frame.kind == "hello" else "word"] = value
            if frame.kind == "dump":
                fields["word_index"] = fields.pop("step")
            return Decoded(frame, step, alive, index, value, fields)
        fields["index"] = index
        fields[frame.value_signal.name] = value
        return Decoded(frame, step, alive, index, value, fields)

    # --- generated C and DBC -----------------------------------------------------------------

    def template_context(self) -> dict:
        """What ``firmware_templates/protocol/*.j2`` are rendered with (integers and names)."""

        def frame_dict(f: Frame, slot: int | None = None) -> dict:
            return {
                "name": f.name, "c_name": f.c_name, "kind": f.kind, "index": f.index,
                "can_id": f.can_id, "can_id_hex": f"0x{f.can_id:03X}u",
                "data_id": f.data_id, "data_id_hex": f"0x{f.data_id:04X}u",
                "id_macro": f"CAN_ID_{f.name}", "data_id_macro": f"E2E_DATA_ID_{f.name}",
                "slot": slot,
            }

        inputs = [frame_dict(f, i) for i, f in enumerate(self.input_frames)]
        status = self.status_frame
        pages = [{"index": p.index, "name": p.name, "macro": f"PROTOCOL_PAGE_{p.name}",
                  "fields": [{"name": s.name, "offset": s.byte_offset, "size": s.byte_size,
                              "bits": s.length, "kind": s.kind} for s in p.fields]}
                 for p in status.pages]
        return {
            "n": self.n,
            "m": self.m,
            "version": PROTOCOL_VERSION,
            "config_tag": self.config_tag,
            "config_digest": f"0x{self.config_digest:08X}u",
            "step_window": STEP_WINDOW,
            "endpoint_frac": self.endpoint_frac,
            "torque_frac": self.torque_frac,
            "status_period_steps": self.status_period_steps,
            "safe_after_missing": self.safe_after_missing,
            "dlc": DLC,
            "layout": {"crc": CRC_BYTE, "counter": COUNTER_BYTE, "step": STEP_BYTE,
                       "value": VALUE_BYTE},
            "frames": [frame_dict(f) for f in self.all_frames],
            "frames_by_name": {f.name: frame_dict(f) for f in self.all_frames},
            "inputs": inputs,
            "inputs_q": [d for d in inputs if d["kind"] == "sensor_q"],
            "inputs_delta": [d for d in inputs if d["kind"] == "sensor_delta"],
            "inputs_p": [d for d in inputs if d["kind"] == "setpoint"],
            "rx_frames": len(inputs),
            "rx_all_mask": f"0x{(1 << len(inputs)) - 1:08X}u",
            "torque": [frame_dict(f) for f in self.torque_frames],
            "status": frame_dict(status),
            "pages": pages,
            "pages_by_name": {p["name"]: p for p in pages},
            "status_fields": [{"name": s.name, "bits": s.length, "kind": s.kind,
                               "page": s.page} for s in STATUS_FIELDS],
            "faults": [{"name": f.name, "value": int(f)} for f in Fault],
            "rejects": [{"name": r.name, "value": int(r), "field": REJECT_FIELDS[r]}
                        for r in Reject],
            "crc": {"poly": CRC8_POLY, "init": CRC8_INIT, "xor_out": CRC8_XOR_OUT,
                    "table": [f"0x{v:02X}u" for v in CRC8_TABLE]},
            "crc32_table": [f"0x{v:08X}u" for v in CRC32_TABLE],
            "constant_macros": [name for name, _ in self.constant_macros()],
        }

    def dbc_database(self):
        """The protocol as a :class:`cantools.database.can.Database`."""
        return _dbc_database(self)

    def bus_load(self, *, period_s: float = PERIOD_S, bitrate: int = BITRATE) -> BusLoad:
        return bus_load(self, period_s=period_s, bitrate=bitrate)

    def constant_macros(self) -> list[tuple[str, int]]:
        """(name, value) of every macro of ``can_protocol.h``, in that file's order: what
        ``protocol_rx_init`` digests after the controller's constants (then the tables of
        :meth:`constant_words`)."""
        inputs = self.input_frames
        macros = [("PROTOCOL_VERSION", PROTOCOL_VERSION), ("PROTOCOL_CONFIG_TAG", self.config_tag),
                  ("PROTOCOL_CONFIG_DIGEST", self.config_digest),
                  ("PROTOCOL_STEP_WINDOW", STEP_WINDOW),
                  ("PROTOCOL_ENDPOINT_FRAC", self.endpoint_frac),
                  ("PROTOCOL_TORQUE_FRAC", self.torque_frac), ("PROTOCOL_DLC", DLC),
                  ("PROTOCOL_OFF_CRC", CRC_BYTE), ("PROTOCOL_OFF_COUNTER", COUNTER_BYTE),
                  ("PROTOCOL_OFF_STEP", STEP_BYTE), ("PROTOCOL_OFF_VALUE", VALUE_BYTE),
                  ("PROTOCOL_STATUS_PERIOD_STEPS", self.status_period_steps),
                  ("PROTOCOL_SAFE_AFTER_MISSING", self.safe_after_missing)]
        for f in self.all_frames:
            macros += [(f"CAN_ID_{f.name}", f.can_id), (f"E2E_DATA_ID_{f.name}", f.data_id)]
        macros += [("PROTOCOL_RX_FRAMES", len(inputs)),
                   ("PROTOCOL_RX_ALL", (1 << len(inputs)) - 1)]
        macros += [(f"PROTOCOL_FAULT_{f.name}", int(f)) for f in Fault]
        macros += [(f"PROTOCOL_REJ_{r.name}", int(r)) for r in Reject]
        macros.append(("PROTOCOL_REJECT_REASONS", len(Reject)))
        pages = self.status_frame.pages
        macros += [(f"PROTOCOL_PAGE_{p.name}", p.index) for p in pages]
        macros.append(("PROTOCOL_STATUS_PAGES", len(pages)))
        return macros

    def constant_words(self) -> list[int]:
        """The protocol's part of the constants digest, as int32 words: every macro
        (:meth:`constant_macros`), then the tables of ``can_protocol.c``: ``crc8_table``,
        ``rx_data_id`` and ``rx_index`` (each element widened; the firmware reads them from
        its own image)."""
        words = [value for _, value in self.constant_macros()]
        words += list(CRC8_TABLE)
        words += [f.data_id for f in self.input_frames] + [f.index for f in self.input_frames]
        return [value - (1 << 32) if value >= 1 << 31 else value for value in words]


def describe_protocol(n: int, m: int, *, endpoint_frac: int, torque_frac: int,
                      status_period_steps: int = 1, safe_after_missing: int = 3,
                      identity: Mapping | None = None) -> Protocol:
    """The frames for N actual and M fictitious joints and the plan's Q formats.

    ``identity``: what else the firmware was built from (the intermediate description: arm,
    plan, gains; see :func:`config_digest`), mixed into :attr:`Protocol.config_digest`.

    ``endpoint_frac``, ``torque_frac``: fraction bits of the ``endpoint`` and ``torque`` formats
    (int32 words).  ``status_period_steps``: one status page every that many steps.
    ``safe_after_missing``: periods without a complete step before ``SAFE_STATE``.
    """
    for name, v, lo, hi in (("n", n, 1, MAX_VECTOR), ("m", m, 1, MAX_VECTOR),
                            ("endpoint_frac", endpoint_frac, 0, 31),
                            ("torque_frac", torque_frac, 0, 31),
                            ("status_period_steps", status_period_steps, 1, 0xFFFF),
                            ("safe_after_missing", safe_after_missing, 1, 255)):
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {v!r}")
    tag = config_tag(n, m, endpoint_frac, torque_frac) << 11
    angle = 2 * math.pi / TURN

    def data_frame(name, base, i, kind, sender, value: Signal) -> Frame:
        receiver = PLANT if sender == FIRMWARE else FIRMWARE
        return Frame(name, base + i, tag | (base + i), kind, i, sender, receiver,
                     (*_header("index"), value))

    frames = [
        data_frame(f"TORQUE_{i}", ID_TORQUE, i, "torque", FIRMWARE,
                   Signal(f"tau{i}", 32, 32, "q", True, 2.0**-torque_frac, "N m", torque_frac,
                          comment=f"tau[{i}], Q{31 - torque_frac}.{torque_frac}: the torque "
                                  f"computed from step k's inputs (k: the step field), held "
                                  f"over [t_k, t_k+1) (zero-order hold); in SAFE_STATE the "
                                  f"safe state's ramp and blend (hal main loop)"))
        for i in range(n)
    ]
    frames += [
        data_frame(f"SENSOR_Q{i}", ID_SENSOR_Q, i, "sensor_q", PLANT,
                   Signal(f"q{i}", 32, 32, "angle", True, angle, "rad",
                          comment=f"q[{i}], joint angle sampled at t_k of step k (the step "
                           f"field), binary angle, 2^32 per turn"))
        for i in range(n)
    ]
    frames += [
        data_frame(f"SENSOR_D{j}", ID_SENSOR_D, j, "sensor_delta", PLANT,
                   Signal(f"delta{j}", 32, 32, "angle", True, angle, "rad",
                          comment=f"delta[{j}], fictitious-joint deflection sampled at t_k of "
                           f"step k, binary angle, 2^32 per turn"))
        for j in range(m)
    ]
    frames += [
        data_frame(f"SETPOINT_P{i}", ID_SETPOINT, i, "setpoint", PLANT,
                   Signal(f"p{i}", 32, 32, "q", True, 2.0**-endpoint_frac, _endpoint_unit(n, i),
                          endpoint_frac,
                          comment=f"p^d[{i}] of step k + 1: the desired end-point at "
                                  f"t_k+1, sent with step k's sensors (not step k's own "
                                  f"point), Q{31 - endpoint_frac}.{endpoint_frac}"))
        for i in range(n)
    ]
    status_signals = (*_header("page"), *STATUS_FIELDS)
    service = [Frame("HELLO", ID_HELLO, ID_HELLO, "hello", 0, PLANT, FIRMWARE, cycle_steps=0,
                     signals=(
        *_header("index")[:3],
        Signal("hello_step", 16, 16, "step", comment="unused, 0"),
        Signal("peer_digest", 32, 32, "constant",
               comment="the plant's configuration digest; the firmware accepts data frames "
                       "only after a HELLO carrying its own, and answers every HELLO with "
                       "STATUS pages IDENTITY and CONSTANTS, then its state words (DUMP)")))]
    frames.append(Frame("STATUS", ID_STATUS, ID_STATUS, "status", 0, FIRMWARE, PLANT,
                        status_signals, STATUS_PAGES, status_period_steps))
    service.append(Frame("DUMP", ID_DUMP, ID_DUMP, "dump", 0, FIRMWARE, PLANT, cycle_steps=0,
                         signals=(
        *_header("index")[:3],
        Signal("word_index", 16, 16, "counter",
               comment="position of the word in the state layout (intermediate.json)"),
        Signal("word", 32, 32, "constant", True,
               comment="one controller state word (ctrl_state_words), in reply to a HELLO"))))
    digest = config_digest(n, m, endpoint_frac, torque_frac, status_period_steps,
                           safe_after_missing, identity)
    protocol = Protocol(n, m, endpoint_frac, torque_frac, status_period_steps,
                        safe_after_missing, tuple(frames), digest, tuple(service))
    if identity and "constants" in identity:  # the firmware's intermediate: its constants
        from .constant_words import constant_words

        protocol = replace(protocol, state_words=int(identity["state_word_count"]),
                           constants_digest=fold_digest(state_digest(
                               constant_words(identity) + protocol.constant_words())))
    return protocol


# ---------------------------------------------------------------------------------------------
# Receiving: alive counters, lockstep assembly, fault state (mirror of the C protocol_rx)


def step_newer(a: int, b: int) -> bool:
    """Whether 16-bit step ``a`` is after ``b``: ``0 < (a - b) mod 2^16 < 2^15``."""
    return 0 < (a - b) & U16_MAX < 0x8000


class AliveTracker:
    """The alive-counter rule for a set of identifiers (see the module docstring)."""

    def __init__(self) -> None:
        self.last: dict[int, int] = {}

    def check(self, can_id: int, alive: int) -> None:
        """Accept or raise :class:`AliveStale` / :class:`AliveSkipped` (which resyncs)."""
        last = self.last.get(can_id)
        if last is None:
            self.last[can_id] = alive
            return
        delta = (alive - last) & 0x0F
        if delta == 0:
            raise AliveStale(f"{can_id:#x}: alive counter {alive} repeated")
        self.last[can_id] = alive
        if delta != 1:
            raise AliveSkipped(f"{can_id:#x}: alive counter {last} -> {alive}, resynchronised")


@dataclass(frozen=True)
class Completed:
    """A complete set of values for one step, in the assembler's frame order."""

    step: int
    values: tuple[int, ...]
    names: tuple[str, ...]

    def by_name(self) -> dict[str, int]:
        return dict(zip(self.names, self.values, strict=True))


#: :meth:`Assembler.feed_inputs`: not sure to end as frame by frame; nothing done
NOT_AT_ONCE = object()


class Assembler:
    """Collects one value per frame of ``frames`` for one step; mirrors the C ``protocol_rx``.

    The firmware's inputs: ``Assembler(protocol)`` (sensor and setpoint frames, C slot order);
    the plant's torques: ``Assembler(protocol, protocol.torque_frames)``.  :meth:`accept` raises
    the :class:`ProtocolError` of a rejected frame; :meth:`feed` counts it (16-bit saturating
    counters by :class:`Reject`, as on the status frame) and returns None.
    """

    def __init__(self, protocol: Protocol, frames: Sequence[Frame] | None = None, *,
                 require_hello: bool = False):
        self.protocol = protocol
        self.require_hello = require_hello  # the firmware's gate (C rx->require_hello)
        self.frames = tuple(protocol.input_frames if frames is None else frames)
        self._inputs = self.frames == protocol.input_frames  # feed_inputs applies
        if len(self.frames) > 32:
            raise ValueError("at most 32 frames per assembler")
        self._slot = {f.can_id: i for i, f in enumerate(self.frames)}
        self._names = tuple(f.name for f in self.frames)  # of every Completed
        self._complete = (1 << len(self.frames)) - 1
        self.reset()

    def reset(self) -> None:
        self.alive = AliveTracker()
        self.values = [0] * len(self.frames)
        self.arrived = 0
        self.step = 0
        self.last_done: int | None = None
        self.rejected = {reason: 0 for reason in Reject}
        self.steps_dropped = 0
        self.resyncs = 0
        self.fault = Fault.WAITING
        self.missing_periods = 0
        self._completed_since_tick = False
        self.last_error: ProtocolError | None = None
        self.candidate_step = 0   # step of the latest frame rejected for its step
        self.candidate_count = 0  # such frames in a row that agree (same step or the next)
        self.paired = False       # a HELLO with our digest arrived (require_hello)
        self.hellos = 0
        self.hello_reply = False  # a HELLO arrived: STATUS IDENTITY, CONSTANTS and the DUMP are due
        self.safe_reason = 0      # set by the HAL's safe-state unit (STATUS page SAFETY)
        self.frozen_signal = 0
        self.sensor_faults = 0

    @property
    def complete_mask(self) -> int:
        return (1 << len(self.frames)) - 1

    @property
    def resync_after(self) -> int:
        """K: agreeing frames rejected for their step after which the receiver follows them
        (one step's worth of frames)."""
        return len(self.frames)

    def in_window(self, step: int) -> bool:
        """Whether ``step`` may start a step: 1..STEP_WINDOW after the last completed one."""
        return self.last_done is None or 0 < (step - self.last_done) & U16_MAX <= STEP_WINDOW

    def _check_step(self, step: int, bit: int, name: str) -> None:
        if self.arrived:
            if step == self.step:
                if self.arrived & bit:
                    raise WrongStep(f"{name}: second value for step {step}")
            elif step_newer(step, self.step) and self.in_window(step):
                self.steps_dropped = min(self.steps_dropped + 1, U16_MAX)
                self.arrived = 0
                self.step = step
            else:
                raise WrongStep(f"{name}: step {step} older than {self.step} or more than "
                                f"{STEP_WINDOW} after {self.last_done}")
        else:
            if not self.in_window(step):
                raise WrongStep(f"{name}: step {step} not 1..{STEP_WINDOW} after "
                                f"{self.last_done}")
            self.step = step

    def _agrees(self, step: int) -> bool:
        """Counts a frame rejected for its step; True when K of them in a row agree."""
        if self.candidate_count and (step - self.candidate_step) & U16_MAX <= 1:
            self.candidate_count += 1
        else:
            self.candidate_count = 1
        self.candidate_step = step
        return self.candidate_count >= self.resync_after

    def _resynchronise(self, step: int) -> None:
        """K agreeing frames: the pending step is abandoned; a step outside the window also
        forgets the last completed one (the sequence is lost: SAFE_STATE unless WAITING)."""
        if self.arrived:
            self.steps_dropped = min(self.steps_dropped + 1, U16_MAX)
            self.arrived = 0
        if not self.in_window(step):
            self.last_done = None
            self.resyncs = min(self.resyncs + 1, U16_MAX)
            if self.fault != Fault.WAITING:
                self.fault = Fault.SAFE_STATE
        self.candidate_count = 0
        self.step = step

    def accept(self, can_id: int, data: bytes) -> Completed | None:
        if self.require_hello and can_id == ID_HELLO:
            hello = self.protocol.decode(can_id, data)
            self.hellos = min(self.hellos + 1, U16_MAX)
            self.paired = hello.value == self.protocol.config_digest
            self.hello_reply = True
            return None
        slot = self._slot.get(can_id)
        if slot is None:
            raise UnknownId(f"identifier {can_id:#x} is not received here")
        frame, step, alive, value = self.protocol.decode_value(can_id, data)
        if self.require_hello and not self.paired:
            raise NotPaired(f"{frame.name}: no HELLO with digest "
                            f"0x{self.protocol.config_digest:08X} yet")
        self.alive.check(can_id, alive)
        bit = 1 << slot
        try:
            self._check_step(step, bit, frame.name)
        except WrongStep:
            if not self._agrees(step):
                raise
            self._resynchronise(step)
        self.values[slot] = value
        self.arrived |= bit
        if self.arrived != self._complete:
            return None
        self.arrived = 0
        self.last_done = step
        self.candidate_count = 0
        self._completed_since_tick = True
        return Completed(step, tuple(self.values), self._names)

    def feed_inputs(self, step: int, alive: int, values: Sequence[int]) -> Completed | None:
        """:meth:`feed` of a whole step's input frames as ``Protocol.input_records`` encodes
        them (every frame valid and sealed, one ``alive`` counter, in :attr:`frames` order,
        ``values`` their int32 words), in one call, when that is sure to end as feeding them
        one by one would: a default (input-frame) assembler, paired if it must be, no step
        pending, ``step`` in the window and every alive counter the next.  Returns the
        completed step then; else :data:`NOT_AT_ONCE` and nothing has changed (feed them one
        by one)."""
        if not self._inputs:
            return NOT_AT_ONCE
        return self.feed_values(step, alive, values)

    def feed_values(self, step: int, alive: int, values: Sequence[int]) -> Completed | None:
        """:meth:`feed_inputs` for the frames of any assembler (e.g. the torque frames of
        ``Protocol.encode_torque``): a whole step's frames as the protocol encodes them, in
        :attr:`frames` order, one ``alive`` counter, ``values`` their int32 words (the caller
        makes sure of that: ``encode`` would raise on another), at once when that is sure to
        end as feeding them one by one would; else :data:`NOT_AT_ONCE`, nothing changed."""
        if self.arrived or (self.require_hello and not self.paired) \
                or not self.in_window(step):
            return NOT_AT_ONCE
        last = self.alive.last
        for can_id in self._slot:
            previous = last.get(can_id)
            if previous is not None and (alive - previous) & 0x0F != 1:
                return NOT_AT_ONCE
        for can_id in self._slot:
            last[can_id] = alive
        self.values[:] = values
        self.step = self.last_done = step
        self.candidate_count = 0
        self._completed_since_tick = True
        self.last_error = None
        return Completed(step, tuple(values), self._names)

    def feed(self, can_id: int, data: bytes) -> Completed | None:
        try:
            result = self.accept(can_id, data)
        except ProtocolError as error:
            self.rejected[error.reason] = min(self.rejected[error.reason] + 1, U16_MAX)
            self.last_error = error
            return None
        self.last_error = None
        return result


    @property
    def completed_since_tick(self) -> bool:
        """Whether a step completed since the last period tick (a tick without one counts a
        missing period); a model that replays skipped periods sets it."""
        return self._completed_since_tick

    @completed_since_tick.setter
    def completed_since_tick(self, value: bool) -> None:
        self._completed_since_tick = value
    def tick(self) -> Fault:
        """Once per control period (mirror of ``protocol_tick``)."""
        if self.fault != Fault.SAFE_STATE:
            if self._completed_since_tick:
                self.missing_periods = 0
                self.fault = Fault.OK
            elif self.fault != Fault.WAITING:
                self.missing_periods = min(self.missing_periods + 1, 255)
                self.fault = (Fault.SAFE_STATE
                              if self.missing_periods >= self.protocol.safe_after_missing
                              else Fault.DEGRADED)
        self._completed_since_tick = False
        return self.fault

    def status_fields(self, saturations: int = 0, rlse_resets: int = 0,
                      state_words: Sequence[int] = ()) -> dict[str, int]:
        """Every status field (mirror of ``protocol_status_collect``); ``state_words``: the
        controller's (``ctrl_state_words``), whose :func:`state_digest` the page carries."""
        p = self.protocol
        fields = {
            "state_digest": state_digest(state_words), "hellos": self.hellos,
            "fault": int(self.fault), "missing_periods": self.missing_periods,
            "saturations": saturations, "rlse_resets": rlse_resets,
            "steps_dropped": self.steps_dropped, "resyncs": self.resyncs,
            "safe_reason": self.safe_reason, "frozen_signal": self.frozen_signal,
            "sensor_faults": self.sensor_faults,
            "config_digest": p.config_digest, "constants_digest": p.constants_digest,
            "n": p.n, "m": p.m,
            "endpoint_frac": p.endpoint_frac, "torque_frac": p.torque_frac,
        }
        fields.update(zip(_REJECT_NAMES, self.rejected.values(), strict=True))  # Reject order
        return fields


def saturation_total(counts: Iterable[int]) -> int:
    """The status ``saturations`` field: sum of the per-site counts, saturating at 0xFFFF."""
    return min(sum(counts), U16_MAX)


# ---------------------------------------------------------------------------------------------
# Bus load


def frame_bits_worst(dlc: int = DLC) -> int:
    """Bits on the wire of a classic 11-bit-ID data frame with worst-case stuffing (incl. IFS)."""
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def _can_crc15(bits: Sequence[int]) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def frame_bits_exact(can_id: int, data: bytes) -> int:
    """Bits on the wire of this very frame: SOF..CRC stuffed as the controller does, + 13.

    (CRC delimiter, ACK slot and delimiter, 7 EOF bits, 3 interframe bits are never stuffed.)
    """
    if not 0 <= can_id <= 0x7FF or len(data) > 8:
        raise ValueError("classic CAN, 11-bit identifier, at most 8 bytes")

    def msb(value: int, width: int) -> list[int]:
        return [(value >> (width - 1 - k)) & 1 for k in range(width)]

    bits = [0, *msb(can_id, 11), 0, 0, 0, *msb(len(data), 4)]  # SOF, ID, RTR, IDE, r0, DLC
    for byte in data:
        bits += msb(byte, 8)
    bits += msb(_can_crc15(bits), 15)
    stuffed, run, previous = 0, 0, None
    for b in bits:
        if b == previous:
            run += 1
        else:
            previous, run = b, 1
        if run == 5:
            stuffed += 1
            previous, run = 1 - b, 1  # the stuff bit starts the next run
    return len(bits) + stuffed + 13


@dataclass(frozen=True)
class BusLoad:
    """Bits per control period at ``bitrate``, worst-case stuffing, every frame DLC 8."""

    period_s: float
    bitrate: int
    frame_bits: int
    plant_frames: int  # sensor + setpoint frames per step
    firmware_frames: int  # torque frames per step
    status_frames_per_period: float  # on average
    worst_bits: int  # a period that also carries a status frame
    average_bits: float
    exchange_frames: int = 0  # a start-up or end exchange: HELLO and its whole answer
    exchange_bits: int = 0

    @property
    def period_bits(self) -> float:
        return self.period_s * self.bitrate

    @property
    def worst(self) -> float:
        """Worst-period load as a fraction of the period."""
        return self.worst_bits / self.period_bits

    @property
    def average(self) -> float:
        return self.average_bits / self.period_bits

    @property
    def lockstep_bus_time_s(self) -> float:
        """Inputs then torques, back to back: bus time of one lockstep exchange (no status)."""
        return (self.plant_frames + self.firmware_frames) * self.frame_bits / self.bitrate

    @property
    def exchange_s(self) -> float:
        """Bus time of one exchange at worst-case stuffing (sent when no step runs)."""
        return self.exchange_bits / self.bitrate

    def describe_exchange(self) -> str:
        return (f"HELLO, STATUS IDENTITY and CONSTANTS, {self.exchange_frames - 3} DUMP "
                f"frames: {self.exchange_frames} frames, {self.exchange_bits:,} bits = "
                f"{1e3 * self.exchange_s:.2f} ms of bus at {self.bitrate / 1e6:g} Mbit/s, "
                f"before the first step, after a restart and after the last (no step runs "
                f"during it)")

    def describe(self) -> str:
        return (f"{self.plant_frames} + {self.firmware_frames} data frames + status, "
                f"{self.frame_bits} bits each: worst {self.worst_bits} bits = "
                f"{100 * self.worst:.1f} % of {1e3 * self.period_s:g} ms at "
                f"{self.bitrate / 1e6:g} Mbit/s (average {100 * self.average:.1f} %)")


def bus_load(protocol: Protocol, *, period_s: float = PERIOD_S,
             bitrate: int = BITRATE) -> BusLoad:
    """Bus load per control period: 3N + M data frames, a status page every status period;
    and the bits of one start-up or end exchange: HELLO, two STATUS pages and one DUMP frame
    per state word (``protocol.state_words``: 0 when the protocol was described without the
    firmware's intermediate)."""
    bits = frame_bits_worst(DLC)
    plant = 2 * protocol.n + protocol.m
    firmware = protocol.n
    status_rate = 1.0 / protocol.status_period_steps
    exchange = 3 + protocol.state_words
    return BusLoad(period_s, bitrate, bits, plant, firmware, status_rate,
                   (plant + firmware + 1) * bits, (plant + firmware + status_rate) * bits,
                   exchange, exchange * bits)


# ---------------------------------------------------------------------------------------------
# DBC and C sources


def _dbc_signal(s: Signal, receivers: list[str]):
    from cantools.database.can import Signal as DbcSignal
    from cantools.database.conversion import BaseConversion

    mux = {}
    if s.kind == "page":
        mux = {"is_multiplexer": True}
    elif s.page is not None:
        mux = {"multiplexer_ids": [s.page], "multiplexer_signal": "page"}
    choices = dict(s.choices) if s.choices else None
    if s.kind == "page":
        choices = {p.index: p.name for p in STATUS_PAGES}
    return DbcSignal(
        s.name, s.start, s.length, "little_endian", s.signed,
        conversion=BaseConversion.factory(scale=s.scale, offset=0, choices=choices),
        minimum=s.minimum * s.scale, maximum=s.maximum * s.scale, unit=s.unit or None,
        comment=s.comment or None,
        receivers=receivers, **mux,
    )


#: when a STATUS page is sent and what state it shows (the DBC's STATUS comment, README)
STATUS_COMMENT = (
    "status pages, one every status period, sent right after the torques of step k (the step "
    "field); its counters include step k's frames and ctrl_step, but fault and "
    "missing_periods are those of the last period's tick, which comes after the page: so "
    "the page of step 0 reads WAITING although step 0 was answered, and a step that follows "
    "missing periods first gets page STATE with them, then its torques")


def _dbc_database(protocol: Protocol):
    from cantools.database.can import Bus, Database, Message, Node

    messages = []
    for f in protocol.all_frames:
        about = {"status": STATUS_COMMENT,
                 "hello": "start-up exchange, plant to firmware: before the first step, after "
                          "a firmware restart and at the end of a run; not cyclic",
                 "dump": "the firmware's answer to a HELLO, after STATUS pages IDENTITY and "
                         "CONSTANTS: one frame per controller state word; not cyclic"}
        comment = f"{about.get(f.kind, f'{f.kind} {f.index}')}; E2E data ID 0x{f.data_id:04X}"
        messages.append(Message(
            f.can_id, f.name, DLC, [_dbc_signal(s, [f.receiver]) for s in f.signals],
            comment=comment, senders=[f.sender],
            cycle_time=round(1e3 * PERIOD_S * f.cycle_steps) or None,
            is_extended_frame=False,
            bus_name="flexarm", strict=True,
        ))
    return Database(messages, nodes=[Node(PLANT), Node(FIRMWARE)],
                    buses=[Bus("flexarm", baudrate=BITRATE)], version=str(PROTOCOL_VERSION))


def write_dbc(protocol: Protocol, path: str | Path) -> Path:
    """Writes the protocol as a DBC file (named signals, the fault value table, multiplexing)."""
    import cantools

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cantools.database.dump_file(protocol.dbc_database(), str(path), database_format="dbc")
    return path


TEMPLATES = ("protocol/can_protocol.h.j2", "protocol/can_protocol.c.j2")


def render_protocol_sources(protocol: Protocol, root: Path | None = None) -> dict[str, str]:
    """``{"can_protocol.h": ..., "can_protocol.c": ...}`` rendered with StrictUndefined from the
    templates under ``root`` (default: the shipped firmware_templates)."""
    from .templates import environment

    env = environment(root)
    context = protocol.template_context()
    return {Path(name).name.removesuffix(".j2"): env.get_template(name).render(**context)
            for name in TEMPLATES}


def write_protocol_sources(protocol: Protocol, out_dir: str | Path) -> list[Path]:
    """Renders the protocol C into ``out_dir`` (the generated folder's ``protocol/``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in render_protocol_sources(protocol).items():
        (out / name).write_text(text)
        written.append(out / name)
    return written
