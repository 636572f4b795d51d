"""The code generator: golden sources, warning-free builds, bit-exact on host and i386, no float.

Golden files: tests/golden/paper-two-link/ holds the generated host folder for the plan stored
beside it; a template change shows up here as a diff to review. Regenerate them with
``FLEXARM_UPDATE_GOLDEN=1 python -m pytest tests/test_codegen.py``.
"""

from __future__ import annotations

import os
import pickle
import re
import shutil
import subprocess
from pathlib import Path

import jinja2
import pytest

from codegen import emulator
from codegen.build import BuildError, build
from codegen.generate import generate
from codegen.intermediate import IntermediateError, c_identifier, int32_words
from codegen.render import environment
from codegen.targets import TARGETS
from codegen.verify import (
    compare,
    model_trace,
    read_outputs,
    run_native,
    run_target,
    write_inputs,
)
from reference.fixed.controller import scenario_constants

GOLDEN = Path(__file__).parent / "golden" / "paper-two-link"


def generated_files(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): p.read_text() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != "plan.json" and "build" not in p.parts}


def test_generated_sources_match_the_golden_files(tmp_path, golden_plan):
    generate("paper-two-link", "host", tmp_path / "fw", golden_plan, adaptation="paper")
    files = generated_files(tmp_path / "fw")
    if os.environ.get("FLEXARM_UPDATE_GOLDEN"):
        for name, text in files.items():
            (GOLDEN / name).parent.mkdir(parents=True, exist_ok=True)
            (GOLDEN / name).write_text(text)
    golden = {name: text for name, text in generated_files(GOLDEN).items()}
    assert sorted(files) == sorted(golden)
    for name, text in files.items():
        assert text == golden[name], f"{name} differs from tests/golden (review the diff)"


#: the session's builds of the golden plan's folders (tests/conftest.py), by target
SESSION_BUILDS = {"host": "golden_host_firmware", "cortex-m4": "golden_m4_firmware"}


def source_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and "build" not in p.relative_to(folder).parts}


@pytest.mark.parametrize("target", ["host", "i386", "cortex-m4"])
def test_bit_exact_over_the_whole_closed_loop(tmp_path, golden_plan, golden_closed_loop, target,
                                              request):
    scenario, io = golden_closed_loop
    folder = tmp_path / "fw"
    intermediate = generate("paper-two-link", target, folder, golden_plan, adaptation="paper")
    if target in SESSION_BUILDS:
        # the session already built these very sources: its build is copied (times kept, so
        # make finds it up to date; the host's sanitizer harness is still built here)
        session = request.getfixturevalue(SESSION_BUILDS[target])
        assert source_bytes(folder) == source_bytes(session)
        shutil.rmtree(folder)
        shutil.copytree(session, folder, symlinks=True)
    harness = build(folder, ("all", "sanitize") if target == "host" else ("all",))
    trace = model_trace(scenario_constants(scenario), golden_plan.fracs(), intermediate,
                        io.q_sensor, io.delta_sensor, io.setpoint)
    inputs = write_inputs(trace, tmp_path / "in.bin")
    binaries = [harness] + ([folder / "build" / "verify-sanitize"] if target == "host" else [])
    for binary in binaries:
        run_target(TARGETS[target], binary, inputs, tmp_path / "out.bin")
        result = compare(trace, read_outputs(tmp_path / "out.bin", intermediate),
                         intermediate, target)
        assert result.ok, result.line()
        assert result.compared == 1201 and result.saturations == 0


def test_a_mismatch_names_the_step_the_signal_and_both_values(tmp_path, golden_plan,
                                                              golden_closed_loop):
    scenario, io = golden_closed_loop
    intermediate = generate("paper-two-link", "host", tmp_path, golden_plan, adaptation="paper")
    harness = build(tmp_path)
    trace = model_trace(scenario_constants(scenario), golden_plan.fracs(), intermediate,
                        io.q_sensor[:20], io.delta_sensor[:20], io.setpoint[:20])
    run_native(harness, write_inputs(trace, tmp_path / "in.bin"), tmp_path / "out.bin")
    outputs = read_outputs(tmp_path / "out.bin", intermediate)
    outputs[7, 1] += 1                                  # torque[1] of step 7
    result = compare(trace, outputs, intermediate, "host")
    assert not result.ok
    assert result.mismatch.step == 7 and result.mismatch.what == "torque[1]"
    assert "step 7: torque[1]: model" in result.line()


def test_the_core_holds_no_floating_point(tmp_path, golden_plan):
    generate("paper-two-link", "host", tmp_path, golden_plan, adaptation="paper")
    for source in (tmp_path / "core").iterdir():
        code = re.sub(r"/\*.*?\*/", "", source.read_text(), flags=re.S)
        assert not re.search(r"\b(float|double)\b|\d\.\d", code), source.name
    # x86-64: -mgeneral-regs-only rejects any floating-point operation at compile time
    for unit in ("ctrl.c", "ctrl_constant_words.c", "trig.c"):
        subprocess.run(["gcc", "-std=c99", "-O2", "-mgeneral-regs-only", "-c",
                        "-Icore", f"core/{unit}", "-o", "/dev/null"], cwd=tmp_path,
                       check=True)


def test_cortex_m4_images_hold_no_floating_point(tmp_path, golden_plan):
    generate("paper-two-link", "cortex-m4", tmp_path, golden_plan, adaptation="paper")
    build(tmp_path)
    for elf in ("verify.elf", "firmware.elf"):
        image = tmp_path / "build" / elf
        assert emulator.float_helpers(image) == [], elf
        assert emulator.vfp_instructions(image) == [], elf
    sizes = emulator.code_size(tmp_path / "build" / "firmware.elf")
    assert 0 < sizes["text"] < 1024 * 1024 and sizes["ram"] < 128 * 1024


def test_build_errors_name_the_file(tmp_path, golden_plan):
    generate("paper-two-link", "host", tmp_path, golden_plan, adaptation="paper")
    ctrl = tmp_path / "core" / "ctrl.c"
    ctrl.write_text(ctrl.read_text() + "\nstatic int unused_by_anyone;\n")
    with pytest.raises(BuildError, match=r"ctrl\.c.*unused_by_anyone"):
        build(tmp_path)


def test_names_and_constants_are_validated_before_rendering():
    assert c_identifier("paper_two_link", "arm.name") == "paper_two_link"
    for bad in ("1link", "int", "two link", "__reserved", "_Upper", ""):
        with pytest.raises(IntermediateError, match="arm.name"):
            c_identifier(bad, "arm.name")
    with pytest.raises(IntermediateError, match=r"theta_e\[0\]\[1\]: 2147483648 does not fit"):
        int32_words([[0, 2**31]], "theta_e")
    with pytest.raises(IntermediateError, match=r"torque_limit\[0\]: expected an integer"):
        int32_words([1.5], "torque_limit")


def test_a_missing_template_value_is_an_error(tmp_path):
    template = environment(tmp_path).from_string("#define N {{ n }}\n#define M {{ m }}\n")
    with pytest.raises(jinja2.UndefinedError, match="'m' is undefined"):
        template.render(n=2)


SYNTHETIC_STEPS = 400


@pytest.fixture(scope="module")
def synthetic_model():
    """Per synthetic size: its inputs and plan, and the Python model's trace, each computed
    once for host and i386 (the trace is reused only when the generated program's constants,
    signals and saturation kinds are those it was computed from)."""
    from codegen.synthetic import synthetic_constants, synthetic_inputs, synthetic_plan

    sizes, traces = {}, {}

    def inputs_and_plan(n: int, m: int):
        if (n, m) not in sizes:
            constants = synthetic_constants(n, m)
            floats = synthetic_inputs(constants, SYNTHETIC_STEPS)
            sizes[n, m] = floats, synthetic_plan(constants, floats)
        return sizes[n, m]

    def trace(constants, plan, intermediate, q, delta, setpoint):
        key = pickle.dumps((constants, sorted(plan.fracs().items()), intermediate["signals"],
                            intermediate["saturation_kinds"]))
        if key not in traces:
            traces[key] = model_trace(constants, plan.fracs(), intermediate, q, delta, setpoint)
        return traces[key]

    return inputs_and_plan, trace


@pytest.mark.parametrize("target", ["host", "i386"])
@pytest.mark.parametrize("n, m", [(3, 3), (5, 3), (6, 6)])
def test_synthetic_table2_sizes_are_bit_exact(tmp_path, n, m, target, synthetic_model):
    """400 steps of each synthetic controller, on host (also under UBSan/ASan) and i386: every
    torque, state word and saturation counter equal to the Python model's."""
    from codegen.generate import generate_synthetic
    from codegen.synthetic import integer_inputs

    inputs_and_plan, model = synthetic_model
    floats, plan = inputs_and_plan(n, m)
    intermediate, constants = generate_synthetic(n, m, target, tmp_path, plan)
    harness = build(tmp_path, ("all", "sanitize") if target == "host" else ("all",))
    binaries = [harness] + ([tmp_path / "build" / "verify-sanitize"] if target == "host" else [])
    q, delta, setpoint = integer_inputs(floats, plan.fracs()["endpoint"])
    trace = model(constants, plan, intermediate, q, delta, setpoint)
    inputs = write_inputs(trace, tmp_path / "in.bin")
    for binary in binaries:
        run_target(TARGETS[target], binary, inputs, tmp_path / "out.bin")
        result = compare(trace, read_outputs(tmp_path / "out.bin", intermediate), intermediate,
                         f"{binary.name} {target} ({n},{m})")
        assert result.ok and result.compared == SYNTHETIC_STEPS, result.line()
    assert intermediate["n"] == n and intermediate["m"] == m
