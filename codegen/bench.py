"""Firmware figures: instructions per control step on each target, beside the paper's tables.

Host and i386: callgrind counts the instructions executed inside ``ctrl_step`` (callees
included) over a whole run of the verification harness; the bare-metal targets (Cortex-M0+,
M4, M33, RV32IMC): the emulator (unicorn, the target's core) counts them per call, with the
stack high-water mark; their code size is the core's (``ctrl.o`` + ``trig.o``) and the
images'. (n, m) = (2, 1) runs the paper arm's closed-loop inputs; the other Table 2 sizes run
synthetic controllers at rest (``codegen.synthetic``). Figures are printed, never asserted.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from reference.cases import Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.plan import ScalingPlan, program_controller, propose_plan

from .build import build, read_intermediate
from .generate import generate, generate_synthetic
from .intermediate import as_json
from .opcount import count_physical_step, count_step, table1
from .synthetic import (
    TABLE2_SIZES,
    integer_inputs,
    synthetic_constants,
    synthetic_inputs,
    synthetic_plan,
)
from .targets import TARGETS
from .verify import model_trace, write_inputs

#: the paper's Table 2: CPU time per step (ms) on a 30 MHz 80386 (integer) and 80386-87 (float)
TABLE2_TIMES_MS = {(2, 1): (0.63, 1.17), (3, 3): (1.88, 3.52), (5, 3): (3.35, 6.30),
                   (6, 6): (8.09, 15.2)}


@dataclass
class SizeResult:
    n: int
    m: int
    steps: int
    operations: dict                               # part -> (additions, multiplications)
    instructions: dict = field(default_factory=dict)   # target -> (average, maximum or None)
    code_size: dict = field(default_factory=dict)      # target -> {text, data, bss}
    stack: dict = field(default_factory=dict)          # target -> bytes
    law: str = "paper"                                 # (2, 1): the law it runs
    parts: dict = field(default_factory=dict)          # target -> {C part: instructions/step}
    init: dict = field(default_factory=dict)           # target -> {init function: (B, instr)}


def callgrind_instructions(binary: Path, inputs: Path, outputs: Path,
                           function: str = "ctrl_step") -> int:
    """Instructions executed inside ``function`` (callees included) over one harness run."""
    if shutil.which("valgrind") is None:
        raise RuntimeError("valgrind is not installed (needed for host/i386 instruction counts)")
    profile = outputs.with_suffix(".callgrind")
    completed = subprocess.run(
        ["valgrind", "--tool=callgrind", f"--toggle-collect={function}",
         f"--callgrind-out-file={profile}", str(binary), str(inputs), str(outputs)],
        capture_output=True, text=True, check=False)
    if completed.returncode != 0:
        raise RuntimeError(f"callgrind on {binary} failed: {completed.stderr[-400:]}")
    match = re.search(r"refs:\s+([\d,]+)", completed.stderr)
    if not match:
        raise RuntimeError(f"callgrind on {binary}: no instruction total in its output")
    return int(match.group(1).replace(",", ""))


def size_inputs(n: int, m: int, plan: ScalingPlan | None, adaptation: str = "paper",
                duration: float | None = None):
    """(constants, plan, integer inputs, operation counts of inputs, generate(target, folder))
    for one size; (2, 1) is the paper arm's closed loop under ``adaptation``'s law, its first
    ``duration`` seconds (default the whole run; the plan is the whole run's)."""
    if (n, m) == (2, 1):
        scenario = Scenario.load() if duration is None else Scenario.load(duration=duration)
        plan = plan or propose_plan(adaptation=adaptation)
        controller = program_controller(adaptation)(scenario, FixedBackend(plan.fracs()))
        scenario.run(controller)
        io = controller.io
        inputs = list(zip(io.q_sensor, io.delta_sensor, io.setpoint, strict=True))
        constants = controller.constants
        count = count_step if adaptation == "paper" else count_physical_step

        def make(target, folder):
            return generate("paper-two-link", target, folder, plan, adaptation=adaptation)
    else:
        constants = synthetic_constants(n, m)
        floats = synthetic_inputs(constants, 200)
        plan = synthetic_plan(constants, floats)
        inputs = list(zip(*integer_inputs(floats, plan.fracs()["endpoint"]), strict=True))
        count = count_step

        def make(target, folder):
            return generate_synthetic(n, m, target, folder, plan)[0]
    return constants, plan, inputs, count, make


def benchmark_size(n: int, m: int, targets: tuple[str, ...], workdir: Path,
                   plan: ScalingPlan | None = None, progress=None,
                   adaptation: str = "paper", folders: dict[str, Path] | None = None,
                   code_size: bool = True, duration: float | None = None) -> SizeResult:
    """Instructions per step of one size on each target; (2, 1) under ``adaptation``'s law
    (each law's (2, 1) step also profiled by part on the bare-metal targets). ``folders``: a
    target's folder already generated from ``plan`` under that law (counted there, not
    generated again); ``code_size=False``: only the verification harness is built and counted
    (no code sizes); ``duration``: seconds of the (2, 1) closed loop counted (default all)."""
    constants, plan, inputs, count, make = size_inputs(n, m, plan, adaptation, duration)
    law = adaptation if (n, m) == (2, 1) else "paper"
    result = SizeResult(n, m, len(inputs), count(constants, plan.fracs(), inputs), law=law)
    traces: dict[str, object] = {}      # the model's trace depends on no target field
    for target in targets:
        files = workdir / (f"{n}-{m}" if law == "paper" else f"{n}-{m}-{law}") / target
        if folders and target in folders:      # its inputs and outputs go to files
            folder = folders[target]
            intermediate = read_intermediate(folder)
            files.mkdir(parents=True, exist_ok=True)
        else:
            folder = files
            intermediate = make(target, folder)
        harness = build(folder, ("all",) if code_size else ("verify",))
        words = as_json(intermediate)
        key = json.dumps({k: v for k, v in words.items() if k != "target"}, sort_keys=True)
        if key not in traces:
            traces[key] = model_trace(constants, plan.fracs(), words, *zip(*inputs, strict=True))
        trace = traces[key]
        records = write_inputs(trace, files / "inputs.bin")
        if TARGETS[target].emulated:
            from . import emulator

            profile = (n, m) == (2, 1)          # both laws' (2, 1) step, by part
            counted = emulator.count_instructions(harness, _step_records(trace), n=n, m=m,
                                                  target=target, profile=profile)
            result.instructions[target] = (counted.mean, counted.max)
            if code_size:
                result.code_size[target] = _code_size(folder, target)
            result.stack[target] = counted.stack_bytes
            if profile:
                result.parts[target] = instruction_parts(counted, folder, len(inputs), law)
            if code_size:
                result.init[target] = init_stack(folder, target)
        else:
            total = callgrind_instructions(harness, records, files / "outputs.bin")
            result.instructions[target] = (total / len(inputs), None)
        if progress is not None:
            progress(f"{n},{m} {law} {target}")
    return result


#: the shipped law's C by part: the estimator and supervisor (core/estimator.c), the bulk model
#: (model_*), the Gauss-Jordan solves (the model's and the fast gains'), sin/cos (core/trig.c)
C_PARTS = ("estimator", "model", "Gauss-Jordan", "sin/cos", "law and the rest")
_C_FUNCTION = re.compile(r"^(?:static )?(?:inline )?[a-z_0-9]+ \*?([a-z_0-9]+)\(", re.M)


#: the paper law's C by part: RLSE (4.6), the solve E x = w of (4.7)-(4.8) with the Gram
#: inverse's pivots (gauss_*), the fast gains (3.8), sin/cos, the rest of ctrl_step (kinematics,
#: regression, bracket, fast torque)
PAPER_PARTS = ("RLSE", "solve", "fast gains", "sin/cos", "rest of ctrl_step")


def instruction_parts(counted, folder: Path, calls: int,
                      law: str = "physical") -> dict[str, float]:
    """Instructions per step by ``C_PARTS`` (the shipped law) or ``PAPER_PARTS`` (``law``
    "paper") from the emulator's per-function profile (a function inlined into another counts
    as its caller's; gcc's clones ``name.constprop.N`` as ``name``)."""
    def defined_in(name: str) -> set[str]:
        return set(_C_FUNCTION.findall((folder / "core" / name).read_text()))

    if law == "paper":
        trig = defined_in("trig.c")
        paper = dict.fromkeys(PAPER_PARTS, 0.0)
        for name, instructions in counted.per_function.items():
            base = name.split(".")[0]
            part = ("RLSE" if base == "rlse_update" else
                    "solve" if base.startswith(("gauss_", "slow_solve")) else
                    "fast gains" if base == "fast_gains" else
                    "sin/cos" if base in trig else "rest of ctrl_step")
            paper[part] += instructions / calls
        return paper

    estimator, trig = defined_in("estimator.c") - {"seed"}, defined_in("trig.c")  # ctrl.c
    parts = dict.fromkeys(C_PARTS, 0.0)                                 # has a seed() too
    for name, instructions in counted.per_function.items():
        if name in estimator:
            part = "estimator"
        elif name.startswith("model_"):
            part = "model"
        elif name.startswith("gauss_jordan"):
            part = "Gauss-Jordan"
        elif name in trig:
            part = "sin/cos"
        else:
            part = "law and the rest"
        parts[part] += instructions / calls
    return parts


def _code_size(folder: Path, target: str) -> dict:
    """Sizes (text, data, bss, flash, ram) of the core alone (``ctrl.o`` + ``trig.o``, the
    qmath.h operations inlined; libgcc helpers not included), of the verification image and,
    where the target has one, of the firmware image."""
    from . import emulator

    build(folder, ("core",))
    core = [emulator.code_size(folder / "build" / f"{unit}.o", target)
            for unit in ("ctrl", "trig")]
    sizes = {key: sum(part[key] for part in core) for key in core[0]}
    sizes["verify_image"] = emulator.code_size(folder / "build" / "verify.elf", target)
    firmware = folder / "build" / "firmware.elf"
    if firmware.is_file():
        sizes["firmware_image"] = emulator.code_size(firmware, target)
    return sizes


#: the functions a firmware runs once at start-up beside ctrl_init: the protocol's receive
#: state with the CONSTANTS digest, and the retained state's plan hash (each digests every
#: constant word of ctrl_constant_words)
INIT_FUNCTIONS = ("protocol_rx_init", "retain_plan_hash")
_INIT_IMAGE = ("build/init.elf: $(CORE_OBJ) ; $(CC) $(CFLAGS) -o $@ $(CORE_OBJ) $(VERIFY) "
               "protocol/can_protocol.c retain/retain.c $(LDFLAGS) "
               + " ".join(f"-Wl,-u,{name}" for name in INIT_FUNCTIONS) + " $(LDLIBS)")
_INIT_ARGUMENT = bytes(4096)    # protocol_rx_init's protocol_rx (zeroed, larger than it)


def init_stack(folder: Path, target: str) -> dict[str, tuple[int, float]]:
    """Stack high-water mark (bytes) and instructions of each ``INIT_FUNCTIONS`` call on the
    target's core (the emulator, from an untouched stack), from an image of the verification
    harness with can_protocol.c and retain.c linked in (every target, also those without a
    firmware image of their own)."""
    from . import emulator

    subprocess.run(["make", "-s", "--eval", _INIT_IMAGE, "build/init.elf"], cwd=folder,
                   check=True, capture_output=True)
    elf = folder / "build" / "init.elf"
    figures = {}
    for name in INIT_FUNCTIONS:
        arguments = (_INIT_ARGUMENT,) if name == "protocol_rx_init" else ()
        counted = emulator.count_instructions(elf, [arguments], function=name, setup=(),
                                              out_size=0, target=target)
        figures[name] = (counted.stack_bytes, counted.mean)
    return figures


def _step_records(trace) -> list[bytes]:
    return [row.astype("<i4").tobytes() for row in trace.inputs]


def format_table(results: list[SizeResult], targets: tuple[str, ...]) -> str:
    """The figures beside Table 1 (operation counts) and Table 2 (80386 times: both are the
    paper's law's, also on the shipped law's row)."""
    lines = []
    head = f"{'(n,m) law':>14s} {'ops add/mul':>13s} {'Table1 add/mul':>15s} {'386 ms':>7s}"
    for target in targets:
        head += f" {target + ' instr/step':>22s}"
    lines.append(head)
    for r in results:
        ops = r.operations["total"]
        paper = table1(r.n, r.m)["total"]
        size = f"({r.n},{r.m})" + ("" if (r.n, r.m) != (2, 1) else
                                   " paper" if r.law == "paper" else " shipped")
        row = (f"{size:>14s} {f'{ops[0]:.0f}/{ops[1]:.0f}':>13s} "
               f"{f'{paper[0]:.0f}/{paper[1]:.0f}':>15s} {TABLE2_TIMES_MS[(r.n, r.m)][0]:7.2f}")
        for target in targets:
            average, maximum = r.instructions.get(target, (None, None))
            text = "-" if average is None else f"{average:,.0f}"
            if maximum is not None:
                text += f" (max {maximum:,})"
            row += f" {text:>22s}"
        lines.append(row)
    return "\n".join(lines)


__all__ = ["TABLE2_SIZES", "benchmark_size", "format_table", "callgrind_instructions"]
