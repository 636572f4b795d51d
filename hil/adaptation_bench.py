"""The adaptation table: the shipped mode, the paper's law and the composite law on a few named
plants and sensors (``flexarm bench --suite adaptation``; figures printed, never asserted).

Each case is one 6 s float closed loop of the paper arm (or the three-link arm) against a
perturbed plant (the campaign's ``plant_arm``: payload at the tip, Ks scaled, Kd set) with the
given encoder quantum; the table gives max |e_x|, |e_y| over 0-4 s in % of the radius, or the
time a run diverged, and, for the shipped mode, the final estimate and how long the supervisor
let it act.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from reference.arm import load_arm
from reference.cases import Options, Scenario
from reference.dynamics import ArmDynamics
from reference.loop import run_closed_loop
from reference.metrics import tracking_error_percent
from reference.plant import SensorModel

from .campaign import plant_arm

BITS_14 = 2 * math.pi / 2**14
BITS_12 = 2 * math.pi / 2**12
LAWS = ("physical", "paper", "composite")


@dataclass(frozen=True)
class BenchCase:
    """One plant and sensor set."""

    name: str
    arm: str = "paper-two-link"
    payload: float = 0.0
    stiffness_scale: float = 1.0
    damping: float | None = None
    quantum: float = 0.0
    noise: float = 0.0


CASES = (
    BenchCase("nominal, ideal"),
    BenchCase("nominal, 14-bit", quantum=BITS_14),
    BenchCase("nominal, 12-bit", quantum=BITS_12),
    BenchCase("payload 2 kg", payload=2.0),
    BenchCase("payload 4 kg", payload=4.0),
    BenchCase("payload 4 kg, 14-bit", payload=4.0, quantum=BITS_14),
    BenchCase("Ks x0.5", stiffness_scale=0.5),
    BenchCase("Ks x1.5", stiffness_scale=1.5),
    BenchCase("Ks x0.5, 14-bit", stiffness_scale=0.5, quantum=BITS_14),
    BenchCase("4 kg, Ks x0.5, Kd 2, 12-bit, noise 1e-4", payload=4.0, stiffness_scale=0.5,
              damping=2.0, quantum=BITS_12, noise=1e-4),
    BenchCase("three-link", arm="three-link-two-flexible"),
    BenchCase("three-link, 12-bit", arm="three-link-two-flexible", quantum=BITS_12),
)


def run_case(case: BenchCase, law: str) -> dict:
    """One closed loop of ``law`` on ``case``; its figures."""
    arm = load_arm(case.arm)
    sensors = SensorModel(case.quantum, case.noise, 0)
    adaptation = "paper" if law == "paper" else "physical"
    scenario = Scenario(arm, Options(sensors=sensors, adaptation=adaptation))
    controller = scenario.make_controller("composite" if law == "composite" else "adaptive")
    plant = ArmDynamics(plant_arm(arm, {"payload": case.payload,
                                        "stiffness_scale": case.stiffness_scale,
                                        "damping": case.damping}))
    o = scenario.options
    started = time.perf_counter()
    record = run_closed_loop(plant, controller, scenario.path, o.duration, o.period, o.step,
                             sensors, arm.path.elbow, start=scenario.start_for(controller))
    a = record.arrays()
    ex, ey = tracking_error_percent(a["t"], a["p"], a["pd"], arm.path.radius)
    out = {"case": case.name, "law": law, "ex": ex, "ey": ey,
           "diverged_at": record.error.time if record.error else None,
           "seconds": time.perf_counter() - started}
    if hasattr(controller, "supervisor"):
        out["estimate"] = np.round(controller.estimator.theta, 3).tolist()
        out["on_estimate"] = controller.supervisor.samples_on_estimate / max(1, len(a["t"]))
    return out


def run_table(laws=LAWS, cases=CASES, workers: int = 2, progress=None) -> list[dict]:
    jobs = [(case, law) for case in cases for law in laws]
    with ProcessPoolExecutor(workers) as pool:
        results = []
        for result in pool.map(run_case, *zip(*jobs, strict=True)):
            results.append(result)
            if progress is not None:
                progress(result)
    return results


def format_table(results: list[dict], laws=LAWS) -> str:
    by_case: dict[str, dict[str, dict]] = {}
    for r in results:
        by_case.setdefault(r["case"], {})[r["law"]] = r

    def cell(r: dict | None) -> str:
        if r is None:
            return f"{'-':>15}"
        if r["diverged_at"] is not None:
            return f"{'DIV ' + format(r['diverged_at'], '.3f') + ' s':>15}"
        return f"{r['ex']:8.2f} {r['ey']:6.2f}"

    lines = ["max |e_x| |e_y| over 0-4 s, % of radius (6 s float closed loops)",
             f"{'case':42s}" + "".join(f"{law:>15s}" for law in laws) + "   shipped: on "
             "estimate, final estimate"]
    for name, row in by_case.items():
        shipped = row.get("physical")
        tail = (f"   {100 * shipped['on_estimate']:3.0f} %  {shipped['estimate']}"
                if shipped and "estimate" in shipped else "")
        lines.append(f"{name:42s}" + "".join(cell(row.get(law)) for law in laws) + tail)
    lines.append("estimate: [payload kg, Ks scale - 1 per fictitious joint, Kd change per "
                 "fictitious joint, bias N m per actual joint]")
    return "\n".join(lines)
