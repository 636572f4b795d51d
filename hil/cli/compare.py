"""Compare two run files side by side: the paper's metrics of each, and their differences.

Prints the metrics of A and B (max |e_x|, |e_y| over 0-4 s in % of the radius; fictitious-joint
oscillation over 4-6 s and 5-6 s, half peak-to-peak in mrad) and B - A, then the max and RMS of
the differences B - A over the common samples: end-point |p_B - p_A| and each axis (mm), each
fictitious-joint angle (mrad), each joint torque (N m). Writes OUT/compare.png (the runs
overlaid, and B - A) and OUT/compare.json (every number printed). OUT defaults to B's folder.

Runs of different length (one diverged) are compared over the common samples, and the report
says so. The radius defaults to the arm's, read from summary.json (or sweep.json) beside B or A
(key "radius", else the shipped arm named by key "arm"), else 0.2 m. The exit code is 0 (a
report), unless --max-endpoint-mm is given: then 1 if the largest end-point difference exceeds
it or the runs differ in length (not every sample compared).

examples:
  flexarm compare out/sim/composite.npz out/sim/adaptive.npz
  flexarm compare out/float/adaptive.npz out/fixed/adaptive.npz --label-a float --label-b fixed
  flexarm compare out/sweep/float.npz out/sweep/fixed-24.npz --max-endpoint-mm 1.0   # CI check
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from reference.arm import ArmSpecError, load_arm

from .. import plots
from ..compare import Comparison, compare_runs, load_pair
from ..results import write_json
from .main import EXIT_FAILED, EXIT_OK, UserError, output_folder

HELP = "compare two run files: paper metrics side by side and their differences"

DEFAULT_RADIUS = 0.2
#: files beside a run that name its arm (key "arm"), in the order they are tried
RUN_SUMMARIES = ("summary.json", "sweep.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("a", type=Path, metavar="A.npz", help="the first run (the reference)")
    parser.add_argument("b", type=Path, metavar="B.npz", help="the second run")
    parser.add_argument("--radius", type=float, default=None, metavar="M",
                        help="path radius for the %% figures (default: the arm's, from "
                             "summary.json beside the runs, else 0.2)")
    parser.add_argument("--out", type=Path, default=None,
                        metavar="DIR",
                        help="folder for compare.png and compare.json (default: B's folder)")
    parser.add_argument("--label-a", default=None, metavar="NAME",
                        help="name of A in the report (default: its file name)")
    parser.add_argument("--label-b", default=None, metavar="NAME",
                        help="name of B in the report (default: its file name)")
    parser.add_argument("--max-endpoint-mm", type=float, default=None, metavar="X",
                        help="fail (exit 1) if max |p_B - p_A| exceeds X mm or the runs differ "
                             "in length")
    parser.add_argument("--no-plots", action="store_true", help="skip compare.png")


def default_labels(a: Path, b: Path) -> tuple[str, str]:
    """The file stems; with the folder when the stems are the same."""
    if a.stem != b.stem:
        return a.stem, b.stem
    la, lb = f"{a.parent.name}/{a.stem}", f"{b.parent.name}/{b.stem}"
    return (la, lb) if la != lb else ("A", "B")


def default_radius(paths: list[Path]) -> tuple[float, str]:
    """The arm's path radius from a summary beside the runs, else 0.2; and where it came from."""
    problems = []
    for path in paths:
        for name in RUN_SUMMARIES:
            summary = path.parent / name
            if not summary.is_file():
                continue
            try:
                data = json.loads(summary.read_text())
                arm = data["arm"]
                radius = data.get("radius")
                if not (isinstance(radius, int | float) and math.isfinite(radius) and radius > 0):
                    radius = load_arm(arm).path.radius
            except (OSError, ValueError, KeyError, TypeError, AttributeError,
                    ArmSpecError) as exc:
                problems.append(f"{summary}: no usable arm ({str(exc).splitlines()[0]})")
                continue
            return radius, f"arm {arm}, from {summary}"
    source = "default"
    if problems:
        source += "; " + "; ".join(problems)
    return DEFAULT_RADIUS, source


def run(args) -> int:
    if args.radius is not None and not (math.isfinite(args.radius) and args.radius > 0):
        raise UserError(f"--radius: must be a positive number of metres, got {args.radius}")
    if args.max_endpoint_mm is not None and not (math.isfinite(args.max_endpoint_mm)
                                                 and args.max_endpoint_mm >= 0):
        raise UserError(f"--max-endpoint-mm: must be >= 0, got {args.max_endpoint_mm}")
    run_a, run_b = load_pair(args.a, args.b)
    if args.radius is not None:
        radius, radius_source = args.radius, "--radius"
    else:
        radius, radius_source = default_radius([args.b, args.a])
    labels = default_labels(args.a, args.b)
    label_a, label_b = args.label_a or labels[0], args.label_b or labels[1]
    comparison = compare_runs(run_a, run_b, radius)
    out: Path = args.out if args.out is not None else args.b.parent

    print(f"A = {label_a}: {args.a} ({comparison.samples_a} samples)")
    print(f"B = {label_b}: {args.b} ({comparison.samples_b} samples)")
    print(f"radius {radius:g} m ({radius_source})")
    print()
    print(format_metrics(comparison, label_a, label_b))
    print()
    note = comparison.note(label_a, label_b)
    if note:
        print(f"note: {note}")
    if comparison.desired_max_mm > 1e-6:
        print(f"note: the desired paths differ too (max |pd_B - pd_A| = "
              f"{comparison.desired_max_mm:.4g} mm)")
    print(format_differences(comparison))

    check = None
    status = EXIT_OK
    if args.max_endpoint_mm is not None:
        worst = comparison.endpoint_max_mm
        passed = math.isfinite(worst) and worst <= args.max_endpoint_mm and not comparison.truncated
        check = {"max_endpoint_mm": args.max_endpoint_mm, "passed": passed}
        why = (f"max |p_B - p_A| = {worst:.4g} mm "
               f"{'<=' if worst <= args.max_endpoint_mm else '>'} {args.max_endpoint_mm:g} mm")
        if comparison.truncated:
            why += "; the runs differ in length, not every sample was compared"
        print(f"check: {why}: {'ok' if passed else 'FAILED'}")
        status = EXIT_OK if passed else EXIT_FAILED

    output_folder(out)
    report = {"a": {"path": str(args.a), "label": label_a},
              "b": {"path": str(args.b), "label": label_b},
              "radius": radius, "radius_source": radius_source,
              **comparison.as_json(), "note": note, "check": check}
    write_json(out / "compare.json", report)
    written = [out / "compare.json"]
    if not args.no_plots:
        written.insert(0, plots.plot_compare(run_a, run_b, (label_a, label_b),
                                             out / "compare.png"))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return status


METRIC_ROWS = (
    ("max |e_x| 0-4 s (% of radius)", "max_ex_percent"),
    ("max |e_y| 0-4 s (% of radius)", "max_ey_percent"),
    ("oscillation 4-6 s (mrad)", "oscillation_4_6_mrad"),
    ("oscillation 5-6 s (mrad)", "oscillation_5_6_mrad"),
)


def format_metrics(c: Comparison, label_a: str, label_b: str) -> str:
    width = max(12, len(label_a), len(label_b))
    lines = [f"{'paper metrics':32s} {label_a:>{width}s} {label_b:>{width}s} {'B - A':>10s}"]
    difference = c.metrics_difference
    for title, key in METRIC_ROWS:
        lines.append(f"{title:32s} {_number(c.metrics_a[key], width, '.3f')} "
                     f"{_number(c.metrics_b[key], width, '.3f')} "
                     f"{_number(difference[key], 10, '.3f', '+')}")
    return "\n".join(lines)


def format_differences(c: Comparison) -> str:
    lines = [f"differences B - A over {c.samples} common samples (0-{c.t_end:g} s)"
             f"{'max |.|':>12s} {'RMS':>11s}"]
    width = len(lines[0]) - 24

    def row(title: str, stat) -> None:
        lines.append(f"{title:{width}s}{stat.max:12.4g} {stat.rms:11.4g}")

    names = {"endpoint": "end-point |p_B - p_A|", "orientation": "orientation",
             "deflection": "deflection", "torque": "torque"}
    for key, quantity in c.quantities.items():
        if quantity.overall is None:
            lines.append(f"{names[key]} ({quantity.unit}): none (no such signal)")
            continue
        if key == "endpoint":
            row(f"{names[key]} ({quantity.unit})", quantity.overall)
            for axis, stat in quantity.components.items():
                row(f"  {axis} ({quantity.unit})", stat)
            continue
        for component, stat in quantity.components.items():
            row(f"{names[key]} {component} ({quantity.unit})", stat)
    return "\n".join(lines)


def _number(value: float, width: int, spec: str, sign: str = "") -> str:
    """A figure, or '-' where the run has none (it ended before the window); a figure that
    rounds to zero is printed as 0, never -0."""
    if not math.isfinite(value):
        return f"{'-':>{width}s}"
    text = f"{value:{sign}{width}{spec}}"
    if float(text) == 0.0:                        # -0.0004 -> "-0.000": drop the sign
        text = f"{0.0:{sign}{width}{spec}}".replace("+", " " if sign else "")
    return text
