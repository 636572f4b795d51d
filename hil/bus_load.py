"""The bus load a run really put on the wire: its logged frames, each with its real stuffing.

Every frame of the log is counted with ``codegen.protocol.frame_bits_exact`` (SOF to the CRC
stuffed bit by bit as a CAN controller does, then the 13 unstuffed bits of delimiters, EOF and
interframe space) and grouped into control periods by the step index every frame carries
(bytes 2-3); a period's load is its bits over the bits one 5 ms period holds at 1 Mbit/s.

The start-up and end exchanges are not control periods: a HELLO, the STATUS pages IDENTITY and
CONSTANTS that answer it and the DUMP frames (whose bytes 2-3 are a word index, not a step)
are sent when no step is running (before the first, after a firmware restart, after the
last). Each exchange is measured as one burst, in bits, against its own bound.

The protocol's formula (``codegen.protocol.bus_load``, every frame with worst-case stuffing)
bounds both: a control period at ``worst`` (21.6 % for (2, 1)), an exchange at
``exchange_bits``; these are bounds, never measurements.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from codegen.protocol import (
    BITRATE,
    CONSTANTS_PAGE,
    ID_DUMP,
    ID_HELLO,
    ID_STATUS,
    IDENTITY_PAGE,
    PERIOD_S,
    frame_bits_exact,
)

from .logs import read_frames


@dataclass(frozen=True)
class MeasuredLoad:
    """Load per control period of one logged run, as fractions of the period, and the
    start-up and end exchanges apart (``exchanges`` bursts, the largest ``exchange_max_bits``
    bits of ``exchange_max_frames`` frames)."""

    frames: int
    periods: int
    mean: float
    max: float
    mean_frame_bits: float
    exchanges: int = 0
    exchange_max_bits: int = 0
    exchange_max_frames: int = 0

    def as_json(self) -> dict:
        return {"frames": self.frames, "periods": self.periods,
                "mean_fraction": round(self.mean, 4), "max_fraction": round(self.max, 4),
                "mean_frame_bits": round(self.mean_frame_bits, 2),
                "exchanges": self.exchanges, "exchange_max_bits": self.exchange_max_bits,
                "exchange_max_frames": self.exchange_max_frames}


def step_of(data: bytes) -> int | None:
    """The step index of a protocol frame (bytes 2-3, little endian), None if too short."""
    return int.from_bytes(data[2:4], "little") if len(data) >= 4 else None


def is_exchange_frame(can_id: int, data: bytes, answering_hello: bool) -> bool:
    """Whether a frame belongs to a start-up or end exchange: HELLO, DUMP, or (right after a
    HELLO, ``answering_hello``) STATUS page IDENTITY or CONSTANTS."""
    if can_id in (ID_HELLO, ID_DUMP):
        return True
    page = data[1] >> 4 if len(data) >= 2 else None
    return answering_hello and can_id == ID_STATUS and page in (IDENTITY_PAGE, CONSTANTS_PAGE)


def measure_log(path: str | Path, *, period_s: float = PERIOD_S,
                bitrate: int = BITRATE) -> MeasuredLoad:
    """The per-period load of the frames in ``path`` (candump ``.log`` or ``.blf``), the
    exchanges apart."""
    per_step: dict[int, int] = defaultdict(int)
    exchanges: list[list[int]] = []  # [bits, frames] of each exchange, in order
    total_bits = frames = 0
    answering = False  # inside a HELLO's answer (until the first frame of a step)
    for message in read_frames(path):
        if message.is_extended_id or message.is_remote_frame or message.is_error_frame:
            continue
        data = bytes(message.data)
        bits = frame_bits_exact(message.arbitration_id, data)
        frames += 1
        total_bits += bits
        if message.arbitration_id == ID_HELLO:
            exchanges.append([0, 0])
            answering = True
        if is_exchange_frame(message.arbitration_id, data, answering) and exchanges:
            exchanges[-1][0] += bits
            exchanges[-1][1] += 1
            continue
        answering = False
        step = step_of(data)
        if step is not None:
            per_step[step] += bits
    if not per_step:
        raise ValueError(f"{path}: no protocol frames to measure the bus load from")
    capacity = period_s * bitrate
    loads = [bits / capacity for bits in per_step.values()]
    largest = max(exchanges, default=[0, 0])
    return MeasuredLoad(frames, len(loads), sum(loads) / len(loads), max(loads),
                        total_bits / frames, len(exchanges), largest[0], largest[1])
