"""``bench_campaign``: cases per second of the same float cases on the local pool and on a
2-worker Dask LocalCluster (``flexarm bench --suite campaign``; printed, never asserted)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from .executor import RunReport, execute
from .spec import parse_campaign
from .store import RESULTS_FILE, ResultStore


def bench_campaign(samples: int = 12, duration: float = 2.0, workers: int | None = None,
                   out: Path | None = None) -> dict:
    """Cases per second of the same float cases on the local pool (``workers``, default
    os.cpu_count()) and on a 2-worker Dask LocalCluster on loopback, side by side in one run;
    prints both (never asserted) and returns the figures. ``out``: where the temporary
    results go (default: the system's temporary folder)."""
    import tempfile

    from distributed import LocalCluster

    config = {"name": "bench", "seed": 1, "samples": samples, "kinds": ["float"],
              "options": {"duration": duration},
              "sweep": {"payload": {"distribution": "uniform", "min": 0.0, "max": 2.0}}}
    campaign = parse_campaign(config, "bench")
    figures: dict[str, tuple[RunReport, float]] = {}
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        report = execute(campaign, Path(tmp) / "pool", workers=workers, progress=False)
        figures["local pool"] = report, _mean_case_seconds(Path(tmp) / "pool")
        started = time.perf_counter()
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          host="127.0.0.1", dashboard_address=None) as cluster:
            cluster_start = time.perf_counter() - started
            report = execute(campaign, Path(tmp) / "dask", scheduler=cluster.scheduler_address,
                             progress=False)
        report.start_seconds += cluster_start
        figures["LocalCluster"] = report, _mean_case_seconds(Path(tmp) / "dask")
    print(f"campaign throughput: {samples} float adaptive cases of {duration:g} s simulated, "
          f"{os.cpu_count()} CPUs (start: workers spawned / cluster up and connected)")
    print(f"{'executor':14s} {'workers':>7s} {'cases':>6s} {'start (s)':>10s} {'run (s)':>8s} "
          f"{'s per case':>11s} {'cases/s':>8s}")
    for label, (r, per_case) in figures.items():
        count = r.executor.rsplit(",", 1)[-1].split()[0]
        print(f"{label:14s} {count:>7s} {r.finished:6d} {r.start_seconds:10.2f} "
              f"{r.run_seconds:8.2f} {per_case:11.3f} {r.cases_per_second:8.3f}")
    return {label: {"executor": r.executor, "cases": r.finished,
                    "start_seconds": r.start_seconds, "run_seconds": r.run_seconds,
                    "mean_case_seconds": per_case, "cases_per_second": r.cases_per_second}
            for label, (r, per_case) in figures.items()}


def _mean_case_seconds(out: Path) -> float:
    seconds = [r["seconds"] for r in ResultStore(out / RESULTS_FILE).load().values()
               if r.get("seconds")]
    return sum(seconds) / len(seconds) if seconds else float("nan")
