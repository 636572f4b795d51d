"""Bit-exact verification: run the generated core on recorded inputs, compare every word.

The inputs are the integer sensor and setpoint words of a full fixed-point closed loop (the
Python model, ``reference.fixed``), each step with a control word (its step index, and whether
``ctrl_init`` or ``ctrl_resume`` comes before it); the generated harness
(``verify/verify_main.c``) runs ``ctrl_init`` and then ``ctrl_step`` on each, writing the
torque, every state word and every saturation counter after each step. The Python model is
replayed on the same inputs and the two are compared word for word; the first mismatch names
the step, the signal and both values. ``gap_run`` is a closed loop with lost steps and a resume
(the gap guard's paths), which ``flexarm verify`` runs after the nominal one.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reference.fixed import retain as retained_state
from reference.fixed.backend import FixedBackend
from reference.fixed.program import STEP_MASK, AdaptiveProgram, ProgramConstants

from .intermediate import as_json, saturation_index

#: a record's control word: bits 0-15 the step index, and the calls made before the step
CONTROL_RESUME = 1 << 16     # ctrl_resume
CONTROL_INIT = 1 << 17       # ctrl_init (a new run)
CONTROL_RETAIN = 1 << 18     # a restart keeping the retained state: ctrl_init, ctrl_restore
#: the gap run: single and double lost periods, then 4 lost steps (a safe state's missing
#: periods) answered by a resume, as the firmware leaves SAFE_STATE; the arm stays on its path
#: (measured: 2.0 mm at the resume, 4.0 mm worst after it, no saturation). A longer hold makes
#: the paper's law saturate and diverge (20 steps held: 50 mm at the resume, diverged at 5.4 s)
GAP_LOST_STEPS = (300, 600, 601, 850, 851, 852, 853)
GAP_RESUME_AT = 854


@dataclass
class Trace:
    """Integer inputs of every step, and what the model computes from them."""

    inputs: np.ndarray            # steps x (1 + N + M + N) int64: control word, q, delta, p
    torque: np.ndarray            # steps x N
    state: np.ndarray             # steps x state words
    saturation: np.ndarray        # steps x (signals * kinds), cumulative counts


@dataclass
class Mismatch:
    step: int
    what: str
    expected: int
    got: int

    def __str__(self) -> str:
        return f"step {self.step}: {self.what}: model {self.expected}, firmware {self.got}"


@dataclass
class VerifyResult:
    target: str
    steps: int
    compared: int
    mismatch: Mismatch | None
    saturations: int

    @property
    def ok(self) -> bool:
        return self.mismatch is None and self.compared == self.steps

    def line(self) -> str:
        if self.ok:
            return (f"{self.target}: bit-exact {self.compared}/{self.steps} steps, "
                    f"{self.saturations} saturations")
        if self.mismatch is not None:
            return f"{self.target}: MISMATCH at {self.mismatch}"
        return f"{self.target}: the firmware stopped after {self.compared}/{self.steps} steps"


def control_words(step, resume, first: bool = True) -> list[int]:
    """The control words of one recorded run (``StepIO.step``, ``StepIO.resume``); ``first``
    False: the run starts with ctrl_init (it follows another in the same input file)."""
    words = [(int(s) & STEP_MASK) | (CONTROL_RESUME if r else 0)
             for s, r in zip(step, resume, strict=True)]
    if words and not first:
        words[0] |= CONTROL_INIT
    return words


def recorded_inputs(runs) -> tuple[list, list, list, list]:
    """q, delta, p and control words of recorded runs (``StepIO``) one after the other, each
    after the first starting with ctrl_init: ``verify_folder``'s input arguments."""
    q, delta, p, control = [], [], [], []
    for k, io in enumerate(runs):
        q += io.q_sensor
        delta += io.delta_sensor
        p += io.setpoint
        control += control_words(io.step, io.resume, first=k == 0)
    return q, delta, p, control


def gap_run(scenario, controller):
    """The closed loop (``reference.loop.Record``) of ``controller`` (a ``ProgramController``
    or ``AdaptiveController``) with ``GAP_LOST_STEPS`` lost and a resume at
    ``GAP_RESUME_AT``."""
    def resume_before(i: int) -> None:
        if i + 1 == GAP_RESUME_AT:
            controller.resume()

    return scenario.run(controller, progress=resume_before, lost_steps=GAP_LOST_STEPS)


def model_trace(constants: ProgramConstants, fracs: dict[str, int], intermediate: dict,
                q_sensor, delta_sensor, setpoint, control=None) -> Trace:
    """Replay the Python model on integer inputs, recording what the C must produce.
    ``control``: each step's control word (default: step indices 0, 1, ..., nothing else)."""
    intermediate = as_json(intermediate)
    backend = FixedBackend(fracs)
    program = program_for(intermediate, backend, constants)
    state = program.initial_state()
    signals, kinds = len(intermediate["signals"]), len(intermediate["saturation_kinds"])
    if control is None:
        control = [k & STEP_MASK for k in range(len(q_sensor))]
    rows_in, rows_tau, rows_state, rows_sat = [], [], [], []
    for q, delta, pd, word in zip(q_sensor, delta_sensor, setpoint, control, strict=True):
        q, delta, pd = ([int(v) for v in q], [int(v) for v in delta], [int(v) for v in pd])
        if word & (CONTROL_INIT | CONTROL_RETAIN):
            kept = retained_state.retained_words(state)
            state = program.initial_state()
            backend.sat.reset()
            if word & CONTROL_RETAIN:
                retained_state.restore(state, kept)
        if word & CONTROL_RESUME:
            program.resume(state)
        rows_in.append([_as_int32(v) for v in (word, *q, *delta, *pd)])
        rows_tau.append(program.step(state, q, delta, pd, word & STEP_MASK))
        rows_state.append(state.flat())
        counts = np.zeros(signals * kinds, dtype=np.int64)
        for site, count in backend.sat.items():
            signal, kind = saturation_index(intermediate, site)
            counts[signal * kinds + kind] += count
        rows_sat.append(counts)
    return Trace(np.array(rows_in, dtype=np.int64), np.array(rows_tau, dtype=np.int64),
                 np.array(rows_state, dtype=np.int64), np.array(rows_sat, dtype=np.int64))


def program_for(intermediate: dict, backend, constants):
    """The Python program the folder's C mirrors (its intermediate's ``adaptation``)."""
    if intermediate.get("adaptation", "paper") == "paper":
        return AdaptiveProgram(backend, constants)
    from reference.fixed.physical.law import PhysicalProgram

    return PhysicalProgram(backend, constants)


def _as_int32(value: int) -> int:
    """A binary angle (uint32 or int32 bit pattern) or word as a signed int32."""
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value >= 1 << 31 else value


def write_inputs(trace: Trace, path: Path) -> Path:
    path.write_bytes(trace.inputs.astype("<i4").tobytes())
    return path


def read_outputs(path: Path, intermediate: dict) -> np.ndarray:
    """The harness's output records, steps x (N + state words + counters), as int64."""
    n = intermediate["n"]
    width = n + intermediate["state_word_count"] + (len(intermediate["signals"])
                                                    * len(intermediate["saturation_kinds"]))
    raw = np.frombuffer(path.read_bytes(), dtype="<i4").astype(np.int64)
    whole = len(raw) // width
    return raw[: whole * width].reshape(whole, width)


def state_word_names(intermediate: dict) -> list[str]:
    """Readable names of the state words: ``theta_e[1][2]``, ``steps``, ..."""
    names = []
    for field, shape in intermediate["state_layout"]:
        if not shape:
            names.append(field)
        for index in np.ndindex(*shape):
            names.append(field + "".join(f"[{i}]" for i in index))
    return names


def compare(trace: Trace, outputs: np.ndarray, intermediate: dict, target: str) -> VerifyResult:
    """First mismatch between the model and the firmware, step by step, word by word."""
    n = intermediate["n"]
    words = intermediate["state_word_count"]
    names = ([f"torque[{i}]" for i in range(n)] + state_word_names(intermediate)
             + [f"saturations[{s}].{k}" for s in intermediate["signals"]
                for k in intermediate["saturation_kinds"]])
    expected_all = np.hstack([trace.torque, trace.state, trace.saturation])
    outputs = outputs.copy()
    outputs[:, n + words:] &= 0xFFFFFFFF           # counters are uint32
    steps = len(expected_all)
    for step in range(min(steps, len(outputs))):
        difference = np.nonzero(expected_all[step] != outputs[step])[0]
        if difference.size:
            index = int(difference[0])
            return VerifyResult(target, steps, step, Mismatch(
                step, names[index], int(expected_all[step, index]), int(outputs[step, index])),
                int(trace.saturation[-1].sum()))
    return VerifyResult(target, steps, min(steps, len(outputs)), None,
                        int(trace.saturation[-1].sum()) if steps else 0)


def run_native(binary: Path, inputs: Path, outputs: Path, timeout: float = 60.0) -> None:
    """Run a host or i386 harness; a failure names the binary and its stderr."""
    completed = subprocess.run([str(binary), str(inputs), str(outputs)], capture_output=True,
                               text=True, timeout=timeout, check=False)
    if completed.returncode != 0:
        raise RuntimeError(f"{binary}: exit status {completed.returncode}: "
                           f"{completed.stderr.strip()[-500:]}")


def run_target(target, harness: Path, inputs: Path, outputs: Path) -> None:
    """Run the harness the way its target runs: natively, or under its emulator (the qemu
    machine of ``target.machine``)."""
    if target.emulated:
        from .emulator import run_verify_elf

        run_verify_elf(harness, inputs, outputs, target=target.name)
    else:
        run_native(harness, inputs, outputs)


def verify_folder(folder: Path, intermediate: dict, target, constants: ProgramConstants,
                  fracs: dict[str, int], q_sensor, delta_sensor, setpoint,
                  control=None) -> VerifyResult:
    """Build ``folder`` (generated for ``target``), run its harness on the inputs the way the
    target runs, and compare every word with the model. Raises ``BuildError`` if it does not
    build."""
    from .build import build

    intermediate = as_json(intermediate, f"{folder}/intermediate.json")
    harness = build(folder)
    trace = model_trace(constants, fracs, intermediate, q_sensor, delta_sensor, setpoint,
                        control)
    return check_binary(target, harness, trace, intermediate, Path(folder))


def check_binary(target, harness: Path, trace: Trace, intermediate: dict,
                 folder: Path) -> VerifyResult:
    """Run one built harness on ``trace``'s inputs (files in ``folder``) the way ``target``
    runs, and compare every word with the model."""
    inputs = write_inputs(trace, folder / "inputs.bin")
    outputs = folder / "outputs.bin"
    run_target(target, harness, inputs, outputs)
    return compare(trace, read_outputs(outputs, intermediate), intermediate, target.name)
