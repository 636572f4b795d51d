"""Running a campaign: ``execute`` runs the cases not yet in ``DIR/results.jsonl`` on a local
process pool (spawned workers, default) or an existing Dask cluster; each result is appended
as soon as it finishes; an exception becomes an ``error`` record with its traceback summary
(``run_case``); a worker that dies is replaced and its cases re-run alone; Ctrl-C stops
submitting and keeps what finished."""

from __future__ import annotations

import functools
import hashlib
import json
import multiprocessing
import os
import queue
import signal
import socket
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Collection
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import values
from ..values import json_safe, jsonable
from .fields import CampaignError
from .kinds import KINDS, Case
from .spec import Campaign
from .store import CAMPAIGN_FILE, RESULTS_FILE, STATUSES, ResultStore

TRACEBACK_CHARS = 4000


def run_case(run: Callable[[Case, Any], dict], case: Case, shared) -> dict:
    """Run one case in a worker: its result record, or an ``error`` record with the traceback
    summary when it raises. Never raises (except BaseExceptions such as KeyboardInterrupt).
    ``seconds``: its wall time; ``cpu_seconds``: the CPU time of the thread that ran it (on a
    shared machine the figure that says what a case costs)."""
    started, started_cpu = time.perf_counter(), time.thread_time()
    try:
        fields = dict(run(case, shared))
        if fields.get("status", "ok") not in ("ok", "diverged"):
            raise ValueError(f"kind {case.kind}: status {fields.get('status')!r} is not ok or "
                             "diverged")
        fields.setdefault("status", "ok")
        fields = json.loads(json.dumps(json_safe(fields), default=jsonable, allow_nan=False))
    except Exception as exc:           # noqa: BLE001 - recorded, never dropped
        fields = {"status": "error", "error": error_fields(exc)}
    return {**case.describe(), **{k: v for k, v in fields.items() if k not in _RESERVED},
            "seconds": round(time.perf_counter() - started, 4),
            "cpu_seconds": round(time.thread_time() - started_cpu, 4),
            "worker": f"{socket.gethostname()}:{os.getpid()}", "code": code_fingerprint(run)}


#: record keys a kind's fields cannot override
_RESERVED = {"id", "kind", "sample", "variant", "params", "seconds", "cpu_seconds", "worker",
             "code"}


@functools.cache
def code_fingerprint(run: Callable) -> str:
    """A digest of the code a case's result depends on: the ``reference`` package, this package
    (``hil/campaign/``, ``hil/values.py``) and the module of the kind's ``run``. A resumed
    campaign whose finished results came from other code says so (the case ids name what
    runs, not the code that runs it)."""
    import reference

    files = sorted(Path(reference.__file__).parent.rglob("*.py"))
    files += sorted(Path(__file__).parent.glob("*.py")) + [Path(values.__file__)]
    module = sys.modules.get(getattr(run, "__module__", ""))
    if module is not None and getattr(module, "__file__", None):
        files.append(Path(module.__file__))
    digest = hashlib.sha256()
    for path in dict.fromkeys(files):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def error_fields(exc: BaseException, where: str = "case") -> dict:
    """type, message and the last frames of the traceback (at most TRACEBACK_CHARS)."""
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    if len(text) > TRACEBACK_CHARS:
        text = "...\n" + text[-TRACEBACK_CHARS:]
    return {"type": type(exc).__name__, "message": str(exc), "where": where,
            "traceback": text}


def _worker_init() -> None:
    """Pool workers leave Ctrl-C to the parent, which stops the campaign cleanly."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _warm(seconds: float, modules: tuple[str, ...] = ()) -> int:
    """Import ``modules`` (the kinds' code), then hold the worker ``seconds`` (so that every
    worker of a pool gets one of these calls)."""
    import importlib

    for name in modules:
        importlib.import_module(name)
    time.sleep(seconds)
    return os.getpid()


def kind_modules(cases: list[Case]) -> tuple[str, ...]:
    """The modules of the kinds' ``run`` functions of ``cases``: what a worker imports before
    its first case of each kind (warmed at start, so that it is not charged to that case)."""
    return tuple(dict.fromkeys(KINDS[c.kind].run.__module__ for c in cases))


class _LocalPool:
    """concurrent.futures process pool (spawned workers)."""

    def __init__(self, workers: int):
        self.workers = workers
        self.label = f"local pool, {workers} worker{'s' if workers != 1 else ''}"
        self.restarts = 0
        self.executor = self._new()

    def _new(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init)

    def start(self, modules: tuple[str, ...] = ()) -> None:
        """Spawn every worker now and import ``modules`` there (so that start-up is not
        charged to the first cases)."""
        futures = [self.executor.submit(_warm, 0.05, modules) for _ in range(self.workers)]
        for future in futures:
            future.result()

    def slots(self) -> int:
        return self.workers

    def submit(self, *args):
        try:
            return self.executor.submit(run_case, *args)
        except BrokenProcessPool:
            # a worker died (a case crashed the interpreter): the cases then in the pool are
            # recorded as errors by their futures; the campaign goes on in a new pool
            self.executor.shutdown(wait=False, cancel_futures=True)
            self.restarts += 1
            self.executor = self._new()
            return self.executor.submit(run_case, *args)

    def cancel(self, futures) -> None:
        for future in futures:
            future.cancel()

    def close(self, wait: bool = True) -> None:
        processes = list(getattr(self.executor, "_processes", {}).values())
        self.executor.shutdown(wait=wait, cancel_futures=True)
        if not wait:                       # interrupted: end our own workers, not just leave
            for process in processes:
                process.terminate()


class _DaskPool:
    """An existing dask.distributed cluster, reached at its scheduler address."""

    def __init__(self, address: str, timeout: float = 10.0):
        try:
            from distributed import Client
        except ImportError:
            raise CampaignError("--scheduler: dask.distributed is not installed "
                                "(pip install 'dask[distributed]')") from None
        try:
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"--scheduler: cannot reach {address}: {exc}") from None
        self.address = address
        self.label = f"dask cluster at {address}"

    def start(self, modules: tuple[str, ...] = ()) -> None:
        """Wait for a worker, then import ``modules`` on every worker there is, as the local
        pool does at start: a cold worker otherwise spends its first case importing
        (``hil.campaign`` and ``reference``, about 0.7 s), which is what made the Dask path
        slower than the local pool on short campaigns."""
        try:
            self.client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            self.client.close()
            raise CampaignError(f"--scheduler: no worker joined {self.address} within 60 s"
                                ) from None
        self.client.run(_warm, 0.0, modules)
        self.label += f", {len(self.client.nthreads())} workers"

    def slots(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def submit(self, *args):
        return self.client.submit(run_case, *args, pure=False)

    def cancel(self, futures) -> None:
        if futures:
            self.client.cancel(list(futures))

    def close(self, wait: bool = True) -> None:
        self.client.close()


@dataclass
class RunReport:
    """What one ``execute`` call did."""

    cases: int                         # in the campaign
    already: int                       # finished before this call (skipped)
    submitted: int = 0
    finished: int = 0
    counts: dict = field(default_factory=lambda: dict.fromkeys(STATUSES, 0))
    interrupted: bool = False
    executor: str = ""
    start_seconds: float = 0.0         # starting the pool's workers / reaching the cluster
    prepare_seconds: float = 0.0       # kinds' prepare (e.g. the scaling plan)
    run_seconds: float = 0.0           # first submission to last result
    pool_restarts: int = 0             # local pool: new pools after a worker died

    @property
    def cases_per_second(self) -> float:
        return self.finished / self.run_seconds if self.run_seconds > 0 else float("nan")


def pending_cases(cases: list[Case], done: dict[str, dict], retry_errors: bool = False
                  ) -> list[Case]:
    """The cases without a result (or with an error result, when retrying errors)."""
    return [c for c in cases if c.id not in done
            or (retry_errors and done[c.id].get("status") == "error")]


def cases_to_run(campaign: Campaign, out: Path, retry_errors: bool = False,
                 limit: int | None = None) -> list[Case]:
    """The cases an ``execute`` call with these arguments would run."""
    todo = pending_cases(campaign.cases(), ResultStore(out / RESULTS_FILE).load(),
                         retry_errors)
    return todo if limit is None else todo[:limit]


def prepare_kinds(campaign: Campaign, out: Path, todo: list[Case],
                  shared: dict | None = None) -> dict:
    """Every kind's ``prepare`` result (None without one) for the kinds in ``todo``; those
    already in ``shared`` (prepared elsewhere, e.g. on the host before a guest runs the
    cases) are kept."""
    shared = dict(shared or {})
    for kind_name in dict.fromkeys(c.kind for c in todo):
        if kind_name not in shared:
            kind = KINDS[kind_name]
            shared[kind_name] = kind.prepare(campaign, out) if kind.prepare else None
    return shared


def execute(campaign: Campaign, out: Path, *, workers: int | None = None,
            scheduler: str | None = None, retry_errors: bool = False, limit: int | None = None,
            progress: bool | None = None, connect_timeout: float = 10.0,
            shared: dict | None = None,
            stop_requested: Callable[[], bool] | None = None,
            only: Collection[str] | None = None,
            results_file: str = RESULTS_FILE) -> RunReport:
    """Run the campaign's unfinished cases into ``out/results.jsonl``; resumable.

    Local process pool of ``workers`` (default ``os.cpu_count()``), or the Dask cluster at
    ``scheduler`` (reached within ``connect_timeout`` s). ``limit`` caps how many cases this
    call runs. ``shared``: kinds' ``prepare`` results made beforehand (``prepare_kinds``).
    Ctrl-C (or ``stop_requested()`` turning true) stops submitting, waits for the started
    cases (a second Ctrl-C abandons them) and returns with ``interrupted`` set; what finished
    is in the file either way. Pool workers are spawned: a script that calls this needs the
    ``if __name__ == "__main__":`` guard (the ``flexarm`` command and pytest have it).
    ``only``: the ids of the cases this call may run (one guest's share when guests run side
    by side), appending to ``results_file`` (that guest's own, ``guest_results_file``).
    """
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    cases = campaign.cases()
    done = ResultStore(out / RESULTS_FILE).load()
    store = ResultStore(out / results_file)
    todo = pending_cases(cases, done, retry_errors)
    if only is not None:
        allowed = set(only)
        todo = [c for c in todo if c.id in allowed]
    if limit is not None:
        todo = todo[:limit]
    if results_file == RESULTS_FILE:  # (a guest's share: the host wrote it)
        write_campaign_file(campaign, cases, out)
    report = RunReport(len(cases), len(cases) - len(pending_cases(cases, done, retry_errors)))
    if not todo:
        return report

    started = time.perf_counter()
    shared = prepare_kinds(campaign, out, todo, shared)
    report.prepare_seconds = time.perf_counter() - started

    started = time.perf_counter()
    pool = (_DaskPool(scheduler, connect_timeout) if scheduler
            else _LocalPool(max(1, workers or os.cpu_count() or 1)))
    report.executor = pool.label
    finished: queue.Queue = queue.Queue()
    in_flight: dict = {}
    try:
        pool.start(kind_modules(todo))
        report.executor = pool.label
        report.start_seconds = time.perf_counter() - started
        window = 2 * pool.slots()
        waiting = deque(todo)
        suspects: deque[Case] = deque()       # in the pool when a worker died: rerun alone
        with store, tqdm(total=len(todo), desc=f"campaign {campaign.name}", unit="case",
                         disable=None if progress is None else not progress,
                         file=sys.stderr) as bar:
            started = time.perf_counter()

            def submit(case: Case, alone: bool) -> None:
                future = pool.submit(KINDS[case.kind].run, case, shared[case.kind])
                in_flight[future] = case, alone
                report.submitted += not alone
                future.add_done_callback(finished.put)

            def submit_more() -> None:
                while waiting and len(in_flight) < window:
                    submit(waiting.popleft(), alone=False)
                if not waiting and suspects and not in_flight:
                    submit(suspects.popleft(), alone=True)

            def record(future) -> None:
                case, alone = in_flight.pop(future)
                if future.cancelled():
                    return
                try:
                    result = future.result()
                except BrokenProcessPool as exc:
                    if not alone:              # which case killed the worker? find out later
                        suspects.append(case)
                        return
                    result = {**case.describe(), "status": "error", "seconds": None,
                              "worker": None, "error": {
                                  **error_fields(exc, where="executor"),
                                  "message": f"the worker process died running this case "
                                             f"alone: {exc}"}}
                except Exception as exc:     # noqa: BLE001 - the worker or the transport
                    result = {**case.describe(), "status": "error",
                              "error": error_fields(exc, where="executor"), "seconds": None,
                              "worker": None}
                store.append(result)
                report.finished += 1
                report.counts[result["status"]] = report.counts.get(result["status"], 0) + 1
                bar.update()
                bar.set_postfix({k: v for k, v in report.counts.items() if v}, refresh=False)

            try:
                submit_more()
                while in_flight:
                    if stop_requested is not None and stop_requested():
                        raise KeyboardInterrupt
                    try:
                        future = finished.get(timeout=0.25)
                    except queue.Empty:
                        continue
                    if future in in_flight:
                        record(future)
                    submit_more()
                report.pool_restarts = getattr(pool, "restarts", 0)
            except KeyboardInterrupt:
                report.interrupted = True
                waiting.clear()
                suspects.clear()
                pool.cancel([f for f in in_flight if not f.done()])
                for future in [f for f in in_flight if f.cancelled()]:
                    del in_flight[future]
                started_cases = sum(not f.done() for f in in_flight)
                bar.write(f"interrupted: waiting for the {started_cases} started cases "
                          "(Ctrl-C again to abandon them)", file=sys.stderr)
                try:
                    while in_flight:
                        future = finished.get(timeout=60)
                        if future in in_flight:
                            record(future)
                except (KeyboardInterrupt, queue.Empty):
                    pass
            report.run_seconds = time.perf_counter() - started
    finally:
        pool.close(wait=not report.interrupted)
    return report


def write_campaign_file(campaign: Campaign, cases: list[Case], out: Path) -> Path:
    """DIR/campaign.json: the validated configuration and every case's id and parameters."""
    data = {**campaign.as_json(), "case_count": len(cases),
            "cases": [c.describe() for c in cases]}
    path = out / CAMPAIGN_FILE
    path.write_text(json.dumps(data, indent=1, default=jsonable) + "\n")
    return path
