"""The demo report: one ``flexarm demo`` folder as a self-contained HTML page and as Markdown.

``write_report(DIR)`` is the only function that writes: the new figures go to ``DIR/report/``,
the page to ``DIR/report.html`` (images embedded as base64 ``data:`` URIs, the CSS inline,
nothing fetched, a Content-Security-Policy that forbids fetching) and the same content to
``DIR/report.md`` (images referenced as ``report/<name>.png``). Everything else is a pure
function: reading the folder (:func:`load_results`), tables (``*_table``), figures
(``plot_*``, each writes the one PNG it is given), the document (:func:`build_document`, a list
of blocks) and its two renderings (:func:`render_html`, :func:`render_markdown`).

What the report reads, all optional (a missing part is shown as "not run", "not recorded" or
"not measured", never an error; a file that is there but unreadable is a :class:`ReportError`
naming it):

- ``float/<case>.npz``, ``float/summary.json``: the paper's four float closed loops
  (``hil.results`` run files; the summary gives the arm, each case's status);
- ``fixed/adaptive.npz``: the integer program in closed loop; ``fixed/saturation.json``:
  ``{"total": int, "sites": {site: count}}`` (as ``flexarm simulate --arith fixed`` writes it);
- ``plan.json``: the scaling plan (``signals``: name, peak, headroom, format, resolution,
  source);
- ``verify.json``: ``{"targets": [{"target", "ok", "compared", "steps", "saturations",
  "line"}]}``, one entry per target the demo verified; an entry ``{"target", "ok": null,
  "skipped": reason}`` for a target whose toolchain is missing;
- ``hil/hil.npz`` (or ``hil/adaptive.npz``): the HIL run, same arrays as a run file;
  ``hil/summary.json``: ``steps``, ``frames_sent``, ``frames_received``, ``rejected``
  ({reason: count}), ``bus_load`` (a fraction of the control period, or a dict of such
  fractions, e.g. ``{"worst": .., "average": ..}``, other entries shown as they are),
  ``latency`` ({``min``, ``median``, ``p99``, ``max``} in ms, or with a ``unit`` key: ``s``,
  ``ms``, ``us``; real-time mode only), ``torque_identical_to_fixed_point`` (bool), and
  optionally ``mode``, ``deadline_misses``, ``saturations``; any other number is listed too;
- ``bench.json``: ``{"sizes": [{"n", "m", "steps", "operations": {part: [additions,
  multiplications], "total": [..]}, "instructions": {target: [average, maximum or null]}}]}``
  (``dataclasses.asdict`` of ``codegen.bench.SizeResult``; an instruction figure may also be a
  plain number or ``{"average", "maximum"}``);
- ``campaigns/<name>/summary.json``: campaign summaries as ``flexarm campaign`` writes them
  (``hil.campaign.summarize``: ``groups`` with each kind's ``columns``, their ``headers`` and
  ``about``, ``checks``, ``passed``, ``last_run``, ``bus``); shown one table per kind, the
  fault campaign's with the outcome per fault and, below, each fault's expected behaviour.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from codegen.bench import TABLE2_TIMES_MS
from codegen.opcount import table1
from codegen.protocol import describe_protocol
from codegen.targets import TARGETS
from reference.arm import ArmSpecError, load_arm
from reference.errors import BadInputError
from reference.metrics import PAPER_TRACKING, paper_metrics

from . import plots
from .bus_load import MeasuredLoad, measure_log
from .compare import endpoint_deviation_mm
from .firmware_program import LAW_NAMES
from .results import load_run

#: the targets the demo verifies where their toolchain is present, in the order shown
EXPECTED_TARGETS = tuple(dict.fromkeys((*TARGETS, "host", "i386", "cortex-m4")))
#: the paper's 80386 clock (Table 2), to turn its times into cycles per step
PAPER_CLOCK_HZ = 30e6
#: the text shown for a part of the pipeline that did not run or left no record
NOT_RUN, NOT_RECORDED, NOT_MEASURED = "not run", "not recorded", "not measured"
#: the figure folder inside the demo folder, and the report files
FIGURE_DIR, HTML_NAME, MD_NAME = "report", "report.html", "report.md"
#: where the demo's campaigns write (one folder per campaign)
CAMPAIGN_DIR = "campaigns"
#: base campaign columns shown in the report (the others are saturation counts)
CAMPAIGN_BASE = ("cases", "ok", "diverged", "error")
#: a float case is healthy when its max |e_x|, |e_y| exceed the paper's by at most this much
#: (% of the radius): the larger of an absolute margin and a fraction of the paper's figure
#: (the paper's figures are read off its plots)
PAPER_TOLERANCE_POINTS, PAPER_TOLERANCE_RELATIVE = 1.0, 0.10
#: a fault run whose end-point error exceeds this (% of the radius) has left its bounds
FAULT_RUN_BOUND_PERCENT = 10.0
#: after a recovery from SAFE_STATE or a firmware restart the controller resumes from the
#: measured state; its worst end-point error from there on must stay under this (issue 12)
RECOVERY_BOUND_MM = 10.0
#: the float run of the paper's law beside the shipped one (``flexarm simulate --case all``)
PAPER_LAW_CASE = "adaptive-paper"
#: the demo's record of its stages (hil.cli.demo)
STAGES_NAME = "stages.json"

METRICS = (
    ("max_ex_percent", "max |e_x|, 0-4 s (% of radius)", ".2f"),
    ("max_ey_percent", "max |e_y|, 0-4 s (% of radius)", ".2f"),
    ("oscillation_4_6_mrad", "fictitious joint, half peak-to-peak 4-6 s (mrad)", ".3f"),
    ("oscillation_5_6_mrad", "fictitious joint, half peak-to-peak 5-6 s (mrad)", ".3f"),
)


class ReportError(BadInputError):
    """A file of the demo folder is there but cannot be read; the message names it."""


# ---------------------------------------------------------------------------------------------
# Reading the demo folder


@dataclass
class DemoResults:
    """Everything the report shows, as read from one demo folder (None: not there)."""

    folder: Path
    arm: str | None = None
    radius: float = float("nan")
    runs: dict[str, dict] = field(default_factory=dict)  # float cases, paper order first
    summary: dict | None = None                          # float/summary.json
    fixed: dict | None = None                            # fixed/adaptive.npz
    saturation: dict | None = None                       # fixed/saturation.json
    plan: list[dict] | None = None                       # plan.json "signals"
    verify: list[dict] | None = None                     # verify.json "targets"
    hil_ran: bool = False                                # DIR/hil/ exists
    hil: dict | None = None                              # hil/hil.npz
    hil_summary: dict | None = None                      # hil/summary.json
    bench: list[dict] | None = None                      # bench.json "sizes"
    campaigns: list[dict] = field(default_factory=list)  # campaigns/*/summary.json
    stages: list[dict] | None = None                     # stages.json "stages"
    bus_measured: MeasuredLoad | None = None             # hil/frames.log, real stuffing
    adaptation: str | None = None                        # plan.json "adaptation": the law run

    @property
    def law(self) -> str:
        """The adaptive law the fixed point, firmware and HIL ran (from the plan)."""
        return LAW_NAMES.get(self.adaptation or "", "law not recorded")

    @property
    def n(self) -> int | None:
        """Actual joints (torque columns) of the runs, if any run is there."""
        run = next(iter(self.runs.values()), self.fixed)
        return None if run is None else _width(run["tau"])

    @property
    def m(self) -> int | None:
        """Fictitious joints (deflection columns) of the runs, if any run is there."""
        run = next(iter(self.runs.values()), self.fixed)
        return None if run is None else _width(run["eps"])


def read_json(path: Path) -> dict | list | None:
    """The parsed file, or None when it does not exist; ReportError when it is not JSON."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: not readable JSON: {exc}") from None


def read_run(path: Path) -> dict | None:
    """A run file (``hil.results.load_run``), or None when it does not exist."""
    if not path.is_file():
        return None
    try:
        return load_run(path)
    except ValueError as exc:
        raise ReportError(str(exc).splitlines()[0]) from None


def load_results(folder: str | Path) -> DemoResults:
    """Read what the demo wrote into ``folder`` (see the module docstring for the files)."""
    folder = Path(folder)
    results = DemoResults(folder)
    float_dir = folder / "float"
    if float_dir.is_dir():
        names = sorted(p.stem for p in float_dir.glob("*.npz"))
        order = [c for c in PAPER_TRACKING if c in names] + [c for c in names
                                                            if c not in PAPER_TRACKING]
        results.runs = {case: read_run(float_dir / f"{case}.npz") for case in order}
    results.summary = _mapping(read_json(float_dir / "summary.json"), float_dir / "summary.json")
    results.fixed = read_run(folder / "fixed" / "adaptive.npz")
    results.saturation = _mapping(read_json(folder / "fixed" / "saturation.json"),
                                  folder / "fixed" / "saturation.json")
    plan = _mapping(read_json(folder / "plan.json"), folder / "plan.json")
    results.plan = None if plan is None else list(plan.get("signals", []))
    results.adaptation = None if plan is None else str(plan.get("adaptation", "paper"))
    verify = read_json(folder / "verify.json")
    results.verify = verify.get("targets", []) if isinstance(verify, dict) else verify
    hil_dir = folder / "hil"
    results.hil_ran = hil_dir.is_dir()
    for name in ("hil.npz", "adaptive.npz"):
        if results.hil is None:
            results.hil = read_run(hil_dir / name)
    results.hil_summary = _mapping(read_json(hil_dir / "summary.json"), hil_dir / "summary.json")
    bench = read_json(folder / "bench.json")
    results.bench = bench.get("sizes", []) if isinstance(bench, dict) else bench
    for path in sorted((folder / CAMPAIGN_DIR).glob("*/summary.json")):
        summary = _mapping(read_json(path), path)
        if not isinstance(summary.get("groups"), dict):
            raise ReportError(f"{path}: not a campaign summary (no groups)")
        results.campaigns.append(summary)
    stages = _mapping(read_json(folder / STAGES_NAME), folder / STAGES_NAME)
    results.stages = None if stages is None else list(stages.get("stages", []))
    log = hil_dir / "frames.log"
    if log.is_file():
        try:
            results.bus_measured = measure_log(log)
        except ValueError as exc:
            raise ReportError(str(exc).splitlines()[0]) from None
    results.arm = (results.summary or {}).get("arm")
    results.radius = path_radius(results.arm, [*results.runs.values(), results.fixed])
    return results


def path_radius(arm: str | None, runs: list[dict | None]) -> float:
    """The circle's radius: from the arm spec when it loads, else half the x extent of p_d."""
    if arm:
        try:
            return float(load_arm(arm).path.radius)
        except (ArmSpecError, OSError):
            pass
    for run in runs:
        if run is not None:
            x = np.asarray(run["pd"], dtype=float)[:, 0]
            return float(x.max() - x.min()) / 2.0
    return float("nan")


def _mapping(value, path: Path) -> dict | None:
    if value is not None and not isinstance(value, dict):
        raise ReportError(f"{path}: expected a JSON object, got {type(value).__name__}")
    return value


def _width(values) -> int:
    values = np.asarray(values)
    return 1 if values.ndim == 1 else int(values.shape[1])


# ---------------------------------------------------------------------------------------------
# Tables


@dataclass(frozen=True)
class Cell:
    """A table cell; ``tone`` colours it in HTML: ``ok``, ``bad`` or ``missing``."""

    text: str
    tone: str = ""


@dataclass
class Table:
    headers: list[str]
    rows: list[list[Cell | str]]
    caption: str = ""


def fmt(value, spec: str = ".3g", unit: str = "") -> str:
    """A number as text; None and NaN as an em dash."""
    if value is None or isinstance(value, str):
        return value or "\u2014"
    if isinstance(value, bool):
        return "yes" if value else "no"
    value = float(value)
    if not math.isfinite(value):
        return "\u2014"
    return f"{value:{spec}}{unit}"


def missing(text: str = NOT_RUN) -> Cell:
    return Cell(text, "missing")


def run_metrics(run: dict, radius: float) -> dict[str, float]:
    """The paper's figures of merit of one run (``reference.metrics.paper_metrics``)."""
    return paper_metrics(np.asarray(run["t"]), np.asarray(run["p"]), np.asarray(run["pd"]),
                         np.asarray(run["eps"]), radius)


def adaptive_table(results: DemoResults) -> Table:
    """The adaptive controller's figures: paper, float, fixed point and HIL side by side (the
    law the demo ran), and the paper's law in float beside them when it ran too."""
    float_run = results.runs.get("adaptive")
    hil_missing = missing(NOT_RUN if not results.hil_ran else "no run file")
    columns = [("float", float_run, missing()), ("fixed point", results.fixed, missing()),
               ("HIL", results.hil, hil_missing)]
    paper_law = results.runs.get(PAPER_LAW_CASE)
    if paper_law is not None:
        columns.append(("paper's law, float", paper_law, missing()))
    metrics = {label: run_metrics(run, results.radius) if run is not None else None
               for label, run, _ in columns}
    paper = PAPER_TRACKING.get("adaptive")
    rows = []
    for i, (key, label, spec) in enumerate(METRICS):
        row = [label, f"\u2248 {paper[i]:g}" if paper and i < 2 else "\u2014"]
        for name, run, absent in columns:
            row.append(fmt(metrics[name][key], spec) if run is not None else absent)
        rows.append(row)
    deviation = ["max end-point deviation from the float loop (mm)", "\u2014",
                 "0" if float_run is not None else missing()]
    for run, absent in ((results.fixed, missing()), (results.hil, hil_missing)):
        if run is None:
            deviation.append(absent)
        elif float_run is None:
            deviation.append(missing())
        else:
            deviation.append(fmt(endpoint_deviation_mm(float_run["p"], run["p"])[0], ".3g"))
    if paper_law is not None:
        deviation.append("\u2014")
    rows.append(deviation)
    torque = ["max |torque difference| from the fixed-point loop (N m)", "\u2014", "\u2014",
              "0" if results.fixed is not None else missing()]
    if results.hil is None:
        torque.append(hil_missing)
    elif results.fixed is None:
        torque.append(missing())
    else:
        n = min(len(results.hil["tau"]), len(results.fixed["tau"]))
        diff = np.abs(np.asarray(results.hil["tau"])[:n] - np.asarray(results.fixed["tau"])[:n])
        identical = (results.hil_summary or {}).get("torque_identical_to_fixed_point")
        text = fmt(float(diff.max()) if diff.size else None, ".3g")
        if identical is not None:
            text += " (bit-identical)" if identical else " (not identical)"
            torque.append(Cell(text, "ok" if identical else "bad"))
        else:
            torque.append(text)
    if paper_law is not None:
        torque.append("\u2014")
    rows.append(torque)
    samples = ["samples", "\u2014"]
    for _, run, absent in columns:
        samples.append(str(len(run["t"])) if run is not None else absent)
    rows.append(samples)
    law = results.law
    headers = ["figure", "paper", f"float ({law})", "fixed point", "HIL"]
    if paper_law is not None:
        headers.append("float, paper's law (4.1)-(4.8)")
    return Table(headers, rows,
                 f"Float, fixed point and HIL ran the {law}"
                 + (" (the plan's adaptation)" if results.adaptation else "")
                 + ("; the last column is the paper's RLSE law in float on the same arm and "
                    "path" if paper_law is not None else "")
                 + ". The paper gives its adaptive law's tracking as \"as good as the "
                 "composite law\" (about 2 % of the radius); it gives no oscillation figures.")


def cases_table(results: DemoResults) -> Table:
    """Every float case beside the paper's tracking figures."""
    cases = (results.summary or {}).get("cases", {})
    rows = []
    for case in dict.fromkeys((*PAPER_TRACKING, *results.runs)):
        run = results.runs.get(case)
        paper = paper_figure(case)
        paper_text = f"{paper[0]:g} / {paper[1]:g}" if paper else "\u2014"
        label = case_label(case, cases.get(case, {}))
        if run is None:
            rows.append([label, missing(), *[missing()] * 4, paper_text])
            continue
        entry = cases.get(case, {})
        metrics = run_metrics(run, results.radius)
        status = case_health(case, entry, metrics)
        rows.append([label, status, *[fmt(metrics[key], spec) for key, _, spec in METRICS],
                     paper_text])
    return Table(["case", "status", "max e_x %", "max e_y %", "osc. 4-6 s (mrad)",
                  "osc. 5-6 s (mrad)", "paper e_x / e_y %"], rows,
                 f"Float closed loops; tracking over 0-4 s in % of the "
                 f"{fmt(results.radius, 'g')} m radius.")


def paper_figure(case: str) -> tuple | None:
    """The paper's (e_x, e_y) figure for a float case (the paper's law's run: its adaptive)."""
    return PAPER_TRACKING.get("adaptive" if case == PAPER_LAW_CASE else case)


def case_label(case: str, entry: dict) -> str:
    """A float case's name with the adaptive law it ran (summary.json ``adaptation``)."""
    if case == PAPER_LAW_CASE:
        return f"adaptive ({LAW_NAMES['paper']})"
    if case == "adaptive" and entry.get("adaptation"):
        return f"adaptive ({LAW_NAMES.get(entry['adaptation'], entry['adaptation'])})"
    return case


def paper_tolerance(figure: float) -> float:
    """How far (points of % of radius) a figure may exceed the paper's and still be healthy."""
    return max(PAPER_TOLERANCE_POINTS, PAPER_TOLERANCE_RELATIVE * figure)


def case_health(case: str, entry: dict, metrics: dict) -> Cell:
    """A float case's status: diverged (red), beyond the paper's figure (amber), else ok."""
    status = entry.get("status", "ok")
    if status != "ok":
        return Cell(f"{status} at {fmt(entry.get('diverged_at'), '.3f')} s", "bad")
    paper = paper_figure(case)
    beyond = []
    for axis, key, figure in zip(("e_x", "e_y"), ("max_ex_percent", "max_ey_percent"),
                                 paper or (), strict=False):
        value = metrics.get(key)
        margin = paper_tolerance(figure)
        if value is not None and math.isfinite(value) and value > figure + margin:
            beyond.append(f"{axis} {value:.1f} % > paper {figure:g} % + {margin:.1f}")
    if beyond:
        return Cell("beyond the paper: " + ", ".join(beyond), "warn")
    return Cell("ok", "ok")


def plan_table(results: DemoResults) -> Table | None:
    """The scaling plan: every signal's Q format and the evidence for it."""
    if results.plan is None:
        return None
    rows = [[f"`{s.get('name')}`", s.get("format", "\u2014"), fmt(s.get("peak"), ".4g"),
             fmt(s.get("headroom"), "g"), fmt(s.get("resolution"), ".3g"),
             s.get("source", "\u2014")] for s in results.plan]
    return Table(["signal", "format", "peak", "headroom", "resolution (LSB)", "source"], rows)


def saturation_table(results: DemoResults) -> Table:
    """Saturations counted by the Python integer model, each verified target and the HIL run."""
    rows = []
    if results.saturation is not None:
        sites = {k: v for k, v in results.saturation.get("sites", {}).items() if v}
        total = results.saturation.get("total", sum(sites.values()))
        rows.append(["fixed-point model (Python)", Cell(str(total), "ok" if not total else "bad"),
                     ", ".join(f"`{k}`: {v}" for k, v in sites.items()) or "none"])
    elif results.fixed is not None:
        rows.append(["fixed-point model (Python)", missing(NOT_RECORDED), "\u2014"])
    else:
        rows.append(["fixed-point model (Python)", missing(), "\u2014"])
    for entry in results.verify or []:
        if entry.get("saturations") is not None:
            total = entry["saturations"]
            rows.append([f"firmware {entry.get('target')} (verify)",
                         Cell(str(total), "ok" if not total else "bad"), "\u2014"])
    summary = results.hil_summary or {}
    hil = summary.get("saturations", (summary.get("firmware_status") or {}).get("saturations"))
    if hil is not None:
        if isinstance(hil, dict):
            total = sum(hil.values())
            detail = ", ".join(f"`{k}`: {v}" for k, v in hil.items() if v) or "none"
        else:
            total, detail = hil, "\u2014"
        rows.append(["firmware over HIL", Cell(str(total), "ok" if not total else "bad"),
                     detail])
    elif results.hil_ran:
        rows.append(["firmware over HIL", missing(NOT_RECORDED), "\u2014"])
    return Table(["where", "saturations", "sites that saturated"], rows)


def verify_table(results: DemoResults) -> Table:
    """Bit-exactness of the generated C against the Python model, per target."""
    rows, seen = [], set()
    for entry in results.verify or []:
        target = str(entry.get("target"))
        seen.add(target)
        if entry.get("skipped"):
            result = missing(f"skipped: {entry['skipped']}")
        elif entry.get("ok"):
            result = Cell("bit-exact", "ok")
        else:
            result = Cell("MISMATCH", "bad")
        steps = (f"{entry['compared']}/{entry['steps']}"
                 if entry.get("compared") is not None and entry.get("steps") is not None
                 else "\u2014")
        rows.append([target, result, steps, fmt(entry.get("saturations"), "g"),
                     entry.get("line") or "\u2014"])
    absent = NOT_RECORDED if results.verify is None else NOT_RUN
    for target in EXPECTED_TARGETS:
        if target not in seen:
            rows.append([target, missing(absent), "\u2014", "\u2014", "\u2014"])
    return Table(["target", "result", "steps compared", "saturations", "verify line"], rows,
                 "Every torque, state word and saturation counter after every step, against the "
                 "Python integer model on the same inputs.")


def _against(value: float, bound: float | None, unit: str) -> Cell | str:
    """A measured figure, red when above its stated bound."""
    text = fmt(value, ".1f" if unit == " %" else ",.0f", unit)
    if not bound:
        return text
    return Cell(text, "ok" if value <= bound else "bad")


def bus_table(results: DemoResults) -> Table:
    """Bus load at 1 Mbit/s: the protocol's worst case, and what the HIL run reported."""
    rows = []
    summary = results.hil_summary
    exchanges = (summary or {}).get("start_up_exchanges") or []
    load = None
    if results.n is not None:
        fracs = {s.get("name"): s.get("frac_bits") for s in results.plan or []}
        protocol = describe_protocol(results.n, results.m or 0,
                                     endpoint_frac=int(fracs.get("endpoint") or 28),
                                     torque_frac=int(fracs.get("torque") or 20))
        if exchanges:  # the firmware's state words: the DUMP frames of an exchange
            protocol = replace(protocol, state_words=int(exchanges[0]["state_words"]))
        load = protocol.bus_load()
        rows.append(["bound: the protocol's formula, worst-case stuffing (not a measurement)",
                     fmt(100 * load.worst, ".1f", " %"), load.describe()])
        if exchanges:
            rows.append(["bound: one start-up or end exchange, worst-case stuffing (no step "
                         "runs during it; not a control period)",
                         f"{load.exchange_bits:,} bits", load.describe_exchange()])
    measured = results.bus_measured
    if measured is not None:
        detail = (f"{measured.frames:,} frames of `hil/frames.log` in {measured.periods:,} "
                  f"control periods, each frame's bits with its real stuffing (mean "
                  f"{measured.mean_frame_bits:.1f} bits a frame); the exchanges apart")
        rows.append(["HIL run, measured from its frames: mean control period",
                     fmt(100 * measured.mean, ".1f", " %"), detail])
        rows.append(["HIL run, measured from its frames: busiest control period",
                     _against(100 * measured.max, load and 100 * load.worst, " %"), "\u2014"])
        if measured.exchanges:
            rows.append(["HIL run, measured from its frames: largest exchange",
                         _against(measured.exchange_max_bits, load and load.exchange_bits,
                                  " bits"),
                         f"{measured.exchanges} exchanges; the largest "
                         f"{measured.exchange_max_frames} frames"])
    if summary is None:
        if measured is None:
            rows.append(["HIL run", missing(NOT_RUN if not results.hil_ran else NOT_RECORDED),
                         "\u2014"])
        return Table(["source", "load", "detail"], rows)
    value = summary.get("bus_load")
    if isinstance(value, dict) and "worst_fraction" in value:          # hil/session.py's shape
        if measured is None:
            rows.append(["HIL run", missing("no frames.log to measure from"), "\u2014"])
    elif isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, int | float) and not isinstance(item, bool) and \
                    key in ("worst", "average", "mean", "max", "measured", "load", "peak"):
                rows.append([f"HIL run, {key}", fmt(100 * item, ".1f", " %"), "\u2014"])
            else:
                rows.append([f"HIL run, {key}", str(item), "\u2014"])
    elif value is not None:
        rows.append(["HIL run", fmt(100 * float(value), ".1f", " %"), "\u2014"])
    else:
        rows.append(["HIL run", missing(NOT_RECORDED), "\u2014"])
    return Table(["source", "load", "detail"], rows,
                 "Load in % of the 5 ms control period at 1 Mbit/s.")


def latency_values(summary: dict) -> tuple[dict, str] | None:
    """({min, median, p99, max}, unit) from ``latency`` (+ ``unit``) or ``latency_<unit>``."""
    for key, unit in (("latency", None), ("latency_ms", "ms"), ("latency_us", "us"),
                      ("latency_s", "s")):
        value = summary.get(key)
        if isinstance(value, dict) and value:
            return value, str(value.get("unit", unit or "ms"))
    return None


def hil_table(results: DemoResults) -> Table | None:
    """The HIL run's traffic: steps, frames, rejections, latency and any other figure."""
    summary = results.hil_summary
    if summary is None:
        return None
    rows = []
    shown = {"bus_load", "latency", "latency_ms", "latency_us", "latency_s", "rejected",
             "rejected_frames", "saturations"}
    for key, label in (("mode", "mode"), ("steps", "steps"), ("frames_sent", "frames sent"),
                       ("frames_received", "frames received"),
                       ("deadline_misses", "deadline misses"),
                       ("torque_identical_to_fixed_point", "torque identical to fixed point")):
        if key in summary:
            shown.add(key)
            value = summary[key]
            if isinstance(value, bool):
                rows.append([label, Cell("yes" if value else "no", "ok" if value else "bad")])
            elif isinstance(value, dict):                  # {"total": ..., per kind: ...}
                detail = ", ".join(f"{k} {v}" for k, v in value.items() if k != "total")
                rows.append([label, f"{fmt(value.get('total'), ',.0f')} ({detail})"])
            elif value is None:
                rows.append([label, missing(NOT_MEASURED)])
            else:
                rows.append([label, fmt(value, ",.0f") if isinstance(value, int) else
                             fmt(value)])
    rejected = summary.get("rejected", summary.get("rejected_frames"))
    if isinstance(rejected, dict) and all(isinstance(v, dict) for v in rejected.values()):
        for side, reasons in rejected.items():                # per receiver, by reason
            total = sum(v for v in reasons.values() if isinstance(v, int | float))
            detail = ", ".join(f"{k}: {v}" for k, v in reasons.items() if v) or "none"
            rows.append([f"rejected frames ({side.replace('_', ' ')})",
                         f"{fmt(total, ',.0f')} ({detail})"])
    elif isinstance(rejected, dict):
        total = sum(v for v in rejected.values() if isinstance(v, int | float))
        detail = ", ".join(f"{k}: {v}" for k, v in rejected.items() if v) or "none"
        rows.append(["rejected frames", f"{fmt(total, ',.0f')} ({detail})"])
    elif rejected is not None:
        rows.append(["rejected frames", fmt(rejected, ",.0f")])
    latency = latency_values(summary)
    if latency is None:
        rows.append(["latency", missing(NOT_MEASURED + " (real-time mode only)")])
    else:
        values, unit = latency
        rows.append(["latency min / median / p99 / max",
                     " / ".join(fmt(values.get(k), ".3g") for k in ("min", "median", "p99",
                                                                    "max")) + f" {unit}"])
    for key, value in summary.items():
        if key not in shown and isinstance(value, int | float) and not isinstance(value, bool):
            rows.append([key.replace("_", " "), fmt(value, "g")])
    return Table(["figure", "value"], rows)


def target_blocks(summary: dict | None) -> list:
    """The node the HIL run talked to (``summary["target"]``, ``["node"]``): for the
    Cortex-M4 board, its instructions per control step measured on the bus."""
    if summary is None:
        return []
    target, node = summary.get("target", "host"), summary.get("node", "start")
    if node == "external":
        matches = (summary.get("node_configuration") or {}).get("matches")
        return [Heading("Target: an external node", 3),
                Para(f"A node the tester did not start, on {summary.get('interface')} "
                     f"{summary.get('channel')}; configuration on its status pages: "
                     f"{'matches' if matches else 'not matched'}.")]
    board = summary.get("board")
    if target != "cortex-m4" or not board:
        return [Heading(f"Target: {target}", 3),
                Para("The host build of the generated C as a Linux process on the bus.")]
    per = board["instructions_per_step"]
    share = board["worst_share_of_period"]
    rows = [["instructions per control step min / median / max",
             f"{per['min']:,} / {per['median']:,.0f} / {per['max']:,} ({per['steps']:,} steps, "
             "measured on the bus)"],
            ["what is counted", per["what"]],
            [f"worst case at {board['clock_hz'] / 1e6:g} MHz",
             Cell(f"{100 * share:.2f} % of the {board['period_cycles']:,}-cycle period",
                  "ok" if share < 1 else "bad")],
            ["cycle model", board["cycle_model"]],
            ["instructions from reset to the main loop", f"{board['boot_instructions']:,}"],
            ["peripheral accesses outside the models",
             Cell("none", "ok") if not board["unmodelled_accesses"]
             else Cell(str(board["unmodelled_accesses"]), "bad")]]
    return [Heading("Target: cortex-m4 (firmware.elf on the emulated STM32F405)", 3),
            Table(["figure", "value"], rows)]


def _campaign_cell(value) -> str:
    if isinstance(value, dict):
        return ", ".join(f"{k}: {v}" for k, v in value.items()) or "none"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return fmt(value, ",.0f")
    return fmt(value, ".4g") if isinstance(value, float) else fmt(value)


def group_health(group: dict, radius: float) -> Cell:
    """A campaign group's health: runs whose arm diverged (red), whose end-point error left
    FAULT_RUN_BOUND_PERCENT of the radius, exceeded RECOVERY_BOUND_MM after a resume, or
    whose loop saturated (amber), else ok."""
    columns = group.get("columns", {})
    if columns.get("error"):
        return Cell(f"{columns['error']} run(s) raised an error", "bad")
    if columns.get("diverged"):
        return Cell(f"{columns['diverged']} of {columns.get('cases')} run(s): the arm left its "
                    f"bounds (diverged)", "bad")
    problems = []
    worst = ((group.get("metrics") or {}).get("max_endpoint_error_mm") or {}).get("max")
    bound_mm = (10 * FAULT_RUN_BOUND_PERCENT * radius) if math.isfinite(radius) else None
    if worst is not None and bound_mm is not None and worst > bound_mm:
        problems.append(f"end-point error {worst:.0f} mm > {bound_mm:.0f} mm")
    recovery = columns.get("recovery_error_mm")
    if isinstance(recovery, int | float) and recovery > RECOVERY_BOUND_MM:
        problems.append(f"end-point error after a resume {recovery:.1f} mm > "
                        f"{RECOVERY_BOUND_MM:g} mm")
    if columns.get("saturations"):
        problems.append(f"{columns['saturations']:,} saturations")
    if problems:
        return Cell("; ".join(problems), "warn")
    return Cell("ok", "ok")


def campaign_health(summary: dict, radius: float) -> dict[str, Cell]:
    """``group_health`` of every group of a campaign summary."""
    return {name: group_health(group, radius) for name, group in summary["groups"].items()}


def campaign_blocks(summary: dict, radius: float = float("nan")) -> list:
    """One campaign: what ran where, a table per kind (every column, the must-be checks
    coloured, each run's health) and, for a fault campaign, each fault and its expected
    behaviour."""
    last = summary.get("last_run") or {}
    failed = [c for c in summary.get("checks", []) if not c.get("ok")]
    where = f", bus: {summary['bus']}" if summary.get("bus") else ""
    seconds = (f", last run {fmt(last.get('run_seconds'), '.0f')} s on "
               f"{last.get('executor')}" if last.get("run_seconds") is not None else "")
    health = campaign_health(summary, radius)
    unhealthy = [name for name, cell in health.items() if cell.tone != "ok"]
    verdict = ("every expected-behaviour check holds" if summary.get("passed") else
               f"FAILED: {len(failed)} check(s) do not hold" if failed else
               "FAILED: a case raised an error")
    if unhealthy:
        verdict += (f"; but {len(unhealthy)} of {len(health)} groups are not healthy "
                    f"(column `health`)")
    blocks: list = [Heading(f"Campaign {summary.get('campaign')}", 3), Para(
        f"`{summary.get('source')}`: {summary.get('finished')} of {summary.get('cases')} cases "
        f"finished, seed {summary.get('seed')}, arm {summary.get('arm')}{where}{seconds}; "
        f"{verdict}.")]
    checks = {(c["group"], c["column"]): c.get("ok") for c in summary.get("checks", [])}
    by_kind: dict[str, list[tuple[str, dict]]] = {}
    for name, group in summary["groups"].items():
        by_kind.setdefault(group.get("kind", "?"), []).append((name, group))
    for kind, groups in by_kind.items():
        keys = list(CAMPAIGN_BASE)
        headers = {}
        for _, group in groups:
            headers.update(group.get("headers") or {})
            keys += [k for k in group.get("columns", {}) if k not in keys
                     and k not in ("saturations", "saturated_cases")]
        rows = []
        for name, group in groups:
            row: list = [f"`{name}`"]
            for key in keys:
                text = _campaign_cell(group.get("columns", {}).get(key))
                ok = checks.get((name, key))
                row.append(text if ok is None else Cell(text, "ok" if ok else "bad"))
            row.append(health[name])
            rows.append(row)
        about = [(name, group["about"]) for name, group in groups if group.get("about")]
        note = (" `diverged`: the arm left its bounds during the run, which goes on to the "
                "end with the firmware still under test; `held`: steps the plant held its "
                "torque over (not answered in time); `safe`, `recov`: safe-state entries and "
                "recoveries." if about else "")
        blocks.append(Table(["run", *[headers.get(k, k.replace("_", " ")) for k in keys],
                             "health"], rows,
                            f"Kind `{kind}`; coloured cells are must-be checks (green: holds); "
                            f"`health`: red when a run diverged, amber when its end-point "
                            f"error exceeded {FAULT_RUN_BOUND_PERCENT:g} % of the radius (or "
                            f"{RECOVERY_BOUND_MM:g} mm after a resume from SAFE_STATE or a "
                            f"restart) or its loop saturated.{note}"))
        if about:
            blocks.append(Table(["fault", "injected", "allowed outcomes",
                                 "expected firmware behaviour"],
                                [[f"`{name}`", a.get("fault", "\u2014"),
                                  a.get("outcomes", "\u2014"), a.get("expected", "\u2014")]
                                 for name, a in about]))
    return blocks


def _instruction_figure(value) -> tuple[float | None, float | None]:
    if isinstance(value, dict):
        return value.get("average"), value.get("maximum")
    if isinstance(value, list | tuple):
        return (value[0] if value else None), (value[1] if len(value) > 1 else None)
    return value, None


def instructions_table(results: DemoResults) -> Table:
    """Instructions per control step beside the paper's Table 1 counts and Table 2 times."""
    sizes = {(int(s["n"]), int(s["m"])): s for s in results.bench or []
             if "n" in s and "m" in s}
    targets = list(dict.fromkeys(t for s in sizes.values() for t in s.get("instructions", {})))
    targets.sort(key=lambda t: (EXPECTED_TARGETS.index(t) if t in EXPECTED_TARGETS
                                else len(EXPECTED_TARGETS), t))
    headers = ["(n, m)", "Table 1 add / mul", "our ops add / mul", "80386 ms (int)",
               "80386-87 ms (float)", "80386 cycles/step at 30 MHz"]
    headers += [f"{t} instr/step" for t in targets] or ["instructions/step"]
    absent = NOT_MEASURED
    rows = []
    for size in dict.fromkeys((*TABLE2_TIMES_MS, *sizes)):
        n, m = size
        paper = table1(n, m)["total"]
        times = TABLE2_TIMES_MS.get(size, (None, None))
        entry = sizes.get(size)
        total = (entry or {}).get("operations", {}).get("total")
        row = [f"({n}, {m})", f"{paper[0]:,.0f} / {paper[1]:,.0f}",
               f"{total[0]:,.0f} / {total[1]:,.0f}" if total else missing(absent),
               fmt(times[0], ".2f"), fmt(times[1], ".2f"),
               fmt(None if times[0] is None else times[0] * 1e-3 * PAPER_CLOCK_HZ, ",.0f")]
        if not targets:
            row.append(missing(absent))
        for target in targets:
            value = (entry or {}).get("instructions", {}).get(target)
            average, maximum = _instruction_figure(value)
            if average is None:
                row.append(missing(absent))
            else:
                text = f"{float(average):,.0f}"
                if maximum is not None:
                    text += f" (max {float(maximum):,.0f})"
                row.append(text)
        rows.append(row)
    return Table(headers, rows,
                 "Table 1: the paper's operation counts (total with erratum 8); Table 2: its "
                 "time per step on a 30 MHz 80386 (integer) and 80386-87 (float); cycles = "
                 "time x 30 MHz. (2, 1) is the paper arm's closed loop, the other sizes are "
                 "synthetic controllers (codegen/synthetic.py).")


# ---------------------------------------------------------------------------------------------
# Figures (each function writes the one PNG it is given and returns its path)


def _columns(run: dict, key: str) -> np.ndarray:
    values = np.asarray(run[key], dtype=float)
    return values.reshape(len(values), -1)


def _finish(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def plot_tracking(runs: dict[str, dict], radius: float, path: Path) -> Path:
    """One row per run: e_x, e_y (mm, right axis % of radius) and the fictitious joints (mrad)."""
    fig = Figure(figsize=(11.0, 2.1 * len(runs) + 0.5))
    axes = fig.subplots(len(runs), 2, sharex=True, squeeze=False)
    for (name, run), (ax_e, ax_d) in zip(runs.items(), axes, strict=True):
        t = np.asarray(run["t"], dtype=float)
        error = 1000.0 * (_columns(run, "pd") - _columns(run, "p"))[:, :2]
        ax_e.plot(t, error[:, 0], "C0-", lw=1.0, label="$e_x$")
        ax_e.plot(t, error[:, 1], "C3-", lw=1.0, label="$e_y$")
        ax_e.set_ylabel(f"{name}\nerror (mm)", fontsize=9)
        if math.isfinite(radius) and radius > 0:
            percent = ax_e.secondary_yaxis(
                "right", functions=(lambda mm: 0.1 * mm / radius, lambda pct: 10.0 * pct * radius))
            percent.set_ylabel("% of radius", fontsize=8)
        eps = 1000.0 * _columns(run, "eps")
        for j in range(eps.shape[1]):
            ax_d.plot(t, eps[:, j], f"C{2 + j}-", lw=1.0, label=f"$\\varepsilon_{j + 1}$")
        ax_d.set_ylabel("fictitious joint (mrad)", fontsize=9)
        for ax in (ax_e, ax_d):
            ax.axvline(4.0, color="0.8", lw=0.8, zorder=0)
            ax.grid(True, lw=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[0, 0].set_title("end-point tracking error $p_d - p$", fontsize=10)
    axes[0, 1].set_title("fictitious-joint angle", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    return _finish(fig, path)


def plot_torques(runs: dict[str, dict], path: Path) -> Path:
    """One panel per run, every joint torque (N m) held over its control period."""
    fig = Figure(figsize=(11.0, 1.8 * len(runs) + 0.5))
    axes = fig.subplots(len(runs), 1, sharex=True, squeeze=False)
    for (name, run), ax in zip(runs.items(), axes[:, 0], strict=True):
        t, tau = np.asarray(run["t"], dtype=float), _columns(run, "tau")
        for j in range(tau.shape[1]):
            ax.step(t, tau[:, j], where="post", lw=0.9, color=f"C{j}",
                    label=f"$\\tau_{j + 1}$")
        ax.set_ylabel(f"{name}\n(N m)", fontsize=9)
        ax.axvline(4.0, color="0.8", lw=0.8, zorder=0)
        ax.grid(True, lw=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=4)
    axes[0, 0].set_title("joint torques", fontsize=10)
    axes[-1, 0].set_xlabel("t (s)")
    return _finish(fig, path)


def estimate_of(run: dict) -> np.ndarray:
    """A run's estimate over time as steps x rows x cols: the paper's law's Theta (n x n+m+1),
    or the shipped law's applied estimate theta_applied as one row (float runs record it as
    ``theta_applied``, the integer program as ``theta``)."""
    theta = np.asarray(run.get("theta_applied", run["theta"]), dtype=float)
    return theta[:, None, :] if theta.ndim == 2 else theta


def plot_theta(runs: dict[str, dict], path: Path) -> Path:
    """The estimate over time, one panel per element, every run that has one (of one law)."""
    with_theta = {name: estimate_of(run) for name, run in runs.items() if "theta" in run}
    first = next(iter(with_theta.values()))
    rows, cols = first.shape[1], first.shape[2]
    fig = Figure(figsize=(2.75 * cols, 1.9 * rows + 0.6))
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    styles = ["k-", "C3--", "C0:"]
    for k, (name, theta) in enumerate(with_theta.items()):
        t = np.asarray(runs[name]["t"], dtype=float)[:len(theta)]
        for i in range(rows):
            for j in range(cols):
                axes[i, j].plot(t, theta[:, i, j], styles[k % len(styles)], lw=1.0, label=name)
    for i in range(rows):
        for j in range(cols):
            ax = axes[i, j]
            ax.set_title(f"$\\Theta_{{{i + 1},{j + 1}}}$", fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(True, lw=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)", fontsize=8)
    axes[0, 0].legend(loc="best", fontsize=7)
    return _finish(fig, path)


@dataclass(frozen=True)
class FigureFile:
    """A written PNG (relative to the demo folder) and what it shows."""

    path: str
    title: str
    caption: str


def make_figures(results: DemoResults, outdir: Path) -> list[FigureFile]:
    """Write the report's figures into ``outdir`` (inside the demo folder); list them."""
    outdir.mkdir(parents=True, exist_ok=True)
    rel = outdir.relative_to(results.folder) if outdir.is_relative_to(results.folder) else outdir
    figures = []

    def add(name: str, title: str, caption: str) -> None:
        figures.append(FigureFile(f"{rel.as_posix()}/{name}", title, caption))

    runs = dict(results.runs)
    if results.fixed is not None:
        runs["adaptive, fixed point"] = results.fixed
    if results.hil is not None:
        runs["adaptive, HIL"] = results.hil
    if not runs:
        return figures
    plots.plot_paths(runs, outdir / "paths.png")
    add("paths.png", "End-point path", "The desired circle (dashed) and every run's end-point.")
    plot_tracking(runs, results.radius, outdir / "tracking.png")
    add("tracking.png", "Tracking error and fictitious-joint angle",
        "Left: e_x, e_y in mm (right axis: % of the radius); right: the fictitious-joint angle "
        "(mrad). The grey line marks the end of the path at 4 s.")
    plot_torques(runs, outdir / "torques.png")
    add("torques.png", "Joint torques", "Each joint's torque command, held over its period.")
    float_adaptive = results.runs.get("adaptive")
    if float_adaptive is not None and results.fixed is not None:
        plots.plot_compare(float_adaptive, results.fixed, ("float", "fixed point"),
                           outdir / "fixed-minus-float.png")
        dev = endpoint_deviation_mm(float_adaptive["p"], results.fixed["p"])[0]
        add("fixed-minus-float.png", "Fixed point minus float",
            f"The adaptive loop in float and in 32-bit integers, overlaid (left) and their "
            f"difference (right); max end-point deviation {fmt(dev, '.3g')} mm.")
    if results.fixed is not None and results.hil is not None:
        plots.plot_compare(results.fixed, results.hil, ("fixed point", "HIL"),
                           outdir / "hil-minus-fixed.png")
        add("hil-minus-fixed.png", "HIL minus fixed point",
            "The firmware over CAN against the in-process integer program.")
    with_theta = {k: v for k, v in runs.items()
                  if "theta" in v and k not in ("adaptive, HIL", PAPER_LAW_CASE)}
    with_theta = {("float" if k == "adaptive" else k): v for k, v in with_theta.items()}
    shapes = {estimate_of(v).shape[1:] for v in with_theta.values()}
    if with_theta and len(shapes) == 1:
        plot_theta(with_theta, outdir / "rlse.png")
        caption = ("The RLSE estimate over time (4.6): columns 1 to n + m estimate E, the last "
                   "the bias term." if results.adaptation in (None, "paper") else
                   "The shipped law's applied estimate theta_applied over time: payload (kg), "
                   "stiffness scale and damping change per fictitious joint, bias torque per "
                   "joint (N m), in that order.")
        if float_adaptive is not None and results.fixed is not None and \
                "theta" in float_adaptive and "theta" in results.fixed:
            a, b = estimate_of(float_adaptive), estimate_of(results.fixed)
            k = min(len(a), len(b))
            caption += (f" Largest |fixed - float| over all elements: "
                        f"{fmt(float(np.max(np.abs(b[:k] - a[:k]))), '.3g')}.")
        add("rlse.png", "RLSE estimates" if results.adaptation in (None, "paper")
            else "Estimates", caption)
    return figures


# ---------------------------------------------------------------------------------------------
# The document: blocks rendered to HTML and Markdown


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2

    @property
    def anchor(self) -> str:
        return slug(self.text)


@dataclass(frozen=True)
class Para:
    text: str


@dataclass(frozen=True)
class Image:
    path: str            # relative to the demo folder
    caption: str
    alt: str = ""


Block = Heading | Para | Table | Image


def slug(text: str) -> str:
    """GitHub's heading anchor: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", text.lower()).strip().replace(" ", "-")


VERDICT = "Verdict"
SECTIONS = ("Paper metrics", "Plots", "Scaling plan", "Saturations", "Bit-exactness per target",
            "Bus load and latency", "Instructions per step", "Fault injection and campaigns")


#: a status's colour in the verdict
STATUS_TONES = {"passed": "ok", "failed": "bad", "skipped": "warn"}


def health_findings(results: DemoResults) -> list[tuple[str, Cell, str]]:
    """Every health problem the sections show: (what, status cell, section anchor)."""
    found = []
    cases = (results.summary or {}).get("cases", {})
    for case, run in results.runs.items():
        if run is None:
            continue
        cell = case_health(case, cases.get(case, {}), run_metrics(run, results.radius))
        if cell.tone != "ok":
            label = case_label(case, cases.get(case, {}))
            found.append((f"float case `{label}`", cell, slug(SECTIONS[0])))
    for row in saturation_table(results).rows:
        cell = row[1]
        if isinstance(cell, Cell) and cell.tone == "bad":
            found.append((f"saturations: {row[0]}", Cell(f"{cell.text} saturations", "bad"),
                          slug(SECTIONS[3])))
    for entry in results.verify or []:
        if not entry.get("skipped") and not entry.get("ok"):
            found.append((f"firmware `{entry.get('target')}`",
                          Cell(entry.get("line") or "not bit-exact", "bad"), slug(SECTIONS[4])))
    for row in bus_table(results).rows:  # a measured load above its stated bound
        cell = row[1]
        if isinstance(cell, Cell) and cell.tone == "bad":
            found.append((f"bus load: {row[0]}", Cell(f"{cell.text}, above its bound", "bad"),
                          slug(SECTIONS[5])))
    identical = (results.hil_summary or {}).get("torque_identical_to_fixed_point")
    if identical is False:
        found.append(("HIL torque against the fixed-point loop", Cell("not identical", "bad"),
                      slug(SECTIONS[5])))
    for summary in results.campaigns:
        if not summary.get("passed"):
            found.append((f"campaign `{summary.get('campaign')}`",
                          Cell("expected-behaviour checks fail", "bad"), slug(SECTIONS[7])))
        for name, cell in campaign_health(summary, results.radius).items():
            if cell.tone != "ok":
                found.append((f"campaign `{summary.get('campaign')}`: `{name}`", cell,
                              slug(SECTIONS[7])))
    return found


@dataclass(frozen=True)
class Verdict:
    """The demo's verdict: ``headline`` (FAILED, UNHEALTHY, NOT ALL HEALTHY or HEALTHY), the
    stage counts, and every health problem as (what, status cell, section anchor)."""

    headline: str
    counts: dict[str, int]
    findings: tuple[tuple[str, Cell, str], ...]
    has_stages: bool

    @property
    def red(self) -> list[tuple[str, Cell, str]]:
        """Unhealthy: diverged, saturated, not bit-exact, a failing check (or a failed stage)."""
        return [f for f in self.findings if f[1].tone == "bad"]

    @property
    def amber(self) -> list[tuple[str, Cell, str]]:
        """Warnings: beyond the paper's figure, a fault run beyond its bounds or saturated."""
        return [f for f in self.findings if f[1].tone == "warn"]

    @property
    def text(self) -> str:
        if not self.has_stages:
            stages = "no `stages.json` (not a demo folder): the health of what is here"
        else:
            stages = (f"{self.counts['passed']} stages passed, {self.counts['failed']} failed, "
                      f"{self.counts['skipped']} skipped")
        bad = self.counts["failed"] + len(self.red)
        return (f"**{self.headline}**: {stages}; {len(self.findings)} health problem(s) "
                f"({bad} red, {len(self.amber)} amber) in the sections below.")


def demo_verdict(results: DemoResults) -> Verdict:
    """What the report's verdict says, as data (the demo's exit status follows it)."""
    counts = {"passed": 0, "failed": 0, "skipped": 0}
    for stage in results.stages or []:
        status = str(stage.get("status"))
        counts[status] = counts.get(status, 0) + 1
    findings = tuple(health_findings(results))
    if counts["failed"]:
        headline = "FAILED"
    elif any(cell.tone == "bad" for _, cell, _ in findings):
        headline = "UNHEALTHY"
    elif counts["skipped"] or any(cell.tone == "warn" for _, cell, _ in findings):
        headline = "NOT ALL HEALTHY"
    else:
        headline = "HEALTHY"
    return Verdict(headline, counts, findings, results.stages is not None)


def verdict_blocks(results: DemoResults) -> list[Block]:
    """The report's first section: every stage (passed, failed, skipped) and every health
    problem of the sections below, each linked to its section."""
    anchors = {slug(s) for s in SECTIONS}
    rows: list[list] = []
    for stage in results.stages or []:
        status = str(stage.get("status"))
        section = stage.get("section") if stage.get("section") in anchors else slug(VERDICT)
        rows.append([f"stage: {stage.get('name')}", Cell(status, STATUS_TONES.get(status, "bad")),
                     str(stage.get("detail") or "\u2014"), f"[section](#{section})"])
    verdict = demo_verdict(results)
    for what, cell, section in verdict.findings:
        rows.append([what, Cell("unhealthy" if cell.tone == "bad" else "warning", cell.tone),
                     cell.text, f"[section](#{section})"])
    return [Heading(VERDICT), Para(verdict.text),
            Table(["what", "status", "detail", "where"], rows,
                  "A stage is skipped when a system tool is missing (the detail names it and "
                  "its package; `tools/install-system-packages` installs them); red: failed, "
                  "diverged, saturated or not bit-exact; amber: skipped, beyond the paper's "
                  "figure, or a fault run beyond its bounds. `flexarm demo` exits 1 when a "
                  "stage failed or was skipped or a line is red, and prints each red and amber "
                  "line last.")]


def build_document(results: DemoResults, figures: list[FigureFile]) -> list[Block]:
    """The report's content, in order, for both renderings."""
    arm = results.arm or "unknown arm"
    ran = [name for name, there in (("float", bool(results.runs)),
                                    ("fixed point", results.fixed is not None),
                                    ("firmware verification", results.verify is not None),
                                    ("HIL", results.hil_ran),
                                    ("instruction benchmark", results.bench is not None),
                                    ("campaigns", bool(results.campaigns)))
           if there]
    blocks: list[Block] = [
        Heading(f"flexarm demo report: {arm}", 1),
        Para(f"Demo folder `{results.folder}`; path radius {fmt(results.radius, 'g')} m; "
             f"adaptive law: the {results.law}. Parts present: {', '.join(ran) or 'none'}."),
        *verdict_blocks(results),
        Para("Contents: " + " \u00b7 ".join(f"[{s}](#{slug(s)})" for s in (VERDICT, *SECTIONS))),
        Heading(SECTIONS[0]),
        Para(f"The adaptive controller, the {results.law}, as float, as the 32-bit integer "
             f"program, and as the generated firmware over CAN (HIL), beside the paper's "
             f"figures (Section 5)"
             + (", and the paper's own law (4.1)-(4.8) in float beside it."
                if PAPER_LAW_CASE in results.runs else ".")),
        adaptive_table(results),
        cases_table(results),
        Heading(SECTIONS[1]),
    ]
    if not figures:
        blocks.append(Para(f"No runs to plot ({NOT_RUN})."))
    for figure in figures:
        blocks += [Heading(figure.title, 3), Image(figure.path, figure.caption, figure.title)]
    blocks.append(Heading(SECTIONS[2]))
    plan = plan_table(results)
    if plan is None:
        blocks.append(Para(f"Scaling plan: {NOT_RECORDED} (no `plan.json`)."))
    else:
        blocks += [Para(f"{len(results.plan)} signals; a signal whose peak times headroom is "
                        "below 2^k is Qk.(31-k); `constant` entries are exact magnitudes."),
                   plan]
    blocks += [Heading(SECTIONS[3]), saturation_table(results),
               Heading(SECTIONS[4])]
    if results.verify is None:
        blocks.append(Para(f"Bit-exactness: {NOT_RECORDED} (no `verify.json`)."))
    blocks += [verify_table(results), Heading(SECTIONS[5]), bus_table(results)]
    hil = hil_table(results)
    if hil is None:
        blocks.append(Para(f"HIL: {NOT_RUN if not results.hil_ran else NOT_RECORDED}; latency "
                           f"{NOT_MEASURED}."))
    else:
        blocks.append(hil)
    blocks += target_blocks(results.hil_summary)
    blocks += [Heading(SECTIONS[6])]
    if results.bench is None:
        blocks.append(Para(f"Instructions per step: {NOT_MEASURED} (no `bench.json`)."))
    blocks.append(instructions_table(results))
    blocks.append(Heading(SECTIONS[7]))
    if not results.campaigns:
        blocks.append(Para(f"Campaigns: {NOT_RUN} (no `{CAMPAIGN_DIR}/*/summary.json`)."))
    for summary in results.campaigns:
        blocks += campaign_blocks(summary, results.radius)
    return blocks


CSS = """
body { font-family: "DejaVu Sans", "Liberation Sans", Arial, sans-serif; color: #1d232a;
       max-width: 1120px; margin: 0 auto; padding: 16px 24px 48px; line-height: 1.45;
       background: #fff; }
h1 { font-size: 1.6em; border-bottom: 3px solid #2b5d8a; padding-bottom: 6px; }
h2 { font-size: 1.3em; margin-top: 2em; border-bottom: 1px solid #c8d3dd; padding-bottom: 3px;
     color: #2b5d8a; }
h3 { font-size: 1.05em; margin: 1.4em 0 0.4em; }
table { border-collapse: collapse; margin: 0.6em 0 0.3em; font-size: 0.88em; }
th, td { border: 1px solid #c8d3dd; padding: 3px 9px; text-align: left; vertical-align: top; }
th { background: #e8eef4; }
tr:nth-child(even) td { background: #f6f8fa; }
td.ok { color: #1a6b2f; font-weight: bold; }
td.bad { color: #a3161b; font-weight: bold; }
td.warn { color: #8a5300; background: #fff4d6; font-weight: bold; }
td.missing { color: #777; font-style: italic; }
td.ok, td.bad, td.missing { white-space: nowrap; }
p.caption, figcaption { color: #4a545e; font-size: 0.88em; margin: 0.2em 0 1em; }
figure { margin: 0 0 1.2em; }
figure img { max-width: 100%; height: auto; border: 1px solid #e1e6eb; }
code { font-family: "DejaVu Sans Mono", monospace; font-size: 0.92em; background: #f1f3f5;
       padding: 0 3px; }
a { color: #2b5d8a; }
"""


def _inline_html(text: str) -> str:
    """Escaped text with `code` spans and [label](#anchor) links."""
    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    out = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"\[([^\]]+)\]\((#[\w\-]+)\)", r'<a href="\2">\1</a>', out)


def _cell(value: Cell | str) -> Cell:
    return value if isinstance(value, Cell) else Cell(str(value))


def data_uri(png: Path) -> str:
    """A PNG file as a ``data:image/png;base64`` URI."""
    return "data:image/png;base64," + base64.b64encode(png.read_bytes()).decode("ascii")


def render_html(blocks: list[Block], folder: Path) -> str:
    """One self-contained page: CSS inline, images as data URIs (read from ``folder``)."""
    title = next((b.text for b in blocks if isinstance(b, Heading)), "flexarm report")
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; '
             'img-src data:; style-src \'unsafe-inline\'">',
             f"<title>{html.escape(title)}</title>", f"<style>{CSS}</style>", "</head>",
             "<body>"]
    for block in blocks:
        if isinstance(block, Heading):
            parts.append(f'<h{block.level} id="{block.anchor}">{html.escape(block.text)}'
                         f"</h{block.level}>")
        elif isinstance(block, Para):
            parts.append(f"<p>{_inline_html(block.text)}</p>")
        elif isinstance(block, Image):
            parts.append(f'<figure><img src="{data_uri(folder / block.path)}" '
                         f'alt="{html.escape(block.alt or block.caption)}">'
                         f"<figcaption>{_inline_html(block.caption)}</figcaption></figure>")
        elif isinstance(block, Table):
            head = "".join(f"<th>{_inline_html(h)}</th>" for h in block.headers)
            rows = []
            for row in block.rows:
                cells = []
                for value in map(_cell, row):
                    tone = f' class="{value.tone}"' if value.tone else ""
                    cells.append(f"<td{tone}>{_inline_html(value.text)}</td>")
                rows.append(f"<tr>{''.join(cells)}</tr>")
            parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}"
                         "</tbody></table>")
            if block.caption:
                parts.append(f'<p class="caption">{_inline_html(block.caption)}</p>')
    parts += ["</body>", "</html>"]
    return "\n".join(parts) + "\n"


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_markdown(blocks: list[Block]) -> str:
    """The same content as Markdown; images by their path relative to the demo folder."""
    lines: list[str] = []
    for block in blocks:
        if isinstance(block, Heading):
            lines += [f"{'#' * block.level} {block.text}", ""]
        elif isinstance(block, Para):
            lines += [block.text, ""]
        elif isinstance(block, Image):
            lines += [f"![{block.alt or block.caption}]({block.path})", "",
                      f"*{block.caption}*", ""]
        elif isinstance(block, Table):
            lines.append("| " + " | ".join(_md_cell(h) for h in block.headers) + " |")
            lines.append("|" + "---|" * len(block.headers))
            for row in block.rows:
                lines.append("| " + " | ".join(_md_cell(_cell(v).text) for v in row) + " |")
            lines.append("")
            if block.caption:
                lines += [f"*{block.caption}*", ""]
    return "\n".join(lines).rstrip() + "\n"


# ---------------------------------------------------------------------------------------------
# The edge


def write_report(folder: str | Path) -> tuple[Path, Path]:
    """Write ``folder/report.html``, ``folder/report.md`` and ``folder/report/*.png``."""
    folder = Path(folder)
    results = load_results(folder)
    figures = make_figures(results, folder / FIGURE_DIR)
    blocks = build_document(results, figures)
    html_path, md_path = folder / HTML_NAME, folder / MD_NAME
    html_path.write_text(render_html(blocks, folder))
    md_path.write_text(render_markdown(blocks))
    return html_path, md_path
