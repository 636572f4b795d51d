"""The shipped adaptive mode against the computed composite law, sample by sample (issue 12).

A float campaign that runs both ``adaptive`` and ``composite`` on the same plants (e.g.
``campaigns/robustness-adaptation.toml``) gives, per sample, each law's max |e_x| and |e_y|
over 0-4 s in % of the radius; with a ``fixed`` kind of the shipped law too (e.g.
``campaigns/robustness-full.toml``) its integer program is paired with the composite law the
same way. The checks are issue 12's:

- no diverged run of the adaptive law;
- on every sample, each axis at most ``margin`` (1) percentage point worse than the composite;
- better than the composite in median over the samples with a payload of 2 kg or more;
- no saturated run of the fixed kind: a saturated integer loop is not healthy, however close
  its figures (its own float version is the reference it must track).

``flexarm campaign`` prints this table after its summary when both laws ran.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

ADAPTIVE, COMPOSITE = "float-adaptive", "float-composite"
#: the fixed kind's cases (the integer program of the campaign's law), paired the same way
FIXED = "fixed"
#: how the table names each adaptive side
SIDES = {ADAPTIVE: "shipped adaptive mode (float)", FIXED: "shipped adaptive mode (fixed point)"}
HEAVY_PAYLOAD_KG = 2.0


@dataclass(frozen=True)
class SamplePair:
    """One plant: its parameters and both laws' figures (None where a run diverged)."""

    sample: int
    params: dict
    adaptive: tuple[float, float] | None
    composite: tuple[float, float] | None
    #: the adaptive side's saturation count (the fixed kind; None for a float run)
    saturations: int | None = None

    @property
    def worse_by(self) -> float | None:
        """max over the axes of adaptive minus composite (percentage points)."""
        if self.adaptive is None:
            return float("inf")
        if self.composite is None:
            return float("-inf")
        return max(a - c for a, c in zip(self.adaptive, self.composite, strict=True))


def _figures(record: dict) -> tuple[float, float] | None:
    if record.get("status") != "ok":
        return None
    metrics = record.get("metrics") or {}
    ex, ey = metrics.get("max_ex_percent"), metrics.get("max_ey_percent")
    return None if ex is None or ey is None else (ex, ey)


def pair_samples(records: dict[str, dict], side: str = ADAPTIVE) -> list[SamplePair]:
    """Samples for which both ``side`` (``ADAPTIVE``: the float adaptive case, ``FIXED``: the
    fixed kind's integer program of the shipped law) and the composite law have a result (ok
    or diverged), in sample order. Fixed cases of the paper's law are not paired."""
    by_law: dict[str, dict[int, dict]] = {side: {}, COMPOSITE: {}}
    for case_id, record in records.items():
        for law in by_law:
            if case_id.startswith(law + "-") and record.get("status") in ("ok", "diverged") \
                    and not (law == FIXED and record.get("adaptation") == "paper"):
                by_law[law][record["sample"]] = record
    common = sorted(set(by_law[side]) & set(by_law[COMPOSITE]))
    return [SamplePair(s, by_law[side][s].get("params", {}), _figures(by_law[side][s]),
                       _figures(by_law[COMPOSITE][s]), by_law[side][s].get("saturations"))
            for s in common]


def verdict(pairs: list[SamplePair], margin: float = 1.0) -> dict:
    """Issue 12's checks over the paired samples, and no saturated adaptive run."""
    heavy = [p for p in pairs if (p.params.get("payload") or 0.0) >= HEAVY_PAYLOAD_KG
             and p.adaptive is not None and p.composite is not None]
    median_adaptive = statistics.median(max(p.adaptive) for p in heavy) if heavy else None
    median_composite = statistics.median(max(p.composite) for p in heavy) if heavy else None
    worse = [p.sample for p in pairs if p.worse_by > margin]
    saturated = [p.sample for p in pairs if p.saturations]
    return {
        "samples": len(pairs),
        "adaptive_diverged": sum(p.adaptive is None for p in pairs),
        "composite_diverged": sum(p.composite is None for p in pairs),
        "worse_than_composite_by_more_than_margin": worse,
        "margin_points": margin,
        "heavy_samples": len(heavy),
        "heavy_median_adaptive_percent": median_adaptive,
        "heavy_median_composite_percent": median_composite,
        "saturated": saturated,
        "saturations": sum(p.saturations or 0 for p in pairs),
        "passed": (bool(pairs) and not worse and not saturated
                   and all(p.adaptive is not None for p in pairs)
                   and median_adaptive is not None and median_adaptive < median_composite),
    }


def _cell(figures: tuple[float, float] | None) -> str:
    return "   diverged    " if figures is None else f"{figures[0]:6.2f} {figures[1]:6.2f}  "


def format_table(pairs: list[SamplePair], margin: float = 1.0, side: str = ADAPTIVE) -> str:
    """One line per sample, then the verdict."""
    lines = [f"{SIDES[side]} against the computed composite law, per sample "
             "(max |e_x| |e_y| over 0-4 s, % of radius)",
             f"{'sample':>6} {'payload':>7} {'Ks x':>5} {'Kd':>5} {'bits':>4} {'noise':>8}   "
             f"{'adaptive ex ey':>15} {'composite ex ey':>16} {'worse by':>8}"]
    for p in pairs:
        quantum = p.params.get("angle_quantum") or 0.0
        bits = f"{round(math.log2(2 * math.pi / quantum)):4d}" if quantum else "   -"
        worse = p.worse_by
        worse_text = ("     DIV" if worse == float("inf") else
                      "       -" if worse == float("-inf") else f"{worse:8.2f}")
        saturated = f"  SATURATED {p.saturations}" if p.saturations else ""
        damping = p.params.get("damping")
        damping_text = f"{damping:5.2f}" if damping is not None else "    -"
        lines.append(f"{p.sample:6d} {p.params.get('payload') or 0.0:7.2f} "
                     f"{p.params.get('stiffness_scale') or 1.0:5.2f} {damping_text} {bits} "
                     f"{p.params.get('noise_std') or 0.0:8.1e}   {_cell(p.adaptive)} "
                     f"{_cell(p.composite)}  {worse_text}{saturated}")
    v = verdict(pairs, margin)
    worse = v["worse_than_composite_by_more_than_margin"]
    lines.append(f"{v['samples']} samples: adaptive diverged {v['adaptive_diverged']}, "
                 f"composite diverged {v['composite_diverged']}; worse than the composite by "
                 f"more than {margin:g} point on {len(worse)} samples {worse[:20]}")
    if v["heavy_samples"]:
        lines.append(f"payload >= {HEAVY_PAYLOAD_KG:g} kg ({v['heavy_samples']} samples): median "
                     f"of max(|e_x|, |e_y|) adaptive {v['heavy_median_adaptive_percent']:.2f} %, "
                     f"composite {v['heavy_median_composite_percent']:.2f} %")
    if v["saturated"]:
        lines.append(f"unhealthy: {len(v['saturated'])} of {v['samples']} samples saturated "
                     f"({v['saturations']} saturations) {v['saturated'][:20]}")
    lines.append("issue 12 checks: " + ("pass" if v["passed"] else "FAIL"))
    return "\n".join(lines)
