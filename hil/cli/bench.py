"""Benchmarks that print figures (never asserted): how long the closed loops take.

``float``: one 6 s closed loop per case of the paper arm, whole run and per control step, with
the controller's and the plant's share measured separately in the same run.
``firmware``: instructions per control step of the generated firmware on host and i386
(callgrind) and the bare-metal cores, Cortex-M0+, M4, M33 and RV32IMC (unicorn, each its own
core; mean and max, stack high-water mark, code size), for (n, m) = (2,1), (3,3), (5,3),
(6,6), beside the paper's Table 1 operation counts and Table 2 times; ``--duration S`` counts
the first S seconds of the (2,1) closed loop (a quicker figure; the plan stays the whole run's).
``fixed``: steps per second of the integer program (Python model of the firmware) of the
shipped law, then of the paper's, each replaying the 1,201 integer inputs of its closed loop
(``--duration S``: the first S seconds'):
its straight-line step (``reference.fixed.straight``, specialised once per plan before the
timed rounds, the cost printed) and the plain program, beside the float program on the same
inputs and the integer program with every operation done by ``qformat`` itself (no fast path),
the four interleaved every 25 steps in the same run so that their ratios hold under load (wall
clock and CPU seconds both printed).
``hil``: lockstep steps per second over vcan and the real-time mode's latency (not in
``all``: it boots a User-Mode Linux guest where the kernel has no CAN).
``tester``: the HIL tester's own CPU per lockstep step (``time.process_time``) without a bus,
against an in-process stand-in for the firmware (``hil/session/standin.py``), in the four loops
of ``hil``; runs here, no guest (not in ``all``).
``adaptation`` (not in ``all``: about 36 closed loops, minutes): the shipped adaptive mode, the
paper's law and the composite law on named plants and sensors (nominal, 12/14-bit encoders,
payload, Ks scaled, three-link), max |e_x| |e_y| per case (hil/adaptation_bench.py).
``campaign``: campaign cases per second on the local process pool and on a 2-worker Dask
LocalCluster (loopback), side by side.

examples:
  flexarm bench
  flexarm bench --suite float --repeat 3
  flexarm bench --suite firmware --targets cortex-m4 --sizes 2-1
  flexarm bench --suite adaptation
  flexarm bench --suite tester --repeat 3
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from dataclasses import asdict
from pathlib import Path

from codegen.targets import TARGETS
from reference.cases import CASES, Options, Scenario
from reference.fixed import qformat
from reference.fixed.backend import FixedBackend, FloatBackend
from reference.fixed.plan import propose_plan
from reference.fixed.straight import StraightLineProgram

from ..results import write_json
from .main import EXIT_OK, UserError

HELP = "print speed figures (closed-loop run time per case and per control step)"
SUITES = ("float", "fixed", "firmware", "campaign", "hil", "adaptation", "tester")
#: issue 16's goals for the (2,1) step: at most this many times the Cortex-M4's instructions
CORE_GOALS = {"cortex-m0plus": 3.0, "riscv32": 1.3}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", default="all", choices=(*SUITES, "all"),
                        help="which benchmark to run (default: %(default)s)")
    parser.add_argument("--arm", default="paper-two-link", help="arm name or TOML path")
    parser.add_argument("--targets", nargs="+", default=None, choices=tuple(TARGETS),
                        help="firmware targets to count (default: every target whose compiler "
                             "and emulator are installed)")
    parser.add_argument("--sizes", nargs="+", default=None, metavar="N-M",
                        help="firmware sizes to count; 2-1 is the paper arm (default: the "
                             "paper's Table 2 sizes 2-1 3-3 5-3 6-6)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="firmware suite: count the first S seconds of the paper arm's "
                             "closed loop for 2-1; fixed suite: replay the first S seconds of "
                             "each law's closed loop; tester suite: run the first S seconds of "
                             "each loop (default: the whole 6 s run; the scaling plan is always "
                             "the whole run's)")
    parser.add_argument("--out", type=Path, default=Path("out/bench"),
                        help="working folder for the firmware builds (default: %(default)s)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="runs per case; the fastest is reported (default: %(default)s)")


class _TimedController:
    """Wraps a controller and accumulates the time spent in step()."""

    def __init__(self, inner):
        self.inner = inner
        self.seconds = 0.0
        self.steps = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, *args):
        self.inner.reset(*args)

    def step(self, *args):
        started = time.perf_counter()
        tau = self.inner.step(*args)
        self.seconds += time.perf_counter() - started
        self.steps += 1
        return tau

    def record(self):
        return self.inner.record()


def bench_float(arm: str, repeat: int) -> None:
    scenario = Scenario.load(arm)
    print(f"float closed loop, {scenario.arm.name}, {scenario.options.duration} s simulated "
          f"(best of {repeat}; controller share timed inside the same run)")
    print(f"{'case':18s} {'run (s)':>8s} {'per step (us)':>14s} {'controller (us/step)':>21s} "
          f"{'plant (us/step)':>16s} {'x real time':>12s}")
    for case in CASES:
        best = None
        for _ in range(max(1, repeat)):
            timed = _TimedController(scenario.make_controller(case))
            started = time.perf_counter()
            scenario.run(timed)
            whole = time.perf_counter() - started
            if best is None or whole < best[0]:
                best = (whole, timed.seconds, timed.steps)
        whole, ctrl, steps = best
        per_step = whole / steps * 1e6
        ctrl_step = ctrl / steps * 1e6
        print(f"{case:18s} {whole:8.2f} {per_step:14.0f} {ctrl_step:21.0f} "
              f"{per_step - ctrl_step:16.0f} {scenario.options.duration / whole:12.2f}")


def bench_adaptation() -> None:
    from tqdm import tqdm

    from .. import adaptation_bench

    jobs = len(adaptation_bench.CASES) * len(adaptation_bench.LAWS)
    with tqdm(total=jobs, desc="adaptation table", unit="run", leave=False,
              disable=None) as bar:
        results = adaptation_bench.run_table(progress=lambda _r: bar.update())
    print(adaptation_bench.format_table(results))


class _SpecificationBackend(FixedBackend):
    """The integer backend with every sum and quotient done by ``qformat`` itself (no fast
    path): the same integers, the speed before the backend computed the common case."""

    def lincomb(self, site: str, terms) -> int:
        return self._lincomb_exact(site, terms, self.frac(site))

    def divide(self, site: str, num: int, fnum: int, den: int, fden: int) -> int:
        return qformat.qdiv(num, den, fnum, fden, self.frac(site), bits=self.bits, site=site,
                            sat=self.sat)


#: the fixed suite's integer programs: the straight-line step (``reference.fixed.straight``)
#: and the plain program it is specialised from
STRAIGHT, PLAIN = "fixed (straight-line)", "fixed (plain program)"
#: steps each program runs before the next takes its turn (interleaved, so that the machine's
#: load falls on all of them alike and their ratios hold under load)
CHUNK_STEPS = 25
#: issue 17's goals for the integer program
FIXED_GOAL_STEPS = 5000
FIXED_GOAL_RATIO = 0.8


#: the laws whose integer programs the fixed suite runs: the shipped one (what the firmware, the
#: HIL tester's model of it and the campaigns run) and the paper's
FIXED_LAWS = (("physical", "shipped law"), ("paper", "paper's law"))


def bench_fixed(arm: str, repeat: int, duration: float | None = None) -> None:
    for law, name in FIXED_LAWS:
        bench_fixed_law(arm, repeat, law, name, duration)


def bench_fixed_law(arm: str, repeat: int, law: str, name: str,
                    duration: float | None = None) -> None:
    """One law's integer program against its float twin and its qformat-only self, on the
    same recorded inputs (the closed loop's first ``duration`` seconds; None: all of it),
    interleaved every ``CHUNK_STEPS`` steps."""
    from reference.fixed.plan import program_controller

    scenario = Scenario.load(arm)
    plan = propose_plan(arm, scenario.options, adaptation=law)
    controller = program_controller(law)
    constants = controller.constants_for(scenario)
    recorder = controller(scenario, FixedBackend(plan.fracs()), constants)
    float_recorder = controller(scenario, FloatBackend(), constants)
    scenario.run(recorder)
    scenario.run(float_recorder)
    io = recorder.io
    fixed_inputs = list(zip(io.q_sensor, io.delta_sensor, io.setpoint, strict=True))
    float_inputs = float_recorder.inputs
    if duration is not None:
        kept = int(round(duration / scenario.options.period)) + 1
        fixed_inputs, float_inputs = fixed_inputs[:kept], float_inputs[:kept]

    def program_on(backend):
        return controller.program_for(backend, constants)

    programs = {STRAIGHT: (lambda: StraightLineProgram(program_on(FixedBackend(plan.fracs()))),
                           fixed_inputs),
                PLAIN: (lambda: program_on(FixedBackend(plan.fracs())), fixed_inputs),
                "float (same program)": (lambda: program_on(FloatBackend()), float_inputs),
                "fixed, qformat only": (lambda: program_on(_SpecificationBackend(plan.fracs())),
                                        fixed_inputs)}
    steps = len(fixed_inputs)
    rounds = max(1, repeat)
    # the straight-line step is specialised once per plan: its paths traced and compiled here
    # (one untimed replay; later programs of the same plan share them)
    began_cpu = time.process_time()
    specialised = programs[STRAIGHT][0]()
    state = specialised.initial_state()
    for index, (q, delta, pd) in enumerate(fixed_inputs):
        specialised.step(state, q, delta, pd, index)
    print(f"integer program of the {name} ({law}), {scenario.arm.name}, {steps} steps "
          f"replayed, {rounds} round(s), the programs interleaved every {CHUNK_STEPS} steps; "
          f"load average {os.getloadavg()[0]:.2f} (at start); straight-line step specialised "
          f"in {time.process_time() - began_cpu:.2f} CPU s ({specialised.stats()})")
    total = dict.fromkeys(programs, 0.0)
    best = dict.fromkeys(programs, float("inf"))
    cpu = dict.fromkeys(programs, 0.0)
    torques: dict[str, list] = {}
    for _ in range(rounds):
        runs = {}
        for label, (make, inputs) in programs.items():
            made = make()
            runs[label] = (made, made.initial_state(), inputs, [])
        elapsed = dict.fromkeys(programs, 0.0)
        for start in range(0, steps, CHUNK_STEPS):
            for label, (program, state, inputs, out) in runs.items():
                began, began_cpu = time.perf_counter(), time.process_time()
                for index, (q, delta, pd) in enumerate(inputs[start:start + CHUNK_STEPS],
                                                       start):
                    out.append(program.step(state, q, delta, pd, index))
                elapsed[label] += time.perf_counter() - began
                cpu[label] += time.process_time() - began_cpu
        for label in programs:
            total[label] += elapsed[label]
            best[label] = min(best[label], elapsed[label])
            torques[label] = runs[label][3]
    for label in programs:
        print(f"  {label:22s} {steps / best[label]:8.0f} steps/s   "
              f"{best[label] * 1e6 / steps:7.1f} us/step   {best[label]:.3f} s for the run "
              f"(best round); {steps * rounds / cpu[label]:,.0f} steps per CPU second")
    fixed, floating = STRAIGHT, "float (same program)"
    same = torques[fixed] == torques[PLAIN] == torques["fixed, qformat only"]
    print(f"  fixed / float speed ratio: {total[floating] / total[fixed]:.2f} over all rounds "
          f"(goal: >= {FIXED_GOAL_RATIO}; plain program {total[floating] / total[PLAIN]:.2f}); "
          f"fixed {steps / best[fixed]:,.0f} steps/s, {steps * rounds / cpu[fixed]:,.0f} per CPU "
          f"second (goal: >= {FIXED_GOAL_STEPS:,} on a quiet machine); straight-line / plain "
          f"{total[PLAIN] / total[fixed]:.2f} x, plain / qformat only "
          f"{total['fixed, qformat only'] / total[PLAIN]:.2f} x; torques of the three "
          f"{'identical' if same else 'DIFFERENT'}; {runs[fixed][0].stats()} in the last "
          f"round; load average {os.getloadavg()[0]:.2f} (at end)")


def run(args) -> int:
    sizes = _sizes(args.sizes)
    whole = Options().duration
    if args.duration is not None and not 0 < args.duration <= whole:
        raise UserError(f"--duration: must be above 0 and at most the closed loop's {whole:g} s, "
                        f"got {args.duration:g}")
    if args.suite in ("float", "all"):
        bench_float(args.arm, args.repeat)
    if args.suite in ("fixed", "all"):
        bench_fixed(args.arm, args.repeat, args.duration)
    if args.suite in ("firmware", "all"):
        bench_firmware(args.targets, args.out, sizes, args.duration)
    if args.suite in ("campaign", "all"):
        from ..campaign import bench_campaign

        bench_campaign()
    if args.suite == "adaptation":
        bench_adaptation()
    if args.suite == "hil":                       # boots a guest where the kernel has no CAN
        from .hil import bench as bench_hil

        bench_hil(args.out / "hil")
    if args.suite == "tester":                    # no bus: an in-process stand-in firmware
        bench_tester_cpu(args.arm, args.out / "tester", args.repeat, args.duration)
    return EXIT_OK


def bench_tester_cpu(arm: str, out: Path, rounds: int, duration: float | None = None) -> None:
    """The tester's CPU per lockstep step against the in-process stand-in (the firmware folder
    generated, or reused, under ``out``); ``duration``: the first seconds of each loop."""
    from ..firmware_build import prepare_firmware
    from ..session.standin import bench_tester

    folder, _ = prepare_firmware(arm, (out / "firmware").absolute(), None)
    steps = None if duration is None else int(round(duration / Options().period)) + 1
    bench_tester(folder, out, arm=arm, steps=steps, rounds=max(rounds, 1))


def _sizes(texts: list[str] | None) -> list[tuple[int, int]] | None:
    """``--sizes`` as (n, m) pairs; a bad one is a UserError naming it."""
    if texts is None:
        return None
    from codegen.fuzz import Size

    try:
        return [(size.n, size.m) for size in map(Size.parse, texts)]
    except ValueError as error:
        raise UserError(f"--sizes: {error}") from error


def bench_firmware(targets: list[str], out: Path,
                   sizes: list[tuple[int, int]] | None = None,
                   duration: float | None = None) -> None:
    from codegen.bench import TABLE2_SIZES, benchmark_size, format_table

    if targets is None:
        targets = [name for name, target in TARGETS.items() if shutil.which(target.cc)
                   and (target.machine is None or shutil.which(target.machine.qemu))]
    targets = tuple(targets)
    print(f"generated firmware, instructions per ctrl_step ({', '.join(targets)}); "
          "(2,1) = paper arm closed loop under the shipped law and the paper's, others "
          "synthetic at rest (the paper's law)")
    results = []
    for n, m in sizes or TABLE2_SIZES:
        for law in (("physical", "paper") if (n, m) == (2, 1) else ("paper",)):
            results.append(benchmark_size(n, m, targets, out, adaptation=law,
                                          progress=lambda label: print(f"  measured {label}"),
                                          duration=duration))
    print(format_table(results, targets))
    for r in results:
        for target, parts in r.parts.items():
            print(f"  ({r.n},{r.m}) {r.law}, {target}, instructions per step by part: "
                  + ", ".join(f"{part} {count:,.0f}" for part, count in parts.items()))
    for r in results:
        for target, size in r.code_size.items():
            image = size.get("firmware_image") or size["verify_image"]
            kind = "firmware" if "firmware_image" in size else "verification"
            print(f"  ({r.n},{r.m}) {r.law} {target}: core (ctrl.o + trig.o) text "
                  f"{size['text']:,} B, "
                  f"bss {size['bss']:,} B; {kind} image text {image['text']:,} B, ram "
                  f"{image['ram']:,} B; ctrl_step stack {r.stack.get(target, 0):,} B "
                  "(high-water mark over the run)")
        for target, init in r.init.items():
            print(f"  ({r.n},{r.m}) {r.law} {target}: at start-up "
                  + ", ".join(f"{name} stack {stack:,} B ({count:,.0f} instructions)"
                              for name, (stack, count) in init.items()))
    write_json(out / "bench.json", {"sizes": [asdict(r) for r in results]})
    print(f"  wrote {out / 'bench.json'}")
    for r in results:
        if "cortex-m4" in targets and (r.n, r.m) == (2, 1):
            _cortex_m4_budget(r, targets)


def _cortex_m4_budget(result, targets) -> None:
    """The (2,1) Cortex-M4 count against the 5 ms period (and, for the paper's law, issue 16's
    2,500-instruction goal), and the other cores against it."""
    first = result.instructions["cortex-m4"][0]
    law = "paper's law" if result.law == "paper" else "shipped law"
    goal = ", goal < 2,500" if result.law == "paper" else ""
    print(f"  (2,1) {law} cortex-m4: {first:,.0f} instructions per step{goal}; at 168 MHz and "
          f"1 instruction per cycle {first / 168:.1f} us = {100 * first / 168 / 5000:.2f} % of "
          "the 5 ms period")
    for target, ratio_goal in CORE_GOALS.items():
        if target in targets:
            ratio = result.instructions[target][0] / first
            verdict = "meets" if ratio <= ratio_goal else "MISSES"
            print(f"  (2,1) {law} {target}: {ratio:.2f} x the cortex-m4 count, goal <= "
                  f"{ratio_goal} x: {verdict} it")
