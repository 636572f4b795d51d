"""``bench_campaign``: cases per second of the same float cases on the local pool and on a
2-worker Dask LocalCluster (``flexarm bench --suite campaign``; printed, never asserted), with
each case's wall and CPU seconds (on a shared machine the CPU says what a case costs)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from .executor import execute
from .spec import parse_campaign
from .store import RESULTS_FILE, ResultStore

POOL, CLUSTER = "local pool", "LocalCluster"
#: the order of the four runs (ABBA): a drift of the machine's load over the bench falls on
#: both executors alike (one after the other, the second run got a busier minute or a quieter
#: one, and the figures said which more than the executors did)
ORDER = (POOL, CLUSTER, CLUSTER, POOL)


def bench_campaign(samples: int = 12, duration: float = 2.0, workers: int | None = None,
                   out: Path | None = None) -> dict:
    """Cases per second of the same float cases on the local pool (``workers``, default
    os.cpu_count()) and on a 2-worker Dask LocalCluster on loopback, side by side in one run:
    each executor runs ``samples`` cases in two halves, in the order ``ORDER``; prints both
    (never asserted) and returns the figures. ``out``: where the temporary results go
    (default: the system's temporary folder)."""
    import tempfile

    from distributed import LocalCluster

    config = {"name": "bench", "seed": 1, "samples": max(1, samples // 2), "kinds": ["float"],
              "options": {"duration": duration},
              "sweep": {"payload": {"distribution": "uniform", "min": 0.0, "max": 2.0}}}
    campaign = parse_campaign(config, "bench")
    figures = {label: {"executor": "", "cases": 0, "start_seconds": 0.0, "run_seconds": 0.0,
                       "case_seconds": [], "case_cpu_seconds": []} for label in (POOL, CLUSTER)}
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        started = time.perf_counter()
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          host="127.0.0.1", dashboard_address=None) as cluster:
            figures[CLUSTER]["start_seconds"] = time.perf_counter() - started
            for index, label in enumerate(ORDER):
                where = Path(tmp) / f"{index}"
                report = execute(campaign, where, progress=False,
                                 **({"workers": workers} if label == POOL
                                    else {"scheduler": cluster.scheduler_address}))
                figure = figures[label]
                figure["executor"] = report.executor
                figure["cases"] += report.finished
                figure["start_seconds"] += report.start_seconds
                figure["run_seconds"] += report.run_seconds
                figure["case_seconds"] += _case_seconds(where, "seconds")
                figure["case_cpu_seconds"] += _case_seconds(where, "cpu_seconds")
    print(f"campaign throughput: {samples} float adaptive cases of {duration:g} s simulated "
          f"per executor, in halves ordered {', '.join(ORDER)}, {os.cpu_count()} CPUs (start: "
          "workers spawned / cluster up and connected); load average "
          f"{os.getloadavg()[0]:.2f} (at end)")
    print(f"{'executor':14s} {'workers':>7s} {'cases':>6s} {'start (s)':>10s} {'run (s)':>8s} "
          f"{'s per case':>11s} {'CPU s/case':>11s} {'cases/s':>8s}")
    results = {}
    for label, f in figures.items():
        per_case, cpu = (sum(f[k]) / len(f[k]) if f[k] else float("nan")
                         for k in ("case_seconds", "case_cpu_seconds"))
        rate = f["cases"] / f["run_seconds"] if f["run_seconds"] > 0 else float("nan")
        count = f["executor"].rsplit(",", 1)[-1].split()[0]
        print(f"{label:14s} {count:>7s} {f['cases']:6d} {f['start_seconds']:10.2f} "
              f"{f['run_seconds']:8.2f} {per_case:11.3f} {cpu:11.3f} {rate:8.3f}")
        results[label] = {"executor": f["executor"], "cases": f["cases"],
                          "start_seconds": f["start_seconds"], "run_seconds": f["run_seconds"],
                          "mean_case_seconds": per_case, "mean_case_cpu_seconds": cpu,
                          "cases_per_second": rate}
    return results


def _case_seconds(out: Path, key: str) -> list[float]:
    """Each finished case's ``key`` (``seconds``: wall, ``cpu_seconds``: its thread's CPU)."""
    return [r[key] for r in ResultStore(out / RESULTS_FILE).load().values() if r.get(key)]
