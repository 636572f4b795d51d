"""The campaign's summary: counts and metric distributions per group (kind and variant, e.g.
``float/adaptive``) and the kinds' ``must_be`` checks (``summarize``), ``DIR/summary.json``
(``write_summary``), the printed table (``format_summary``) and ``DIR/summary.png``
(``plot_summary``)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..values import finite_or_none, jsonable
from .columns import BASE_COLUMNS, count_by
from .executor import RunReport, code_fingerprint
from .kinds import KINDS, Column
from .spec import ENDPOINT_METRIC, Campaign
from .store import PLOT_FILE, RESULTS_FILE, STATUSES, SUMMARY_FILE, ResultStore

#: at most this many diverged and failed cases are listed per kind in summary.json
LIST_LIMIT = 100


def distribution(values: Iterable) -> dict | None:
    """count, min, median, p95 and max of the finite values (None when there are none)."""
    numbers = np.array([v for v in values if isinstance(v, int | float) and math.isfinite(v)],
                       dtype=float)
    if not numbers.size:
        return None
    return {"count": int(numbers.size), "min": float(numbers.min()),
            "median": float(np.median(numbers)), "p95": float(np.percentile(numbers, 95)),
            "max": float(numbers.max())}


def group_name(kind: str, variant: dict) -> str:
    """How the summary groups cases: the kind, and its variant if any (``float/adaptive``)."""
    return f"{kind}/{'-'.join(str(v) for v in variant.values())}" if variant else kind


def _groups(campaign: Campaign, records: dict[str, dict]) -> dict[str, dict]:
    """group -> kind, planned case count and finished records, in the campaign's order."""
    groups: dict[str, dict] = {}
    for case in campaign.cases():
        entry = groups.setdefault(group_name(case.kind, case.variant), {
            "kind": case.kind, "variant": case.variant, "planned": 0, "rows": []})
        entry["planned"] += 1
        if case.id in records:
            entry["rows"].append(records[case.id])
    return groups


def _metric_value(record: dict, key: str):
    return record.get(key) if key == ENDPOINT_METRIC else (record.get("metrics") or {}).get(key)


def summarize(campaign: Campaign, records: dict[str, dict], report: RunReport | None = None
              ) -> dict:
    """The campaign's summary from its results (records of other campaigns are ignored).

    Per group (kind and variant): the columns (base, then the kind's own), the distribution of
    each metric over the ``ok`` cases and of the saturations per case, the diverged and failed
    cases; ``checks``: every ``must_be`` column, and no saturated case in a kind that
    ``must_not_saturate``; ``passed``: no error and every check holds.
    """
    grouped = _groups(campaign, records)
    ids = {r["id"] for g in grouped.values() for r in g["rows"]}
    cases = sum(g["planned"] for g in grouped.values())
    groups: dict[str, dict] = {}
    checks = []
    for name, g in grouped.items():
        kind, rows = KINDS[g["kind"]], g["rows"]
        ok = [r for r in rows if r.get("status") == "ok"]
        columns = {col.key: col.compute(rows) for col in (*BASE_COLUMNS, *kind.columns)}
        if kind.must_not_saturate and columns["saturated_cases"] is not None:
            checks.append({"group": name, "column": "saturated_cases",
                           "value": columns["saturated_cases"], "must_be": 0,
                           "ok": columns["saturated_cases"] == 0})
        for col in kind.columns:
            if col.must_be is not None:
                checks.append({"group": name, "column": col.key, "value": columns[col.key],
                               "must_be": col.must_be,
                               "ok": columns[col.key] in (col.must_be, None)})
        code = code_fingerprint(kind.run)
        groups[name] = {
            "kind": g["kind"], "variant": g["variant"], "planned": g["planned"],
            "pending": g["planned"] - len(rows), "columns": columns,
            "headers": {col.key: col.header for col in (*BASE_COLUMNS, *kind.columns)},
            "about": kind.describe(rows) if kind.describe is not None and rows else None,
            "code": code,
            "results_from_other_code": sum(r.get("code") != code for r in rows),
            "metrics": {key: distribution(_metric_value(r, key) for r in ok)
                        for key in (*campaign.metrics, ENDPOINT_METRIC)},
            "saturations_per_case": distribution(r.get("saturations") for r in rows
                                                 if r.get("status") != "error"),
            "saturation_sites": count_by("saturation_sites")(rows),
            "divergences": [{"id": r["id"], **(r.get("divergence") or {})}
                            for r in rows if r.get("status") == "diverged"][:LIST_LIMIT],
            "errors": [{"id": r["id"], "type": r["error"].get("type"),
                        "message": r["error"].get("message")}
                       for r in rows if r.get("status") == "error"][:LIST_LIMIT],
        }
    errors = sum(g["columns"]["error"] for g in groups.values())
    summary = {
        "campaign": campaign.name, "source": campaign.source, "seed": campaign.seed,
        "samples": campaign.samples, "arm": campaign.arm.name,
        "sweep": {k: v.as_json() for k, v in campaign.sweep.items()},
        "metrics_over": "ok cases", "cases": cases, "finished": len(ids),
        "pending": cases - len(ids),
        "stale_results": sum(1 for i in records if i not in ids),
        "results_from_other_code": sum(g["results_from_other_code"] for g in groups.values()),
        "groups": groups, "checks": checks,
        "passed": errors == 0 and all(c["ok"] for c in checks),
    }
    if report is not None:
        summary["last_run"] = {
            "executor": report.executor, "submitted": report.submitted,
            "finished": report.finished, "interrupted": report.interrupted,
            "pool_restarts": report.pool_restarts,
            "start_seconds": round(report.start_seconds, 3),
            "prepare_seconds": round(report.prepare_seconds, 3),
            "run_seconds": round(report.run_seconds, 3),
            "cases_per_second": finite_or_none(round(report.cases_per_second, 4))}
    return summary


_METRIC_LABELS = {"max_ex_percent": "max|e_x| %", "max_ey_percent": "max|e_y| %",
                  "oscillation_4_6_mrad": "osc 4-6 s mrad",
                  "oscillation_5_6_mrad": "osc 5-6 s mrad",
                  ENDPOINT_METRIC: "max|p_d - p| mm"}


def format_summary(summary: dict) -> str:
    """The printed table: one row per group (every column), then the metric distributions."""
    groups = summary["groups"]
    columns: list[Column] = list(BASE_COLUMNS)
    for entry in groups.values():
        columns += [c for c in KINDS[entry["kind"]].columns
                    if c.key not in {x.key for x in columns}]
    width = max([16, *map(len, groups)])
    lines = [f"campaign {summary['campaign']}: {summary['finished']} of {summary['cases']} "
             f"cases finished, seed {summary['seed']}, arm {summary['arm']}",
             f"{'run':{width}s} " + " ".join(f"{c.header:>{c.width}s}" for c in columns)]
    for name, entry in groups.items():
        lines.append(f"{name:{width}s} " + " ".join(
            f"{_cell(entry['columns'].get(col.key)):>{col.width}s}" for col in columns))
    rows = []
    for name, entry in groups.items():
        dists = [(_METRIC_LABELS.get(key, key), dist) for key, dist in entry["metrics"].items()]
        dists.append(("saturations/case*", entry["saturations_per_case"]))
        rows += [f"{name:{width}s} {label:18s} " + " ".join(
                     f"{dist[s]:9.4g}" for s in ("min", "median", "p95", "max"))
                 for label, dist in dists if dist is not None]
    if rows:
        lines += ["", f"{'run':{width}s} {'metric (ok cases)':18s} {'min':>9s} {'median':>9s} "
                      f"{'p95':>9s} {'max':>9s}", *rows]
        if any("saturations/case*" in row for row in rows):
            lines.append("* saturations over the ok and diverged cases")
    for name, entry in groups.items():
        shown = entry["divergences"][:3]
        for d in shown:
            lines.append(f"{name}: {d['id']} diverged at t = {d.get('time', float('nan')):.3f} "
                         f"s ({d.get('quantity')})")
        if entry["columns"]["diverged"] > len(shown):
            lines.append(f"{name}: ... {entry['columns']['diverged'] - len(shown)} more "
                         "diverged (summary.json)")
        for e in entry["errors"][:5]:
            lines.append(f"{name}: {e['id']} error: {e['type']}: {e['message']}")
    if summary["results_from_other_code"]:
        lines.append(f"warning: {summary['results_from_other_code']} results were computed by "
                     "other code (reference/ or the kind's module changed since): use a new "
                     "--out to recompute them")
    for name, entry in groups.items():
        saturated = entry["columns"].get("saturated_cases")
        if saturated:
            # a kind that must not saturate fails its check; one whose cases may (faults that
            # make the law clamp) still is not healthy where it did: a warning, as the demo's
            # amber line
            sites = sorted((entry.get("saturation_sites") or {}).items(), key=lambda kv: -kv[1])
            verdict = "unhealthy" if KINDS[entry["kind"]].must_not_saturate else "warning"
            lines.append(f"{verdict}: {name}: {saturated} of {entry['columns']['cases']} cases "
                         f"saturated ({entry['columns']['saturations']} saturations"
                         + (("; most at " + ", ".join(f"{site} {count}"
                                                     for site, count in sites[:4]))
                            if sites else "") + ")")
    for check in summary["checks"]:
        if not check["ok"]:
            lines.append(f"check failed: {check['group']} {check['column']} = "
                         f"{check['value']} (must be {check['must_be']})")
    return "\n".join(lines)


def plot_summary(campaign: Campaign, records: dict[str, dict], path: Path) -> Path:
    """DIR/summary.png: a histogram per metric over the ok cases (one colour per group, shared
    bins, log-spaced when the values span more than two decades), and of the saturations per
    case where a kind counts them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grouped = _groups(campaign, records)
    panels = [(_METRIC_LABELS.get(k, k), {"ok"}, lambda r, k=k: _metric_value(r, k))
              for k in (*campaign.metrics, ENDPOINT_METRIC)]
    if any(isinstance(r.get("saturations"), int) for g in grouped.values() for r in g["rows"]):
        panels.append(("saturations per case (ok and diverged)", {"ok", "diverged"},
                       lambda r: r.get("saturations")))
    cols = min(3, len(panels))
    rows_n = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 3.2 * rows_n), squeeze=False)
    for ax, (label, statuses, value) in zip(axes.flat, panels, strict=False):
        series = {name: [v for v in (value(r) for r in g["rows"] if r.get("status") in statuses)
                         if isinstance(v, int | float) and math.isfinite(v)]
                  for name, g in grouped.items()}
        everything = np.array([v for values in series.values() for v in values], dtype=float)
        if everything.size:
            bins = min(30, max(5, everything.size // 4))
            low, high = everything.min(), everything.max()
            if low > 0 and high / low > 100:
                edges = np.geomspace(low, high, bins + 1)
                ax.set_xscale("log")
            else:
                edges = np.histogram_bin_edges(everything, bins=bins)
            for index, (name, values) in enumerate(series.items()):
                if values:                     # one colour per group in every panel
                    ax.hist(values, bins=edges, alpha=0.55, color=f"C{index}",
                            label=f"{name} ({len(values)})")
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no data (run too short?)", ha="center", va="center",
                    transform=ax.transAxes, color="0.5")
        ax.set_xlabel(label)
        ax.set_ylabel("cases")
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    counts = {s: sum(r.get("status") == s for g in grouped.values() for r in g["rows"])
              for s in STATUSES}
    fig.suptitle(f"campaign {campaign.name}: {counts['ok']} ok, {counts['diverged']} diverged, "
                 f"{counts['error']} error (metrics over ok cases)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_summary(campaign: Campaign, out: Path, report: RunReport | None = None,
                  plots: bool = True, extra: dict | None = None) -> dict:
    """Summarise ``out/results.jsonl`` into ``out/summary.json`` (and ``out/summary.png``);
    ``extra``: more top-level entries (e.g. which bus the cases ran on)."""
    records = ResultStore(out / RESULTS_FILE).load()
    summary = {**summarize(campaign, records, report), **(extra or {})}
    if plots:
        summary["plot"] = plot_summary(campaign, records, out / PLOT_FILE).name
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2, default=jsonable) + "\n")
    return summary


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, dict):
        return ",".join(f"{k}:{v}" for k, v in value.items())
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
