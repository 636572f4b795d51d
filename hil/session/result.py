"""Everything a run measured (:class:`SessionResult`) and its JSON-ready summary.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from codegen.protocol import (
    Fault,
    Protocol,
    Reject,
    bus_load,
)

from .model import ExpectedAnswer, FirmwareModel


@dataclass
class SessionResult:
    """Everything a run measured; :meth:`summary` is the JSON-ready part."""

    mode: str
    channel: str
    steps_planned: int
    protocol: Protocol
    out_dir: Path
    steps_done: int = 0
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    torque_words: np.ndarray | None = None  # steps_done x n, the words applied
    answered: np.ndarray | None = None      # steps_done, bool: the firmware answered the step
    input_words: dict[str, np.ndarray] = field(default_factory=dict)  # q, delta, p words sent
    frames_sent: Counter = field(default_factory=Counter)      # by kind
    frames_received: Counter = field(default_factory=Counter)  # by kind
    plant_rejected: Counter = field(default_factory=Counter)   # by Reject name
    model: FirmwareModel | None = None  # the firmware's expected state at the end
    expected: list[ExpectedAnswer | None] = field(default_factory=list)  # per step sent
    unexpected_answers: int = 0  # torque sets for another step than the one waited for
    #: the start-up (and end) exchanges: per HELLO, the IDENTITY page and the state words
    hellos: list[dict] = field(default_factory=list)
    #: every word the firmware exposed that differs from the model's: state words (named),
    #: status fields (named, with their page and step); empty when all agree
    word_mismatches: list[str] = field(default_factory=list)
    status: dict[str, int] = field(default_factory=dict)  # latest value of every status field
    status_history: list[dict] = field(default_factory=list)
    latency_s: np.ndarray | None = None    # per step: first input sent -> last torque received
    lateness_s: np.ndarray | None = None   # real time: send instant minus its schedule
    deadline_misses: int = 0
    schedule_slips: int = 0  # real time: the plant fell a whole period behind; re-anchored
    elapsed_s: float = 0.0
    cpu_s: float = 0.0  # the plant side's CPU over the steps (time.process_time), as elapsed_s
    io_calls: int = 0  # system calls of the plant side's frame I/O (hil.link.FrameLink)
    #: the plant side's getrusage over the steps, as cpu_s: user_s, system_s, minor_faults,
    #: major_faults, voluntary_switches, involuntary_switches (where the CPU goes in a guest)
    usage: dict = field(default_factory=dict)
    error: str | None = None
    error_kind: str | None = None  # "diverged", "firmware-silent", "interrupted", "error"
    firmware: dict = field(default_factory=dict)
    logs: tuple[Path, ...] = ()

    @property
    def steps_per_s(self) -> float:
        return self.steps_done / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def firmware_rejected(self) -> dict[str, int]:
        """The firmware's rejection counters from its last status pages (REJ_*)."""
        return {reason.name: self.status[f"rej_{reason.name.lower()}"] for reason in Reject
                if f"rej_{reason.name.lower()}" in self.status}

    def latency_figures(self) -> dict[str, float] | None:
        return _figures(self.latency_s)

    def io_calls_per_step(self) -> dict[str, float | None]:
        """System calls per step for frame I/O: the plant side's and the firmware's (from
        its STOPPED line; None when it did not stop cleanly)."""
        steps = max(self.steps_done, 1)
        firmware = self.firmware.get("stopped", {}).get("io_calls")
        return {"plant": round(self.io_calls / steps, 2),
                "firmware": round(int(firmware) / steps, 2) if firmware is not None else None}

    def lateness_figures(self) -> dict[str, float] | None:
        return _figures(self.lateness_s)

    def summary(self) -> dict:
        load = bus_load(self.protocol)
        fault = self.status.get("fault")
        summary = {
            "mode": self.mode, "channel": self.channel,
            "steps": self.steps_done, "steps_planned": self.steps_planned,
            "steps_answered": int(self.answered.sum()) if self.answered is not None else 0,
            "elapsed_s": round(self.elapsed_s, 3),
            "steps_per_s": round(self.steps_per_s, 1),
            "frames_sent": {"total": sum(self.frames_sent.values()), **self.frames_sent},
            "frames_received": {"total": sum(self.frames_received.values()),
                                **self.frames_received},
            "rejected_frames": {
                "firmware": self.firmware_rejected(),
                "firmware_expected": ({r.name: c for r, c in self.model.rx.rejected.items()}
                                      if self.model is not None else None),
                "plant": {reason.name: self.plant_rejected.get(reason.name, 0)
                          for reason in Reject},
            },
            "steps_dropped": {"firmware": self.status.get("steps_dropped"),
                              "firmware_expected": (self.model.rx.steps_dropped
                                                    if self.model is not None else None)},
            "unexpected_answers": self.unexpected_answers,
            "start_up_exchanges": [{"when": h["when"],
                                    "config_digest": f"0x{h['identity']['config_digest']:08X}",
                                    "constants_digest": (
                                        f"0x{h['constants']['constants_digest']:08X}"
                                        if h.get("constants") else None),
                                    "state_words": len(h["words"]),
                                    "words_not_compared": h.get("words_not_compared")}
                                   for h in self.hellos],
            "word_mismatches": self.word_mismatches,
            "firmware_status": {**self.status,
                                "fault_name": Fault(fault).name if fault is not None else None},
            "bus_load": {"description": load.describe(), "worst_fraction": round(load.worst, 4),
                         "average_fraction": round(load.average, 4),
                         "bits_per_frame": load.frame_bits, "worst_bits": load.worst_bits,
                         "bitrate": load.bitrate, "period_s": load.period_s,
                         "exchange_frames": load.exchange_frames,
                         "exchange_bits": load.exchange_bits},
            "latency_s": self.latency_figures(),
            "io_calls_per_step": self.io_calls_per_step(),
            "deadline_misses": self.deadline_misses if self.mode == "realtime" else None,
            "schedule_slips": self.schedule_slips if self.mode == "realtime" else None,
            "error": self.error, "error_kind": self.error_kind,
            "firmware": self.firmware,
            "logs": [p.name for p in self.logs],
        }
        if self.mode == "realtime":
            summary["send_jitter_s"] = self.lateness_figures()
        return summary


def _figures(values: np.ndarray | None) -> dict[str, float] | None:
    if values is None:
        return None
    data = np.asarray(values, dtype=float)
    data = data[np.isfinite(data)]
    if not data.size:
        return None
    return {"min": float(data.min()), "median": float(np.median(data)),
            "p99": float(np.percentile(data, 99)), "max": float(data.max()),
            "mean": float(data.mean()), "count": int(data.size)}


def fault_name(value: int | None) -> str | None:
    return Fault(value).name if value is not None else None
