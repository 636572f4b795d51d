"""Run a robustness campaign: Monte Carlo plant perturbations, locally or on a Dask cluster.

The campaign file (TOML) names the case kinds to run (float controllers, the fixed-point
program), the arm and options, the seed, the number of samples and how each plant parameter the
controller does not know is drawn (payload at the tip, Ks scale, fictitious damping Kd, sensor
noise and quantum). Every case runs once: results are appended to OUT/results.jsonl as they
finish, so running the same command again resumes (finished cases are skipped; with
--retry-errors the failed ones are run again). A case that raises is recorded with its error
and traceback; a case that diverges is a result. Writes OUT/campaign.json (the cases),
OUT/summary.json, OUT/summary.png (histograms) and prints the summary table.

Kinds that run on the CAN bus (hil, faults: plugins = ["hil.bus_campaign"]) need a SocketCAN
vcan: the command uses an existing vcan0, makes one with ip link, or, where the kernel has no
CAN, prepares the plan and the firmware here and runs the cases inside a User-Mode Linux guest
(--workers N: N guests side by side, one worker each, each running whole samples: a guest
has one CPU); it says which. A fault campaign's table has, per fault, the faults
injected, the firmware's outcome (ride-through, hold, safe-state, recover) against the
expected one, frames lost by the tester and crashes (both must be 0).

Exit: 0 every case ran (ok or diverged); 1 a case failed or a summary check does not hold;
2 bad campaign file or option; 130 interrupted (finished cases are kept; run again to resume).

examples:
  flexarm campaign --config campaigns/robustness-small.toml --out out/campaign-small
  flexarm campaign --config campaigns/robustness-full.toml --out out/campaign-full --workers 8
  flexarm campaign --config campaigns/robustness-small.toml --out out/c --dry-run
  flexarm campaign --config C.toml --out DIR --scheduler tcp://127.0.0.1:8786
  flexarm campaign --config campaigns/faults-small.toml --out out/faults-small
  flexarm campaign --config campaigns/faults-small.toml --adaptation paper --out out/fs-paper
  flexarm campaign --config campaigns/faults-small.toml --target cortex-m4 --out out/fs-m4
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .. import campaign as campaigns
from .. import law_comparison
from ..bus import ensure_bus
from ..firmware_program import ADAPTATIONS
from ..results import write_json
from .main import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, UserError, output_folder

PREPARED_FILE = "prepared.json"
STOP_FILE = ".stop-request"
GUEST_TIMEOUT_S = 24 * 3600.0

HELP = "run a robustness campaign (Monte Carlo plant perturbations) on a pool or Dask"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, required=True, metavar="C.toml",
                        help="the campaign file (see campaigns/ for examples)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output folder; holds results.jsonl, so re-running resumes "
                             "(default: out/campaigns/CONFIG, CONFIG the file's name without "
                             ".toml)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                        help="run on this existing Dask cluster instead of the local pool")
    parser.add_argument("--workers", type=int, metavar="N",
                        help="local pool processes (default: os.cpu_count()); where the bus "
                             "is the UML guest: guests side by side, one worker each "
                             "(default 1)")
    parser.add_argument("--retry-errors", action="store_true",
                        help="run again the cases whose recorded result is an error")
    parser.add_argument("--limit", type=int, metavar="N",
                        help="run at most N unfinished cases this time")
    parser.add_argument("--dry-run", action="store_true",
                        help="validate and expand: write OUT/campaign.json, list the cases, "
                             "run nothing")
    parser.add_argument("--no-plots", action="store_true", help="skip summary.png")
    parser.add_argument("--target", choices=("host", "cortex-m4"), default=None,
                        help="the node of the bus kinds (hil, faults): the host build as a "
                             "process, or the Cortex-M4 firmware.elf on the emulated board "
                             "(default: each kind's target key, else host)")
    parser.add_argument("--adaptation", choices=ADAPTATIONS, default=None,
                        help="the adaptive law of the float adaptive case, the fixed kind and "
                             "the firmware: physical (the shipped law) or paper (the paper's "
                             "RLSE law); overrides [options] adaptation (default: the file's, "
                             "else physical)")
    # set by the outer invocation when it re-runs the command inside the UML guest
    parser.add_argument("--prepared", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--bus-path", default=None, help=argparse.SUPPRESS)
    # guest K of several side by side: the case ids it runs, one a line (K:PATH)
    parser.add_argument("--guest-share", default=None, help=argparse.SUPPRESS)


def run(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers: must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise UserError("--workers: only for the local pool (the Dask cluster has its own)")
    if args.limit is not None and args.limit < 0:
        raise UserError(f"--limit: must be >= 0, got {args.limit}")
    if args.scheduler and "://" not in args.scheduler:
        raise UserError(f"--scheduler: expected an address like tcp://HOST:PORT, got "
                        f"{args.scheduler!r}")
    campaign = campaigns.load_campaign(args.config)
    if args.out is None:
        args.out = Path("out") / "campaigns" / args.config.stem
    if args.adaptation is not None:
        campaign.options["adaptation"] = args.adaptation
    if args.target is not None:
        if not campaigns.needs_bus(campaign):
            raise UserError("--target: only for campaigns with kinds on the bus (hil, faults)")
        from ..bus_campaign import set_target

        set_target(campaign, args.target)
    on_bus = campaigns.needs_bus(campaign)
    if on_bus and args.scheduler:
        raise UserError("--scheduler: the kinds " + ", ".join(
            k for k in campaign.kinds if campaigns.KINDS[k].needs_bus) + " run on the CAN bus "
            "of this machine (or its UML guest), not on a Dask cluster")
    out: Path = output_folder(args.out.absolute())

    if args.dry_run:
        cases = campaign.cases()
        done = campaigns.ResultStore(out / campaigns.RESULTS_FILE).load()
        todo = campaigns.pending_cases(cases, done, args.retry_errors)
        path = campaigns.write_campaign_file(campaign, cases, out)
        print(f"campaign {campaign.name}: {len(cases)} cases ({', '.join(campaign.kinds)}), "
              f"{len(cases) - len(todo)} finished, {len(todo)} to run; wrote {path}")
        for case in todo[:10]:
            params = ", ".join(f"{k}={_short(v)}" for k, v in case.params.items())
            print(f"  {case.id}: {params}")
        if len(todo) > 10:
            print(f"  ... {len(todo) - 10} more")
        return EXIT_OK

    if not on_bus:
        return run_here(args, campaign, out, None, None)
    if args.prepared:
        shared = json.loads((out / PREPARED_FILE).read_text())
        if args.guest_share is not None:
            return run_guest_share(args, campaign, out, shared)
        return run_here(args, campaign, out, shared, args.bus_path or "native")
    with ensure_bus("vcan0") as choice:
        print(f"bus: {choice.describe()}", flush=True)
        if choice.path != "uml":
            return run_here(args, campaign, out, None, choice.path)
        return run_in_uml(args, campaign, out)


def forced_progress() -> bool | None:
    """True inside the guest when the terminal outside shows progress (its stderr there is not
    a terminal, so tqdm would hide the per-case bar); None: tqdm decides."""
    from .hil import PROGRESS_ENV

    return True if os.environ.get(PROGRESS_ENV) == "1" else None


def run_in_uml(args, campaign: campaigns.Campaign, out: Path) -> int:
    """Prepares the kinds here (plan, firmware build), then runs the cases inside the guest
    (this command again, with --prepared), one vcan interface per worker."""
    from .hil import stream_in_guest

    out.mkdir(parents=True, exist_ok=True)
    todo = campaigns.cases_to_run(campaign, out, args.retry_errors, args.limit)
    shared = campaigns.prepare_kinds(campaign, out, todo)
    (out / PREPARED_FILE).write_text(json.dumps(shared, indent=1) + "\n")
    argv = [sys.executable, "-m", "hil.cli.campaign", "--config", str(args.config.absolute()),
            "--out", str(out), "--prepared", "--bus-path", "uml"]
    for flag, value in (("--workers", args.workers), ("--limit", args.limit),
                        ("--target", args.target), ("--adaptation", args.adaptation)):
        if value is not None:
            argv += [flag, str(value)]
    argv += [flag for flag, on in (("--retry-errors", args.retry_errors),
                                   ("--no-plots", args.no_plots)) if on]
    if (args.workers or 1) > 1 and len(todo) > 1:
        return run_in_guests(args, campaign, out, todo, argv)
    print(f"running {len(todo)} cases inside the guest on vcan0", flush=True)
    return stream_in_guest(argv, out / STOP_FILE, ("vcan0",), "flexarm campaign",
                           GUEST_TIMEOUT_S)


def guest_shares(todo: list[campaigns.Case], guests: int) -> list[list[campaigns.Case]]:
    """The cases split into at most ``guests`` shares of whole samples (a sample's cases share
    one fixed-point reference loop in a worker), the largest sample to the smallest share."""
    samples: dict[int, list[campaigns.Case]] = {}
    for case in todo:
        samples.setdefault(case.sample, []).append(case)
    shares: list[list[campaigns.Case]] = [[] for _ in range(min(guests, len(samples)))]
    for sample in sorted(samples, key=lambda s: (-len(samples[s]), s)):
        min(shares, key=len).extend(samples[sample])
    return [sorted(share, key=todo.index) for share in shares]


def run_in_guests(args, campaign: campaigns.Campaign, out: Path, todo: list[campaigns.Case],
                  argv: list[str]) -> int:
    """``--workers N`` where the bus is the UML guest: N guests side by side (a guest has one
    CPU), each running one share of whole samples with one worker into its own results file;
    the host shows the progress, then merges the files and prints the summary."""
    import threading
    import time

    from tqdm import tqdm

    from ..campaign.store import guest_results_file
    from .hil import STOP_GRACE_S, stream_in_guest

    campaigns.write_campaign_file(campaign, campaign.cases(), out)
    store = campaigns.ResultStore(out / campaigns.RESULTS_FILE)
    store.merge_guest_files()  # (left by an interrupted run)
    cases = campaign.cases()
    already = len(cases) - len(campaigns.pending_cases(cases, store.load(), args.retry_errors))
    shares = guest_shares(todo, args.workers)
    base = [a for i, a in enumerate(argv) if a not in ("--workers", "--limit")
            and argv[i - 1] not in ("--workers", "--limit")]
    codes: dict[int, int] = {}
    threads = []
    for k, share in enumerate(shares):
        ids = out / f"guest-{k}.cases"
        ids.write_text("".join(f"{case.id}\n" for case in share))
        command = [*base, "--guest-share", f"{k}:{ids}"]

        def guest(k: int = k, command: list[str] = command) -> None:
            codes[k] = stream_in_guest(command, out / STOP_FILE, ("vcan0",),
                                       f"flexarm campaign (guest {k})", GUEST_TIMEOUT_S)
        threads.append(threading.Thread(target=guest, name=f"uml-guest-{k}", daemon=True))
    print(f"running {len(todo)} cases in {len(shares)} guests side by side (samples "
          + "; ".join(",".join(str(s) for s in sorted({c.sample for c in share}))
                      for share in shares) + ")", flush=True)
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    files = [out / guest_results_file(k) for k in range(len(shares))]
    interrupted = False
    with tqdm(total=len(todo), desc=f"campaign {campaign.name}", unit="case",
              file=sys.stderr, disable=None) as bar:
        try:
            while any(thread.is_alive() for thread in threads):
                time.sleep(1.0)
                if sum(_lines(f) for f in files) > bar.n:
                    bar.update(sum(_lines(f) for f in files) - bar.n)
        except KeyboardInterrupt:
            interrupted = True
            print("flexarm campaign: stopping the runs in the guests, which close their logs "
                  "(Ctrl-C again to abort at once)", file=sys.stderr)
            (out / STOP_FILE).touch()
            give_up = time.monotonic() + STOP_GRACE_S
            for thread in threads:
                thread.join(max(0.0, give_up - time.monotonic()))
        bar.update(sum(_lines(f) for f in files) - bar.n)
    finished = store.merge_guest_files()
    for k in range(len(shares)):
        (out / f"guest-{k}.cases").unlink(missing_ok=True)
    report = campaigns.RunReport(len(cases), already, submitted=len(todo),
                                 finished=finished, interrupted=interrupted or any(
                                     code == EXIT_INTERRUPTED for code in codes.values()),
                                 executor=f"{len(shares)} UML guests side by side, one worker "
                                          f"each",
                                 run_seconds=time.perf_counter() - started)
    for record in store.load().values():
        if record["id"] in {case.id for case in todo}:
            report.counts[record["status"]] = report.counts.get(record["status"], 0) + 1
    return report_summary(args, campaign, out, report, "uml")


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except OSError:
        return 0


def run_guest_share(args, campaign: campaigns.Campaign, out: Path, shared: dict) -> int:
    """Inside guest K of several: the cases of its share (``--guest-share K:PATH``), one
    worker, into its own results file; the host prints the summary."""
    from ..campaign.store import guest_results_file

    index, _, path = args.guest_share.partition(":")
    ids = Path(path).read_text().split()
    report = campaigns.execute(campaign, out, workers=1, retry_errors=args.retry_errors,
                               shared=shared, stop_requested=(out / STOP_FILE).exists,
                               progress=False, only=ids,
                               results_file=guest_results_file(int(index)))
    print(f"guest {index}: ran {report.finished} of {len(ids)} cases in "
          f"{report.run_seconds:.1f} s", flush=True)
    return EXIT_INTERRUPTED if report.interrupted else EXIT_OK


def run_here(args, campaign: campaigns.Campaign, out: Path, shared: dict | None,
             bus_path: str | None) -> int:
    """Runs the cases in this machine (or guest) and prints the summary; the exit code."""
    stop_file = out / STOP_FILE
    report = campaigns.execute(campaign, out, workers=args.workers,
                               scheduler=args.scheduler, retry_errors=args.retry_errors,
                               limit=args.limit, shared=shared,
                               stop_requested=stop_file.exists if args.prepared else None,
                               progress=forced_progress())
    return report_summary(args, campaign, out, report, bus_path)


def report_summary(args, campaign: campaigns.Campaign, out: Path, report: campaigns.RunReport,
                   bus_path: str | None) -> int:
    """Writes and prints the summary of what ``report`` ran; the exit code."""
    extra = {"bus": bus_path} if bus_path else None
    summary = campaigns.write_summary(campaign, out, report, plots=not args.no_plots,
                                      extra=extra)
    print(campaigns.format_summary(summary))
    laws_passed = compare_laws(out)
    skipped = f", {report.already} already finished (skipped)" if report.already else ""
    rate = (f" in {report.run_seconds:.1f} s ({report.cases_per_second:.2f} cases/s on "
            f"{report.executor})" if report.finished else "")
    where = f" (bus: {bus_path})" if bus_path else ""
    print(f"ran {report.finished} cases{rate}{skipped}{where}; wrote "
          f"{out / campaigns.RESULTS_FILE}, {out / campaigns.SUMMARY_FILE}"
          + ("" if args.no_plots else f", {out / campaigns.PLOT_FILE}"))
    if report.interrupted:
        print(f"flexarm campaign: interrupted; {summary['pending']} cases left, run the same "
              "command again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK if summary["passed"] and laws_passed else EXIT_FAILED


def compare_laws(out: Path) -> bool:
    """With the float composite law and the shipped law (float adaptive, or the fixed kind of
    the shipped law) in the results: issue 12's per-sample table of each (printed, and
    OUT/law-comparison.json, the fixed kind's as "fixed"); whether their checks hold (True
    without a pair)."""
    records = campaigns.ResultStore(out / campaigns.RESULTS_FILE).load()
    passed, written = True, {}
    for side in (law_comparison.ADAPTIVE, law_comparison.FIXED):
        pairs = law_comparison.pair_samples(records, side)
        if not pairs:
            continue
        print(law_comparison.format_table(pairs, side=side))
        result = law_comparison.verdict(pairs)
        entry = {**result, "pairs": [{"sample": p.sample, "params": p.params,
                                      "adaptive": p.adaptive, "composite": p.composite}
                                     for p in pairs]}
        if side == law_comparison.ADAPTIVE:
            written.update(entry)
        else:
            written["fixed"] = entry
        passed = passed and result["passed"]
    if written:
        write_json(out / "law-comparison.json", written)
    return passed


def build_namespace(config: Path, out: Path, **overrides) -> argparse.Namespace:
    """The arguments of ``flexarm campaign`` with their defaults, for other commands."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--config", str(config), "--out", str(out)])
    for key, value in overrides.items():
        setattr(args, key, value)
    return args


def _short(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


if __name__ == "__main__":
    from .hil import standalone_main

    sys.exit(standalone_main("campaign"))
