"""The whole pipeline as a user meets it, one line per finished stage.

Stages: the paper's four float closed loops (Section 5); the scaling plan; the adaptive
controller in 32-bit integers against the float loop; the firmware generated, built and
verified bit-exact on every target whose toolchain is present (host, i386, cortex-m4); the
instructions per control step on each target (callgrind, the Cortex-M4 emulator); the
HIL closed loop over vcan (lockstep, in a User-Mode Linux guest where the kernel has no CAN);
the CI-size fault-injection campaign over vcan (campaigns/faults-small.toml: every fault kind,
its outcome against the written-down expectation); the report (OUT/report.html,
self-contained, and OUT/report.md). Each
stage prints what it did, how long it took and where its files are; a failing stage names
itself, the cause and the file to look at. Re-running reuses what is still valid (the UML
cache, an unchanged firmware build).

examples:
  flexarm demo --out out/demo
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from codegen.bench import benchmark_size
from codegen.build import BuildError
from codegen.generate import generate
from codegen.targets import TARGETS
from codegen.verify import verify_folder
from reference.cases import Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.controller import ProgramController, scenario_constants
from reference.fixed.plan import propose_plan

from ..report import ReportError, write_report
from ..results import write_json
from . import campaign, hil, simulate
from .main import EXIT_FAILED, EXIT_OK

HELP = "run the whole pipeline on the paper's arm and write a report"

#: the compiler each target needs
TOOLCHAINS = {name: target.cc for name, target in TARGETS.items()}
#: the fault-injection campaign the demo runs (CI size)
FAULT_CAMPAIGN = Path(__file__).resolve().parents[2] / "campaigns" / "faults-small.toml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="output folder (default: %(default)s)")


class Stages:
    """Prints one line per finished stage and remembers the failure, if any."""

    def __init__(self):
        self.started = time.perf_counter()

    def done(self, name: str, began: float, where: str) -> None:
        print(f"[demo] {name}: {time.perf_counter() - began:.1f} s, {where}", flush=True)

    def failed(self, name: str, cause: str, where: str) -> int:
        print(f"[demo] stage '{name}' failed: {cause} (see {where})", flush=True)
        return EXIT_FAILED


def run(args) -> int:
    out: Path = args.out
    stages = Stages()

    began = time.perf_counter()
    # the integer program is the paper's law: its float reference must be the same law
    status = simulate.run(simulate.build_namespace(out=out / "float", case="all",
                                                   no_plots=False, adaptation="paper"))
    if status != EXIT_OK:
        return stages.failed("float closed loops", "a case diverged", f"{out}/float/summary.json")
    stages.done("float closed loops (4 cases)", began, f"{out}/float/")

    began = time.perf_counter()
    scenario = Scenario.load()
    plan = propose_plan()
    plan.save(out / "plan.json")
    stages.done(f"scaling plan ({len(plan.entries)} signals)", began, f"{out}/plan.json")

    began = time.perf_counter()
    controller = ProgramController(scenario, FixedBackend(plan.fracs()))
    record = scenario.run(controller)
    fixed = record.arrays()
    floating = np.load(out / "float" / "adaptive.npz")
    deviation_mm = 1000 * float(np.max(np.abs(fixed["p"] - floating["p"])))
    stages.done(f"fixed-point loop (max deviation from float {deviation_mm:.5f} mm, "
                f"{controller.backend.sat.total()} saturations)", began, f"{out}/fixed/")
    (out / "fixed").mkdir(parents=True, exist_ok=True)
    np.savez(out / "fixed" / "adaptive.npz", **fixed)
    write_json(out / "fixed" / "saturation.json", {"total": controller.backend.sat.total(),
                                                   "sites": controller.backend.sat.as_dict()})

    io = controller.io
    verified = []
    for target in TARGETS:
        if shutil.which(TOOLCHAINS.get(target, "gcc")) is None:
            print(f"[demo] {target}: skipped, {TOOLCHAINS[target]} is not installed")
            verified.append({"target": target, "ok": None,
                             "skipped": f"{TOOLCHAINS[target]} is not installed"})
            write_json(out / "verify.json", {"targets": verified})
            continue
        began = time.perf_counter()
        folder = out / "firmware" / target
        intermediate = generate("paper-two-link", target, folder, plan)
        try:
            result = verify_folder(folder, intermediate, TARGETS[target],
                                   scenario_constants(scenario), plan.fracs(),
                                   io.q_sensor, io.delta_sensor, io.setpoint)
        except BuildError as exc:
            return stages.failed(f"build {target}", str(exc).splitlines()[0], f"{folder}/")
        verified.append({"target": target, "ok": result.ok, "compared": result.compared,
                         "steps": result.steps, "saturations": result.saturations,
                         "line": result.line()})
        write_json(out / "verify.json", {"targets": verified})
        if not result.ok:
            return stages.failed(f"verify {target}", result.line(), f"{folder}/")
        stages.done(f"firmware {result.line()}", began, f"{folder}/")

    began = time.perf_counter()
    counted = tuple(target for target in TARGETS
                    if shutil.which(TOOLCHAINS[target]) and
                    (TARGETS[target].emulated or shutil.which("valgrind")))
    sizes = benchmark_size(2, 1, counted, out / "bench", plan)
    write_json(out / "bench.json", {"sizes": [asdict(sizes)]})
    figures = ", ".join(f"{target} {value[0]:,.0f}" for target, value in sizes.instructions.items())
    stages.done(f"instructions per control step ({figures})", began, f"{out}/bench.json")

    began = time.perf_counter()
    hil_args = hil.build_parser_namespace(out=out / "hil", plan=out / "plan.json",
                                          firmware=out / "firmware" / "host", no_plots=False)
    status = hil.run(hil_args)
    if status != EXIT_OK:
        return stages.failed("HIL over vcan", f"exit status {status}", f"{out}/hil/")
    hil_summary = json.loads((out / "hil" / "summary.json").read_text())
    stages.done(f"HIL over vcan ({hil_summary.get('steps')} steps, torque identical to fixed "
                f"point: {hil_summary.get('torque_identical_to_fixed_point')})", began,
                f"{out}/hil/")

    began = time.perf_counter()
    where = out / "campaigns" / FAULT_CAMPAIGN.stem
    status = campaign.run(campaign.build_namespace(FAULT_CAMPAIGN, where))
    if status != EXIT_OK:
        return stages.failed("fault-injection campaign", f"exit status {status}",
                             f"{where}/summary.json")
    summary = json.loads((where / "summary.json").read_text())
    stages.done(f"fault-injection campaign ({summary['finished']} cases, every check holds)",
                began, f"{where}/")

    began = time.perf_counter()
    try:
        html_path, md_path = write_report(out)
    except ReportError as exc:
        return stages.failed("report", str(exc), f"{out}/")
    stages.done("report", began, f"{html_path} and {md_path}")
    print(f"[demo] done in {time.perf_counter() - stages.started:.1f} s: {out}/")
    return EXIT_OK
