"""The bus load a run really put on the wire: its logged frames, each with its real stuffing.

Every frame of the log is counted with ``codegen.protocol.frame_bits_exact`` (SOF to the CRC
stuffed bit by bit as a CAN controller does, then the 13 unstuffed bits of delimiters, EOF and
interframe space) and grouped into control periods by the step index every frame carries
(bytes 2-3); a period's load is its bits over the bits one 5 ms period holds at 1 Mbit/s. The
protocol's formula (``codegen.protocol.bus_load``, every frame with worst-case stuffing) is a
bound on these figures, never a measurement.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from codegen.protocol import BITRATE, PERIOD_S, frame_bits_exact

from .logs import read_frames


@dataclass(frozen=True)
class MeasuredLoad:
    """Load per control period of one logged run, as fractions of the period."""

    frames: int
    periods: int
    mean: float
    max: float
    mean_frame_bits: float

    def as_json(self) -> dict:
        return {"frames": self.frames, "periods": self.periods,
                "mean_fraction": round(self.mean, 4), "max_fraction": round(self.max, 4),
                "mean_frame_bits": round(self.mean_frame_bits, 2)}


def step_of(data: bytes) -> int | None:
    """The step index of a protocol frame (bytes 2-3, little endian), None if too short."""
    return int.from_bytes(data[2:4], "little") if len(data) >= 4 else None


def measure_log(path: str | Path, *, period_s: float = PERIOD_S,
                bitrate: int = BITRATE) -> MeasuredLoad:
    """The per-period load of the frames in ``path`` (candump ``.log`` or ``.blf``)."""
    per_step: dict[int, int] = defaultdict(int)
    total_bits = frames = 0
    for message in read_frames(path):
        if message.is_extended_id or message.is_remote_frame or message.is_error_frame:
            continue
        data = bytes(message.data)
        bits = frame_bits_exact(message.arbitration_id, data)
        frames += 1
        total_bits += bits
        step = step_of(data)
        if step is not None:
            per_step[step] += bits
    if not per_step:
        raise ValueError(f"{path}: no protocol frames to measure the bus load from")
    capacity = period_s * bitrate
    loads = [bits / capacity for bits in per_step.values()]
    return MeasuredLoad(frames, len(loads), sum(loads) / len(loads), max(loads),
                        total_bits / frames)
