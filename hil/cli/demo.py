"""The whole pipeline as a user meets it, one line per stage (passed, failed or skipped).

Stages: the paper's four float closed loops (Section 5); the scaling plan; the adaptive
controller in 32-bit integers against the float loop; the firmware generated, built and
verified bit-exact on each target (host, i386, cortex-m4); the instructions per control step
on each target (callgrind, the Cortex-M4 emulator); the HIL closed loop over vcan (lockstep,
in a User-Mode Linux guest where the kernel has no CAN); the CI-size fault-injection campaign
over vcan (campaigns/faults-small.toml: every fault kind, its outcome against the written-down
expectation); the report (OUT/report.html, self-contained, and OUT/report.md), which opens
with the verdict of every stage. Each stage prints what it did, how long it took and where its
files are; a failing stage names itself, the cause and the file to look at.

A stage whose system tool is missing (a compiler, qemu, valgrind: tools/install-system-packages
installs them all) is skipped with one line naming the tool and the package that brings it;
every other stage still runs, and the demo exits 1. OUT/stages.json records every stage.

Exit status (a verdict means health, not completion): 0 only when every stage passed and no
line of the verdict is red; 1 when a stage failed or was skipped, or a line is red (a
diverged run, fault runs included, a saturated loop, a target not bit-exact, a failing
campaign check). The verdict's red lines ("unhealthy: ...") and amber ones ("warning: ...")
are printed last, then the reason for exit 1.
Re-running reuses what is still valid (the UML cache, an unchanged firmware build).

The demo runs the shipped adaptive law (physical) in every stage; --adaptation paper runs the
paper's RLSE law (4.1)-(4.8) instead. With the shipped law the float stage also runs the
paper's law, and the report's paper tables show both; the instruction counts beside the
paper's Table 2 are the paper's law's (with --adaptation paper counted on the firmware stages'
builds; with the shipped law on the paper law's verification harness, built alone per target).

examples:
  flexarm demo --out out/demo
  flexarm demo --adaptation paper --out out/demo-paper
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from codegen.bench import benchmark_size
from codegen.build import BuildError, build
from codegen.generate import generate
from codegen.intermediate import as_json
from codegen.targets import TARGETS
from codegen.verify import check_binary, model_trace
from reference.cases import Scenario
from reference.errors import RunFailedError
from reference.fixed.backend import FixedBackend
from reference.fixed.plan import program_controller, propose_plan

from ..firmware_program import ADAPTATIONS, LAW_NAMES, SHIPPED
from ..report import ReportError, demo_verdict, load_results, write_report
from ..requirements import TARGET_TOOLS, bus_tools, missing, skip_reason
from ..results import write_json
from . import campaign, hil, simulate
from .main import EXIT_FAILED, EXIT_OK, output_folder

HELP = "run the whole pipeline on the paper's arm and write a report"

#: the fault-injection campaign the demo runs (CI size)
FAULT_CAMPAIGN = Path(__file__).resolve().parents[2] / "campaigns" / "faults-small.toml"
#: the demo's arm
ARM = "paper-two-link"
#: where each stage's verdict is recorded (read by the report)
STAGES_FILE = "stages.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="output folder (default: %(default)s)")
    parser.add_argument("--adaptation", default=SHIPPED, choices=ADAPTATIONS,
                        help="the adaptive law of the integer program, the firmware, HIL and "
                             "the fault campaign: physical (the shipped law) or paper (the "
                             "paper's RLSE law); the float stage runs both (default: "
                             "%(default)s)")


class StageFailed(RunFailedError):
    """A stage ran and failed: ``cause`` says why, ``where`` is the file to look at."""

    def __init__(self, cause: str, where: str):
        super().__init__(cause)
        self.cause, self.where = cause, where


@dataclass
class Stage:
    """One stage of the demo: what it needs and how it runs."""

    name: str
    section: str                      # the report section that shows it
    job: Callable[[], tuple[str, str]]  # returns (what it did, where its files are)
    tools: tuple[str, ...] = ()
    needs: tuple[str, ...] = ()       # earlier stages whose files it reads


@dataclass
class StageRecord:
    name: str
    status: str                       # "passed", "failed" or "skipped"
    detail: str
    where: str
    section: str
    seconds: float | None = None
    missing: list[dict] = field(default_factory=list)


class Stages:
    """Runs the stages in order, one line each, and records them in OUT/stages.json."""

    def __init__(self, out: Path):
        self.out = out
        self.started = time.perf_counter()
        self.records: list[StageRecord] = []

    def status(self, name: str) -> str | None:
        return next((r.status for r in self.records if r.name == name), None)

    def run(self, stage: Stage, bar) -> None:
        gaps = missing(stage.tools)
        blocked = [need for need in stage.needs if self.status(need) != "passed"]
        if gaps:
            record = StageRecord(stage.name, "skipped", skip_reason(gaps), "", stage.section,
                                 missing=[{"tool": g.tool, "package": g.package} for g in gaps])
            line = f"[demo] stage '{stage.name}' skipped: {record.detail}"
        elif blocked:
            record = StageRecord(stage.name, "skipped",
                                 f"needs stage '{blocked[0]}', which {self.status(blocked[0])}",
                                 "", stage.section)
            line = f"[demo] stage '{stage.name}' skipped: {record.detail}"
        else:
            began = time.perf_counter()
            try:
                detail, where = stage.job()
            except StageFailed as exc:
                record = StageRecord(stage.name, "failed", exc.cause, exc.where, stage.section,
                                     round(time.perf_counter() - began, 1))
                line = f"[demo] stage '{stage.name}' failed: {exc.cause} (see {exc.where})"
            else:
                seconds = time.perf_counter() - began
                record = StageRecord(stage.name, "passed", detail, where, stage.section,
                                     round(seconds, 1))
                line = f"[demo] {detail}: {seconds:.1f} s, {where}"
        self.records.append(record)
        self.save()
        tqdm.write(line)
        bar.update()

    def save(self) -> None:
        write_json(self.out / STAGES_FILE, {"stages": [asdict(r) for r in self.records]})

    def counts(self) -> dict[str, int]:
        counts = {"passed": 0, "failed": 0, "skipped": 0}
        for record in self.records:
            counts[record.status] += 1
        return counts


def run(args) -> int:
    out: Path = output_folder(args.out)
    stages = Stages(out)
    work: dict = {}
    verified: list[dict] = []

    adaptation = args.adaptation

    def float_loops():
        # the four cases with the demo's law; with the shipped law simulate also runs the
        # paper's (adaptive-paper), and the report's paper table shows both
        status = simulate.run(simulate.build_namespace(out=out / "float", case="all",
                                                       no_plots=False, adaptation=adaptation))
        if status != EXIT_OK:
            raise StageFailed("a case diverged", f"{out}/float/summary.json")
        both = " and the paper's law beside it" if adaptation != "paper" else ""
        return (f"float closed loops (4 cases, the {LAW_NAMES[adaptation]}{both})",
                f"{out}/float/")

    def scaling_plan():
        work["scenario"] = Scenario.load(ARM)
        work["plan"] = plan = propose_plan(ARM, work["scenario"].options, adaptation=adaptation)
        plan.save(out / "plan.json")
        return f"scaling plan of the {LAW_NAMES[adaptation]} ({plan.counts()})", \
            f"{out}/plan.json"

    def fixed_loop():
        scenario, plan = work["scenario"], work["plan"]
        controller = program_controller(plan.adaptation)(scenario, FixedBackend(plan.fracs()))
        record = scenario.run(controller)
        work["io"], work["constants"] = controller.io, controller.constants
        fixed = record.arrays()
        (out / "fixed").mkdir(parents=True, exist_ok=True)
        np.savez(out / "fixed" / "adaptive.npz", **fixed)
        saturations = controller.backend.sat.total()
        write_json(out / "fixed" / "saturation.json", {"total": saturations,
                                                       "sites": controller.backend.sat.as_dict()})
        if record.error is not None:
            raise StageFailed(f"the fixed-point loop {record.error}", f"{out}/fixed/")
        floating = out / "float" / "adaptive.npz"
        deviation = (f"max deviation from float "
                     f"{1000 * float(np.max(np.abs(fixed['p'] - np.load(floating)['p']))):.5f} mm"
                     if floating.is_file() else "no float run to compare with")
        if saturations:
            raise StageFailed(f"{saturations} saturations", f"{out}/fixed/saturation.json")
        return f"fixed-point loop ({deviation}, 0 saturations)", f"{out}/fixed/"

    def firmware(target: str):
        def job():
            folder = out / "firmware" / target
            intermediate = generate(ARM, target, folder, work["plan"],
                                    adaptation=work["plan"].adaptation)
            io = work["io"]
            words = as_json(intermediate, f"{folder}/intermediate.json")
            try:
                harness = build(folder)
            except BuildError as exc:
                raise StageFailed(f"build: {str(exc).splitlines()[0]}", f"{folder}/") from exc
            # the model's trace depends on no target field: replayed once for every target
            key = json.dumps({k: v for k, v in words.items() if k != "target"}, sort_keys=True)
            traces = work.setdefault("traces", {})
            if key not in traces:
                traces[key] = model_trace(work["constants"], work["plan"].fracs(), words,
                                          io.q_sensor, io.delta_sensor, io.setpoint)
            result = check_binary(TARGETS[target], harness, traces[key], words, folder)
            verified.append({"target": target, "ok": result.ok, "compared": result.compared,
                             "steps": result.steps, "saturations": result.saturations,
                             "line": result.line()})
            write_json(out / "verify.json", {"targets": verified})
            if not result.ok:
                raise StageFailed(result.line(), f"{folder}/")
            return f"firmware {result.line()}", f"{folder}/"
        return job

    def instructions():
        counted = tuple(target for target in TARGETS
                        if not missing(TARGET_TOOLS.get(target, ()))
                        and (TARGETS[target].emulated or not missing(("valgrind",))))
        # the counts beside the paper's Table 2 are the paper's law's (its program, sized by
        # its own plan); with that law the firmware stages' verified builds are counted, else
        # the paper law's verification harness alone is built per target (the report shows
        # no code size)
        paper_plan = work["plan"] if work["plan"].adaptation == "paper" else propose_plan(
            ARM, work["scenario"].options, adaptation="paper")
        built = {target: out / "firmware" / target for target in counted
                 if paper_plan is work["plan"] and stages.status(f"firmware {target}") == "passed"}
        sizes = benchmark_size(2, 1, counted, out / "bench", paper_plan, folders=built,
                               code_size=False)
        write_json(out / "bench.json", {"sizes": [asdict(sizes)], "adaptation": "paper"})
        figures = ", ".join(f"{target} {value[0]:,.0f}"
                            for target, value in sizes.instructions.items())
        return (f"instructions per control step of the {LAW_NAMES['paper']} ({figures})",
                f"{out}/bench.json")

    def hil_run():
        hil_args = hil.build_parser_namespace(out=out / "hil", plan=out / "plan.json",
                                              firmware=out / "firmware" / "host", no_plots=False,
                                              adaptation=adaptation)
        status = hil.run(hil_args)
        if status != EXIT_OK:
            raise StageFailed(f"exit status {status}", f"{out}/hil/")
        summary = json.loads((out / "hil" / "summary.json").read_text())
        return (f"HIL over vcan ({summary.get('steps')} steps, torque identical to fixed "
                f"point: {summary.get('torque_identical_to_fixed_point')})", f"{out}/hil/")

    def faults():
        where = out / "campaigns" / FAULT_CAMPAIGN.stem
        status = campaign.run(campaign.build_namespace(FAULT_CAMPAIGN, where,
                                                       adaptation=adaptation))
        if status != EXIT_OK:
            raise StageFailed(f"exit status {status}", f"{where}/summary.json")
        summary = json.loads((where / "summary.json").read_text())
        diverged = sum(g.get("columns", {}).get("diverged", 0) or 0
                       for g in summary["groups"].values())
        return (f"fault-injection campaign ({summary['finished']} cases, every outcome as "
                f"expected; the arm diverged in {diverged}: see the report's verdict)",
                f"{where}/")

    plan_stage = "scaling plan"
    plan_needs = (plan_stage, "fixed-point loop")
    todo = [
        Stage("float closed loops", "paper-metrics", float_loops),
        Stage(plan_stage, "scaling-plan", scaling_plan),
        Stage("fixed-point loop", "saturations", fixed_loop, needs=(plan_stage,)),
        *[Stage(f"firmware {target}", "bit-exactness-per-target", firmware(target),
                TARGET_TOOLS.get(target, ("gcc", "make")), plan_needs) for target in TARGETS],
        Stage("instructions per control step", "instructions-per-step", instructions,
              ("gcc", "make"), (plan_stage,)),
        Stage("HIL over vcan", "bus-load-and-latency", hil_run, bus_tools(), (plan_stage,)),
        Stage("fault-injection campaign", "fault-injection-and-campaigns", faults,
              bus_tools()),
    ]
    with tqdm(total=len(todo) + 1, desc="demo", unit="stage", disable=None) as bar:
        for stage in todo:
            stages.run(stage, bar)
        for record in stages.records:
            if record.name.startswith("firmware ") and record.status == "skipped":
                verified.append({"target": record.name.removeprefix("firmware "), "ok": None,
                                 "skipped": record.detail})
        write_json(out / "verify.json", {"targets": verified})
        began = time.perf_counter()
        try:
            html_path, md_path = write_report(out)
        except ReportError as exc:
            tqdm.write(f"[demo] stage 'report' failed: {exc} (see {out}/)")
            return EXIT_FAILED
        bar.update()
    tqdm.write(f"[demo] report: {time.perf_counter() - began:.1f} s, {html_path} and {md_path}")
    counts = stages.counts()
    verdict = demo_verdict(load_results(out))
    print(f"[demo] done in {time.perf_counter() - stages.started:.1f} s: stages "
          f"{', '.join(f'{count} {status}' for status, count in counts.items())}; "
          f"report verdict {verdict.text.replace('**', '')} (at the top of {html_path})")
    return exit_status(verdict, stages.records)


def exit_status(verdict, records: list[StageRecord] = ()) -> int:
    """The demo's exit status follows its verdict (health, not completion): 1 when a stage
    failed or was skipped or a health line is red (diverged, saturated, not bit-exact, a
    failing check), 0 otherwise. Every red and amber line is printed last, so the reason for
    the status is what the user reads."""
    for record in records:
        if record.status != "passed":
            print(f"[demo] {record.status}: stage '{record.name}': {record.detail}")
    for what, cell, _ in verdict.red:
        print(f"[demo] unhealthy: {what}: {cell.text}")
    for what, cell, _ in verdict.amber:
        print(f"[demo] warning: {what}: {cell.text}")
    failed = verdict.counts["failed"] or verdict.counts["skipped"] or verdict.red
    if failed:
        print(f"[demo] exit 1: the verdict is {verdict.headline} "
              f"({verdict.counts['failed']} stage(s) failed, {verdict.counts['skipped']} "
              f"skipped, {len(verdict.red)} red line(s) above)")
    return EXIT_FAILED if failed else EXIT_OK
