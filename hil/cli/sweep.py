"""Word-length sweep of the fixed-point adaptive controller against the float one.

Measures the float program's signal peaks once (the scaling planner's scenarios), then for each
word length W plans the Q formats for W-bit words, runs the fixed-point controller program in
closed loop with the float plant, and compares it with the float adaptive closed loop (run once).
Prints one row per W: the largest end-point deviation from float |p_fixed - p_float| (mm, over
the samples both have), tracking max |e_x|, |e_y| over 0-4 s in % of the radius, RLSE covariance
resets, saturations (total and the three sites with most), and whether it diverged and when.

Going down from the longest word, the first W that diverges, deviates more than --break-mm from
float or saturates heavily (more than --heavy-saturation-rate per control step) is where it
breaks; it is marked. A run that diverges is a result, not an error: it is recorded (exit 0).
Writes OUT/sweep.json, OUT/sweep.png (deviation vs word length, log scale; saturations), the
runs OUT/float.npz and OUT/fixed-W.npz (for 'flexarm compare') and the plans OUT/plan-W.json.
The float peaks take about 6 s, each word length about 2 s.

examples:
  flexarm sweep --out out/sweep
  flexarm sweep --bits 20 24 28 32 --out out/sweep
  flexarm compare out/sweep/float.npz out/sweep/fixed-20.npz     # one word length in detail
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from tqdm import tqdm

from reference.cases import Options, Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.controller import ProgramController
from reference.fixed.plan import (
    DEFAULT_HEADROOM,
    DEFAULT_SCENARIOS,
    PlanError,
    measure_peaks,
    propose_plan,
)
from reference.metrics import paper_metrics

from .. import plots
from ..compare import endpoint_deviation_mm
from ..results import save_run, write_json
from .main import EXIT_FAILED, EXIT_OK, UserError, output_folder

HELP = "sweep the fixed-point word length: deviation from float, saturations, divergence"

DEFAULT_BITS = (16, 20, 24, 28, 32)
MIN_BITS, MAX_BITS = 8, 32


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arm", default="paper-two-link",
                        help="shipped arm name or path to an arm TOML (default: %(default)s)")
    parser.add_argument("--bits", type=int, nargs="+", default=list(DEFAULT_BITS), metavar="W",
                        help=f"word lengths to run, {MIN_BITS}..{MAX_BITS} "
                             f"(default: {' '.join(map(str, DEFAULT_BITS))})")
    parser.add_argument("--headroom", type=float, default=DEFAULT_HEADROOM,
                        help="scaling headroom over the measured peaks (default: %(default)s)")
    parser.add_argument("--break-mm", type=float, default=1.0, metavar="MM",
                        help="a word length breaks past this end-point deviation from float "
                             "(default: %(default)s)")
    parser.add_argument("--heavy-saturation-rate", type=float, default=0.01, metavar="R",
                        help="... or past this many saturations per control step "
                             "(default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("out/sweep"),
                        help="output folder (default: %(default)s)")
    parser.add_argument("--no-plots", action="store_true", help="skip sweep.png")


def check_args(args) -> list[int]:
    bits = sorted(set(args.bits), reverse=True)
    bad = [w for w in bits if not MIN_BITS <= w <= MAX_BITS]
    if bad:
        raise UserError(f"--bits: word lengths must be in {MIN_BITS}..{MAX_BITS}, got "
                        f"{', '.join(map(str, bad))}")
    if not (math.isfinite(args.headroom) and args.headroom >= 1.0):
        raise UserError(f"--headroom: must be >= 1, got {args.headroom}")
    if not (math.isfinite(args.break_mm) and args.break_mm > 0):
        raise UserError(f"--break-mm: must be > 0, got {args.break_mm}")
    if not (math.isfinite(args.heavy_saturation_rate) and args.heavy_saturation_rate >= 0):
        raise UserError(f"--heavy-saturation-rate: must be >= 0, got "
                        f"{args.heavy_saturation_rate}")
    return bits


def run(args) -> int:
    bits_list = check_args(args)
    options = Options(adaptation="paper")    # the integer program is the paper's law
    scenario = Scenario.load(args.arm, **options.__dict__)
    radius = scenario.arm.path.radius
    out: Path = output_folder(args.out)
    summary = {"arm": scenario.arm.name, "arm_argument": args.arm, "radius": radius,
               "headroom": args.headroom, "break_mm": args.break_mm,
               "heavy_saturation_rate": args.heavy_saturation_rate,
               "options": {k: v for k, v in options.__dict__.items() if k != "sensors"},
               "word_lengths": []}
    total = len(DEFAULT_SCENARIOS) + 1 + len(bits_list)
    with tqdm(total=total, desc="float peaks", unit="run", leave=False, disable=None,
              file=sys.stderr) as bar:
        started = time.perf_counter()
        try:
            peaks = measure_peaks(args.arm, options, progress=lambda _label: bar.update(),
                                  adaptation="paper")
        except PlanError as exc:
            raise UserError(f"measuring the float peaks: {exc}") from None
        summary["peaks_seconds"] = round(time.perf_counter() - started, 3)

        bar.set_description("float adaptive")
        started = time.perf_counter()
        controller = scenario.make_controller("adaptive")
        record = scenario.run(controller)
        reference = record.arrays()
        save_run(out / "float.npz", reference)
        metrics = paper_metrics(reference["t"], reference["p"], reference["pd"],
                                reference["eps"], radius)
        summary["float"] = {
            **{k: (v if math.isfinite(v) else None) for k, v in metrics.items()},
            "rlse_resets": controller.rlse.resets, "samples": len(reference["t"]),
            "seconds": round(time.perf_counter() - started, 3), "file": "float.npz",
            "diverged_at": record.error.time if record.error else None}
        bar.update()
        if record.error is not None:
            print(f"the float adaptive reference {record.error}: nothing to compare against")
            write_json(out / "sweep.json", summary)
            return EXIT_FAILED

        for bits in bits_list:
            bar.set_description(f"fixed {bits} bits")
            entry = run_word_length(scenario, peaks, bits, args, reference, out)
            summary["word_lengths"].append(entry)
            bar.update()
            write_json(out / "sweep.json", summary)

    summary["breaks_at"], summary["shortest_sound"] = find_break(summary["word_lengths"])
    write_json(out / "sweep.json", summary)
    written = [out / "sweep.json"]
    if not args.no_plots:
        written.insert(0, plots.plot_sweep(summary["word_lengths"], args.break_mm,
                                           out / "sweep.png"))

    print(f"word-length sweep, {scenario.arm.name}, adaptive controller (fixed point, float "
          f"plant) vs float; radius {radius} m, headroom {args.headroom:g}")
    print(format_table(summary))
    print(verdict(summary))
    print(f"wrote {', '.join(str(p) for p in written)}; runs float.npz, fixed-W.npz and plans "
          f"plan-W.json in {out}/")
    return EXIT_OK


def break_reasons(error, deviation_mm: float, saturations: int, samples: int, break_mm: float,
                  heavy_rate: float) -> list[str]:
    """Why a word length breaks: diverged, deviates past ``break_mm``, saturates heavily."""
    reasons = []
    if error is not None:
        reasons.append(f"diverged at t = {error.time:.3f} s ({error.quantity})")
    if not deviation_mm <= break_mm:                  # NaN deviates too
        reasons.append(f"deviation > {break_mm:g} mm")
    if saturations > heavy_rate * samples:
        reasons.append(f"saturates heavily ({saturations} in {samples} steps)")
    return reasons


def find_break(entries: list[dict]) -> tuple[int | None, int | None]:
    """(first broken W going down, shortest W above it), from entries of any order."""
    ordered = sorted(entries, key=lambda e: -e["bits"])
    breaks_at = next((e["bits"] for e in ordered if e["broken"]), None)
    sound = [e["bits"] for e in ordered if breaks_at is None or e["bits"] > breaks_at]
    return breaks_at, (min(sound) if sound else None)


def run_word_length(scenario: Scenario, peaks: dict, bits: int, args, reference: dict,
                    out: Path) -> dict:
    """One fixed-point closed loop at ``bits``-bit words, compared with the float reference."""
    started = time.perf_counter()
    plan = propose_plan(args.arm, scenario.options, bits=bits, headroom=args.headroom,
                        peaks=peaks, adaptation="paper")
    plan.save(out / f"plan-{bits}.json")
    backend = FixedBackend(plan.fracs(), bits=bits)
    controller = ProgramController(scenario, backend)
    record = scenario.run(controller)
    arrays = record.arrays()
    save_run(out / f"fixed-{bits}.npz", arrays)
    dev_max, dev_rms, common = endpoint_deviation_mm(reference["p"], arrays["p"])
    metrics = paper_metrics(arrays["t"], arrays["p"], arrays["pd"], arrays["eps"],
                            scenario.arm.path.radius)
    saturations = backend.sat.as_dict()
    top = sorted(saturations.items(), key=lambda kv: (-kv[1], kv[0]))[:3]
    samples = len(arrays["t"])
    reasons = break_reasons(record.error, dev_max, backend.sat.total(), samples, args.break_mm,
                            args.heavy_saturation_rate)
    return {
        "bits": bits,
        "status": "diverged" if record.error is not None else "ok",
        "broken": "; ".join(reasons) or None,
        "deviation_max_mm": dev_max if math.isfinite(dev_max) else None,
        "deviation_rms_mm": dev_rms if math.isfinite(dev_rms) else None,
        "compared_samples": common,
        "samples": samples,
        **{k: (v if math.isfinite(v) else None) for k, v in metrics.items()},
        "saturations_total": backend.sat.total(),
        "saturations_top": [{"site": site, "count": count} for site, count in top],
        "saturations": saturations,
        "rlse_resets": controller.state.rlse_resets,
        "inversion_faults": getattr(controller.state, "inversion_faults", None),
        "diverged_at": record.error.time if record.error is not None else None,
        "divergence": str(record.error) if record.error is not None else None,
        "seconds": round(time.perf_counter() - started, 3),
        "file": f"fixed-{bits}.npz",
        "plan": f"plan-{bits}.json",
    }


def format_table(summary: dict) -> str:
    head = (f"{'bits':>5s} {'dev max mm':>11s} {'dev RMS mm':>11s} {'ex %':>7s} {'ey %':>7s} "
            f"{'resets':>6s} {'sat':>6s} {'diverged':>9s}  top saturation sites")
    rows = [head]
    ref = summary["float"]
    rows.append(f"{'float':>5s} {'-':>11s} {'-':>11s} {_pct(ref['max_ex_percent'])} "
                f"{_pct(ref['max_ey_percent'])} {ref['rlse_resets']:6d} {'-':>6s} {'-':>9s}  "
                f"(reference)")
    for e in summary["word_lengths"]:
        top = ", ".join(f"{s['site']} {s['count']}" for s in e["saturations_top"]) or "-"
        diverged = f"{e['diverged_at']:.3f} s" if e["diverged_at"] is not None else "-"
        mark = ""
        if e["bits"] == summary.get("breaks_at"):
            mark = "   <- breaks here"
        elif e["broken"]:
            mark = "   (broken)"
        rows.append(f"{e['bits']:5d} {_dev(e['deviation_max_mm'])} {_dev(e['deviation_rms_mm'])} "
                    f"{_pct(e['max_ex_percent'])} {_pct(e['max_ey_percent'])} "
                    f"{e['rlse_resets']:6d} {e['saturations_total']:6d} {diverged:>9s}  "
                    f"{top}{mark}")
    return "\n".join(rows)


def verdict(summary: dict) -> str:
    breaks_at, sound = summary["breaks_at"], summary["shortest_sound"]
    if breaks_at is None:
        return (f"holds at every word length tried (down to {sound} bits: deviation <= "
                f"{summary['break_mm']:g} mm, no divergence, no heavy saturation)")
    entry = next(e for e in summary["word_lengths"] if e["bits"] == breaks_at)
    held = (f"; {sound} bits is the shortest word that holds" if sound is not None
            else "; no word length tried holds")
    return f"breaks at {breaks_at} bits: {entry['broken']}{held}"


def _pct(value) -> str:
    return f"{value:7.3f}" if value is not None and math.isfinite(value) else f"{'-':>7s}"


def _dev(value) -> str:
    return f"{value:11.4g}" if value is not None else f"{'-':>11s}"
