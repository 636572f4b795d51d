"""Run the paper's closed loops (Section 5) in float64 and report them beside the paper.

For each case, prints max |e_x|, |e_y| over 0-4 s in % of the path radius and the
fictitious-joint oscillation (half peak-to-peak, mrad) over 4-6 s and 5-6 s, and writes
OUT/<case>.npz (t, p, pd, eps, q, tau; theta for adaptive), OUT/<case>.png (Figs. 4-7 style),
OUT/paths.png and OUT/summary.json. A diverging run stops with a message naming the time and
the quantity, still writes what it has, and makes the exit code 1.

examples:
  flexarm simulate --case all --out out/sim
  flexarm simulate --case adaptive --sensor-quantum 3.834951969714103e-04 --out out/14bit
  flexarm simulate --case adaptive --adaptation paper --out out/paper-law  # (4.1)-(4.8)
  flexarm simulate --case adaptive --regressor printed --out out/printed   # diverges (erratum 6)
  flexarm simulate --case composite --poles printed --out out/poles        # diverges (erratum 1)
  flexarm simulate --arm three-link-two-flexible --case composite --out out/3link
  flexarm simulate --case adaptive --arith fixed --out out/fixed     # 32-bit integer program
  flexarm simulate --case adaptive --arith fixed --plan plan.json --out out/fixed
  flexarm simulate --case adaptive --lose 1.0:2 --out out/lost   # 2 control steps lost at 1 s

The adaptive case runs the shipped mode by default (``--adaptation physical``: the composite law
on the bulk model computed on line from the measured state, corrected by a slow estimate of
payload, stiffness, damping and bias, under a supervisor; reference/controllers/physical/);
``--adaptation paper`` runs the paper's RLSE law (4.1)-(4.8). With ``--case all`` and the
shipped mode, the paper's law runs too, as ``adaptive-paper`` (OUT/adaptive-paper.npz), so the
table shows both.

With --arith fixed the adaptive case runs the firmware's integer program (reference/fixed) with
the sensors quantised as the CAN frames carry them; it also writes OUT/saturation.json
(saturations per operation site), OUT/plan.json (the scaling plan used) and OUT/io.npz (every
step's integer inputs and outputs, for comparing generated firmware against). The integer
program is the shipped mode's by default too (the composite law on the bulk model computed on
line, with the integer estimator and supervisor: reference/fixed/physical); --adaptation
nominal runs the same law without its estimator, --adaptation paper the paper's law in
integers (reference/fixed/program.py).

--lose T:COUNT (repeatable) loses COUNT control steps from time T (no bus needed): the
controller is not called there and the plant holds the last torque, as when CAN frames are
lost; the adaptive controller (float or fixed) bridges the gap with its gap guard.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from reference.cases import ADAPTATIONS, CASES, START_CHOICES, Options, Scenario
from reference.controllers.adaptive import REGRESSOR_CHOICES
from reference.controllers.composite import EPS_BAR_CHOICES
from reference.controllers.gains import POLE_CHOICES
from reference.fixed.backend import FixedBackend
from reference.fixed.plan import (
    ScalingPlan,
    law_of,
    program_controller,
    propose_plan,
)
from reference.metrics import PAPER_TRACKING, paper_metrics
from reference.plant import SensorModel
from reference.trajectory import PROFILES

from .. import plots
from ..results import save_run, write_json
from .main import EXIT_FAILED, EXIT_OK, UserError, output_folder

HELP = "run the float closed loops of the paper's cases and compare with its figures"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arm", default="paper-two-link",
                        help="shipped arm name or path to an arm TOML (default: %(default)s)")
    parser.add_argument("--case", default="all", choices=(*CASES, "all"),
                        help="which controller to run (default: %(default)s)")
    parser.add_argument("--profile", default="trapezoidal", choices=PROFILES,
                        help="speed profile along the circle (default: %(default)s, the paper's)")
    parser.add_argument("--regressor", default="zoh", choices=REGRESSOR_CHOICES,
                        help="adaptive RLSE regressor: zoh-consistent or as printed "
                             "(default: %(default)s; erratum 6)")
    parser.add_argument("--adaptation", default=None, choices=(*ADAPTATIONS, "nominal"),
                        help="adaptive case: physical (the shipped mode) or paper (the RLSE law "
                             "(4.1)-(4.8)); with --arith fixed also nominal (the shipped "
                             "mode's law without its estimator); default: physical (with "
                             "--arith fixed and --plan: the plan's law)")
    parser.add_argument("--poles", default="formula", choices=POLE_CHOICES,
                        help="pole locations from s = -20/-60 or the printed decimals "
                             "(default: %(default)s; erratum 1)")
    parser.add_argument("--eps-bar", default="printed", choices=EPS_BAR_CHOICES,
                        help="composite (3.14): eps_bar held over three samples as printed, or "
                             "the stored values (default: %(default)s; erratum 5)")
    parser.add_argument("--start", default="own", choices=START_CHOICES,
                        help="own: each case at rest in the equilibrium its law holds at p^d(0) "
                             "(collocated: joints at the rigid IK, link sagging); endpoint: "
                             "every case with the end-point on the path (default: %(default)s)")
    parser.add_argument("--sensor-quantum", type=float, default=0.0, metavar="RAD",
                        help="quantise sensed angles to this step (default: ideal)")
    parser.add_argument("--sensor-noise", type=float, default=0.0, metavar="RAD",
                        help="Gaussian noise on sensed angles, standard deviation")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    parser.add_argument("--arith", default="float", choices=("float", "fixed"),
                        help="float64 controllers, or the adaptive controller in Q-format "
                             "integers (default: %(default)s)")
    parser.add_argument("--plan", type=Path, default=None,
                        help="scaling plan JSON for --arith fixed (default: propose one now)")
    parser.add_argument("--bits", type=int, default=32,
                        help="word length for --arith fixed without --plan (default: 32)")
    parser.add_argument("--lose", action="append", default=[], metavar="T:COUNT",
                        help="lose COUNT control steps from time T s (the plant holds the "
                             "torque); repeatable, e.g. --lose 1.0:2")
    parser.add_argument("--out", type=Path, default=Path("out/simulate"), metavar="DIR",
                        help="output folder (default: %(default)s)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figures")


def fixed_adaptation(args) -> str:
    """The integer program to run with --arith fixed: --adaptation, else the --plan's law, else
    physical (the shipped mode)."""
    path = getattr(args, "plan", None)
    return law_of(ScalingPlan.load(path) if path is not None else None,
                  getattr(args, "adaptation", None))


def adaptation_from_args(args) -> str:
    """The float adaptive law to run: the shipped one unless --adaptation paper; with --arith
    fixed, the float law the integer program follows."""
    adaptation = getattr(args, "adaptation", None)
    if getattr(args, "arith", "float") == "fixed":
        return "paper" if fixed_adaptation(args) == "paper" else "physical"
    if adaptation == "nominal":
        raise UserError("--adaptation nominal: the integer program only (--arith fixed)")
    return adaptation or ADAPTATIONS[0]


def scenario_from_args(args) -> Scenario:
    adaptation = adaptation_from_args(args)
    try:
        sensors = SensorModel(args.sensor_quantum, args.sensor_noise, args.seed)
        options = Options(profile=args.profile, regressor=args.regressor, poles=args.poles,
                          eps_bar=args.eps_bar, sensors=sensors, adaptation=adaptation,
                          start=args.start)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    return Scenario.load(args.arm, **options.__dict__)


def lost_samples(specs: list[str], period: float, samples: int) -> list[int]:
    """The sample indices that ``--lose T:COUNT`` options lose; a bad one is a UserError."""
    lost: set[int] = set()
    for spec in specs:
        time_text, _, count_text = spec.partition(":")
        try:
            start, count = float(time_text), int(count_text or "1")
        except ValueError:
            raise UserError(f"--lose {spec!r}: expected T:COUNT, e.g. 1.0:2") from None
        first = int(round(start / period))
        if not 0 < first < samples or count < 1 or first + count > samples:
            raise UserError(f"--lose {spec!r}: the steps lost must lie within the run "
                            f"(0 < T, COUNT >= 1, up to sample {samples - 1})")
        lost.update(range(first, first + count))
    return sorted(lost)


PAPER_LAW = "adaptive-paper"


def format_row(case: str, metrics: dict) -> str:
    paper = PAPER_TRACKING.get("adaptive" if case == PAPER_LAW else case)
    paper_text = f"{paper[0]:5.1f} / {paper[1]:4.1f}" if paper else "      -     "
    return (f"{case:18s} {metrics['max_ex_percent']:8.2f} {metrics['max_ey_percent']:8.2f}"
            f"   {paper_text}   {metrics['oscillation_4_6_mrad']:8.3f} "
            f"{metrics['oscillation_5_6_mrad']:8.3f}")


HEADER = (f"{'case':18s} {'ex %':>8s} {'ey %':>8s}   {'paper ex/ey':>12s}   "
          f"{'osc4-6':>8s} {'osc5-6':>8s}  (mrad)")


def run(args) -> int:
    scenario = scenario_from_args(args)
    cases = CASES if args.case == "all" else (args.case,)
    out: Path = output_folder(args.out)
    radius = scenario.arm.path.radius
    summary = {"arm": scenario.arm.name, "options": _options_dict(scenario.options),
               "cases": {}}
    runs, failed = {}, False
    samples = int(round(scenario.options.duration / scenario.options.period)) + 1
    lost = lost_samples(args.lose, scenario.options.period, samples)
    if lost:
        summary["lost_steps"] = lost
    if args.arith == "fixed":
        if args.case not in ("adaptive", "all"):
            raise UserError("--arith fixed applies to the adaptive case only")
        cases = ("adaptive",)
        fixed = fixed_controller(scenario, args, out)
    runs_to_do = [(case, scenario, case) for case in cases]
    if args.case == "all" and scenario.options.adaptation != "paper":
        paper_law = Scenario(scenario.arm, replace(scenario.options, adaptation="paper"))
        runs_to_do.append((PAPER_LAW, paper_law, "adaptive"))
    print(f"{scenario.arm.name}, radius {radius} m, tracking over 0-4 s in % of radius")
    print(HEADER, flush=True)
    cases_bar = tqdm(total=len(runs_to_do), desc="cases", unit="case", disable=None)
    for case, case_scenario, controller_case in runs_to_do:
        controller = (fixed if args.arith == "fixed"
                      else case_scenario.make_controller(controller_case))
        samples = int(round(scenario.options.duration / scenario.options.period)) + 1
        started = time.perf_counter()
        with tqdm(total=samples, desc=case, unit="step", leave=False, disable=None) as bar:
            record = case_scenario.run(controller, progress=lambda _i: bar.update(),
                                       lost_steps=lost)
        elapsed = time.perf_counter() - started
        arrays = record.arrays()
        save_run(out / f"{case}.npz", arrays)
        metrics = paper_metrics(arrays["t"], arrays["p"], arrays["pd"], arrays["eps"], radius)
        entry = {"status": "ok", **metrics, "samples": len(arrays["t"]),
                 "seconds": round(elapsed, 3),
                 "paper_tracking_percent": PAPER_TRACKING.get(controller_case)}
        if controller_case == "adaptive":
            entry["adaptation"] = (fixed_adaptation(args) if args.arith == "fixed"
                                   else case_scenario.options.adaptation)
        if hasattr(controller, "supervisor"):
            entry["estimate"] = dict(zip(controller.model.layout.names(),
                                         np.round(controller.estimator.theta, 4).tolist(),
                                         strict=True))
            entry["samples_on_estimate"] = controller.supervisor.samples_on_estimate
        if hasattr(controller, "rlse"):
            entry["rlse_resets"] = controller.rlse.resets
        if args.arith == "fixed":
            entry.update(arith="fixed", bits=controller.backend.bits,
                         saturations=controller.backend.sat.total(),
                         **{name: getattr(controller.state, name)
                            for name in ("rlse_resets", "inversion_faults", "model_faults",
                                         "gain_faults") if hasattr(controller.state, name)})
            write_json(out / "saturation.json", {
                "total": controller.backend.sat.total(),
                "sites": controller.backend.sat.as_dict()})
            np.savez(out / "io.npz", **controller.io.arrays())
        if record.error is not None:
            failed = True
            entry.update(status="diverged", message=str(record.error),
                         diverged_at=record.error.time, quantity=record.error.quantity)
            tqdm.write(f"{case}: {record.error} (kept {len(arrays['t'])} samples)")
        summary["cases"][case] = entry
        runs[case] = arrays
        tqdm.write(format_row(case, metrics))
        if not args.no_plots:
            plots.plot_run(arrays, radius, case, out / f"{case}.png")
        write_json(out / "summary.json", summary)
        cases_bar.update()
    cases_bar.close()
    if not args.no_plots:
        plots.plot_paths(runs, out / "paths.png")
    print(f"wrote {out}/")
    return EXIT_FAILED if failed else EXIT_OK


def fixed_controller(scenario: Scenario, args, out: Path):
    """The integer adaptive program with the given or a freshly proposed scaling plan."""
    adaptation = fixed_adaptation(args)
    if args.plan is not None:
        plan = ScalingPlan.load(args.plan)
        plan.check_arm(scenario.arm)
    else:
        print("proposing a scaling plan (float program over the planner's scenarios) ...")
        plan = propose_plan(args.arm, scenario.options, bits=args.bits, adaptation=adaptation)
    plan.save(out / "plan.json")
    controller_class = program_controller(adaptation)
    return controller_class(scenario, FixedBackend(plan.fracs(), bits=plan.bits))


def _options_dict(options: Options) -> dict:
    data = dict(options.__dict__)
    data["sensors"] = dict(options.sensors.__dict__)
    return data


def build_namespace(**overrides) -> argparse.Namespace:
    """The arguments of ``flexarm simulate`` with their defaults, for other commands to reuse."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    required = ["--out", str(overrides.pop("out"))]
    args = parser.parse_args(required)
    for key, value in overrides.items():
        setattr(args, key, value)
    return args
