"""``flexarm hil --bench``: lockstep steps per second over the bus (recorded inputs, then the closed
loop with the plant) and real-time latency, printed, never asserted.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from codegen.protocol import (
    PERIOD_S,
)
from reference.cases import Scenario

from .comparison import compare_torque_words, fixed_point_reference
from .errors import HilError
from .model import FirmwareModel
from .result import SessionResult
from .run import run_session
from .sources import ClosedLoopPlant, RecordedInputs
from .wire import WireFormat

WARM_UP_STEPS = 100  # bench: steps of the throwaway run before the measured ones


def bench_hil(firmware_folder: Path, out_dir: Path, *, channel: str = "vcan0",
              steps: int | None = None, realtime_steps: int = 400,
              scenario: Scenario | None = None, plan=None,
              echo: Callable[[str], None] = print) -> dict:
    """Lockstep steps per second over the bus and real-time latency; prints and returns them.

    Needs ``channel`` here (run it inside the UML guest where the kernel has no CAN:
    ``hil.cli.hil.bench`` does).  After a throwaway run of ``WARM_UP_STEPS``, three runs
    against the firmware in ``firmware_folder``:
    (1) the 1,201 recorded inputs of the fixed-point closed loop replayed in lockstep (the bus,
    the firmware and the tester's framing, decoding and logging; goal >= 1,000 steps/s);
    (2) the lockstep closed loop with the Python plant, then with the compiled one
    (``hil.plant_c``: the same bits; the Python plant again where it cannot be built), side by
    side in the same run, then as a campaign's ``hil`` case does it (the compiled plant, the
    tester's model running the plan's integer program every step); (3) ``realtime_steps`` of
    the real-time mode (latency, send jitter,
    deadline misses).  ``steps`` shortens (1) and (2).  Figures are
    never asserted.
    """
    from reference.fixed.plan import ScalingPlan

    wire = WireFormat.of_firmware(firmware_folder)
    scenario = scenario or Scenario.load()
    plan = plan or ScalingPlan.load(Path(firmware_folder) / "plan.json")
    executable = Path(firmware_folder) / "build" / "firmware"
    _, io = fixed_point_reference(scenario, plan, steps)
    arrays = io.arrays()
    figures: dict = {}
    # a short throwaway run first: the first processes started in a fresh guest are slower
    _bench_check(run_session(RecordedInputs(arrays["q_sensor"][:WARM_UP_STEPS],
                                            arrays["delta_sensor"][:WARM_UP_STEPS],
                                            arrays["setpoint"][:WARM_UP_STEPS]),
                             wire, executable, Path(out_dir) / "warm-up", channel=channel))
    replay = run_session(RecordedInputs(arrays["q_sensor"], arrays["delta_sensor"],
                                        arrays["setpoint"]),
                         wire, executable, Path(out_dir) / "exchange", channel=channel)
    _bench_check(replay)
    same = compare_torque_words(replay.torque_words, arrays["torque"])
    figures["exchange"] = {"steps": replay.steps_done, "seconds": replay.elapsed_s,
                           "steps_per_s": replay.steps_per_s,
                           "tester_cpu_us_per_step": _cpu_us(replay),
                           "latency_s": replay.latency_figures(),
                           "io_calls_per_step": replay.io_calls_per_step(),
                           "usage": replay.usage,
                           "identical": same["torque_identical_to_fixed_point"]}
    echo(f"lockstep exchange over {channel} (recorded inputs, no plant): {replay.steps_done} "
         f"steps in {replay.elapsed_s:.3f} s = {replay.steps_per_s:,.0f} steps/s "
         f"(goal >= 1,000); round trip median "
         f"{1e6 * figures['exchange']['latency_s']['median']:.0f} us; system calls per step "
         f"{_io_calls(replay)}; the tester's CPU {_cpu_us(replay):,.0f} us a step "
         f"({_usage(replay)}); torques "
         f"identical: {figures['exchange']['identical']}")
    for key, python_plant in (("closed_loop_python", True), ("closed_loop", False)):
        source = ClosedLoopPlant(scenario, wire, steps, python_plant=python_plant)
        label = "the Python plant" if source.plant.stepper is None else \
            "the compiled plant (hil/plant_c, the same bits)"
        closed = run_session(source, wire, executable, Path(out_dir) / key.replace("_", "-"),
                             channel=channel)
        _bench_check(closed)
        plant_share = _plant_seconds(scenario, wire, closed.torque_words, python_plant)
        figures[key] = {"steps": closed.steps_done, "seconds": closed.elapsed_s,
                        "steps_per_s": closed.steps_per_s, "plant": label,
                        "tester_cpu_us_per_step": _cpu_us(closed),
                        "plant_seconds": plant_share,
                        "io_calls_per_step": closed.io_calls_per_step(),
                        "usage": closed.usage,
                        "load_average": os.getloadavg()[0]}
        echo(f"lockstep closed loop with {label}: {closed.steps_done} steps in "
             f"{closed.elapsed_s:.3f} s = {closed.steps_per_s:,.0f} steps/s (goal >= 2,000; "
             f"the plant side alone: {plant_share:.3f} s, "
             f"{closed.steps_done / plant_share:,.0f} steps/s; the tester's CPU "
             f"{_cpu_us(closed):,.0f} us a step: {_usage(closed)}); load average here "
             f"{figures[key]['load_average']:.2f}")
    # a campaign's hil case: the same loop with the tester's firmware model running the
    # plan's integer program every step on the firmware core where it loads, as
    # hil.bus_campaign does (FirmwareModel.on_core)
    model, core = FirmwareModel.on_core(firmware_folder, wire.protocol, scenario, plan)
    program = "the firmware core" if core is not None else "the Python integer program"
    modelled = run_session(ClosedLoopPlant(scenario, wire, steps), wire, executable,
                           Path(out_dir) / "closed-loop-model", channel=channel, model=model)
    _bench_check(modelled)
    predicted = [tuple(e.torque) for e in modelled.expected if e is not None]
    as_model = predicted == [tuple(int(w) for w in row) for row in modelled.torque_words]
    figures["closed_loop_model"] = {"steps": modelled.steps_done,
                                    "seconds": modelled.elapsed_s,
                                    "steps_per_s": modelled.steps_per_s,
                                    "torques_as_the_model": as_model,
                                    "model_program": program,
                                    "tester_cpu_us_per_step": _cpu_us(modelled),
                                    "usage": modelled.usage,
                                    "load_average": os.getloadavg()[0]}
    echo(f"lockstep closed loop as a campaign's hil case (the compiled plant, the tester's "
         f"model running {program} every step): {modelled.steps_done} steps in "
         f"{modelled.elapsed_s:.3f} s = {modelled.steps_per_s:,.0f} steps/s (goal >= 2,000; "
         f"the tester's CPU {_cpu_us(modelled):,.0f} us a step: {_usage(modelled)}); "
         f"torques as the model predicted: {as_model}; load average here "
         f"{figures['closed_loop_model']['load_average']:.2f}")
    realtime = run_session(ClosedLoopPlant(scenario, wire, steps=realtime_steps), wire,
                           executable, Path(out_dir) / "realtime", mode="realtime",
                           channel=channel)
    if realtime.error_kind not in (None, "diverged"):
        _bench_check(realtime)
    lat, jit = realtime.latency_figures(), realtime.lateness_figures()
    stopped = realtime.firmware.get("stopped", {})
    figures["realtime"] = {"steps": realtime.steps_done, "latency_s": lat,
                           "send_jitter_s": jit, "deadline_misses": realtime.deadline_misses,
                           "schedule_slips": realtime.schedule_slips,
                           "safe_entries": int(stopped.get("safe_entries", 0)),
                           "firmware_overruns": int(stopped.get("overruns", 0)),
                           "outcome": realtime.error or "ran to the end"}
    echo(f"real time, T = {1e3 * PERIOD_S:g} ms, {realtime.steps_done} of {realtime_steps} "
         f"steps: latency min/median/p99/max {_us(lat)} us; send jitter {_us(jit)} us; "
         f"deadline misses {realtime.deadline_misses}, plant slips "
         f"{realtime.schedule_slips}, firmware overruns {stopped.get('overruns', '-')}, "
         f"safe-state entries {stopped.get('safe_entries', '-')}; "
         f"{figures['realtime']['outcome']}")
    return figures


def _cpu_us(result: SessionResult) -> float:
    """The tester's CPU per step (``time.process_time`` over the steps, in this kernel's
    accounting: the guest's, inside User-Mode Linux)."""
    return 1e6 * result.cpu_s / max(result.steps_done, 1)


def _usage(result: SessionResult) -> str:
    """The tester's getrusage per step: user / system CPU (us), page faults, switches."""
    u, steps = result.usage, max(result.steps_done, 1)
    if not u:
        return "-"
    return (f"user {1e6 * u['user_s'] / steps:,.0f} us + system {1e6 * u['system_s'] / steps:,.0f}"
            f" us, page faults {(u['minor_faults'] + u['major_faults']) / steps:.2f}, context "
            f"switches {u['voluntary_switches'] / steps:.2f} voluntary "
            f"{u['involuntary_switches'] / steps:.2f} involuntary a step")


def _io_calls(result: SessionResult) -> str:
    calls = result.io_calls_per_step()
    return f"{calls['plant']:g} (plant side), {calls['firmware']} (firmware)"


def _us(figures: dict | None) -> str:
    if not figures:
        return "-"
    return "/".join(f"{1e6 * figures[k]:.0f}" for k in ("min", "median", "p99", "max"))


def _bench_check(result: SessionResult) -> None:
    if result.error is not None:
        raise HilError(f"benchmark run in {result.out_dir} failed: {result.error}")


def _plant_seconds(scenario: Scenario, wire: WireFormat, torque_words: np.ndarray,
                   python_plant: bool) -> float:
    """The plant side's own time (sensors, set points, integration) for the same torque
    sequence, without the bus."""
    plant = ClosedLoopPlant(scenario, wire, steps=len(torque_words), python_plant=python_plant)
    started = time.perf_counter()
    for i, row in enumerate(torque_words):
        plant.inputs(i)
        plant.apply(i, row)
    return time.perf_counter() - started
