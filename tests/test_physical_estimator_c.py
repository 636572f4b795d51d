"""firmware_templates/core/physical/estimator.c.j2 against the FixedBackend EstimatorProgram:
rendered with the plan measured on the float runs of tests/physical_estimator_record.py, built
warning-free (-Wall -Wextra -Wpedantic -Wconversion -Wsign-conversion -Werror) for the host
under UBSan and ASan and for i386 (-m32, with the 32-bit core's 64/32 division), driven over
the recorded fixed-point calls (tests/c/physical_estimator_driver.c); every state word after
every call equals the Python program's, bit for bit. The Cortex-M0+ and M4 objects link no
float and no 64-bit multiply or division helper."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from physical_estimator_record import replays

from codegen import emulator
from codegen.targets import DIV64_HELPERS, MUL64_HELPERS, TARGETS
from codegen.templates import environment, templates_root
from reference.fixed.backend import FixedBackend
from reference.fixed.physical.estimator import EstimatorProgram, firmware_constants

DRIVER = Path(__file__).parent / "c" / "physical_estimator_driver.c"
WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion",
            "-Werror")
BUILDS = {
    "host": ("-O1", "-g", "-fsanitize=undefined,address", "-fno-sanitize-recover=all"),
    "i386": ("-m32", "-O2", "-DQMATH_DIV64=0"),
}


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> Path:
    """estimator.c and .h rendered for the recorded runs' plan, with qmath.h beside them."""
    r = replays()
    context = firmware_constants(EstimatorProgram(FixedBackend(r.plan), r.constants))
    folder = tmp_path_factory.mktemp("estimator")
    env = environment(templates_root())
    for name in ("estimator.c", "estimator.h"):
        (folder / name).write_text(env.get_template(f"core/physical/{name}.j2").render(**context))
    (folder / "qmath.h").write_text((templates_root() / "core" / "qmath.h").read_text())
    return folder


def calls_file(folder: Path, label: str) -> Path:
    lines = [" ".join([kind, *map(str, residual), *map(str, phi)]) if residual else kind
             for kind, residual, phi in ((c[0], *(c[1:] or (None, None)))
                                         for c in replays().fixed_inputs[label])]
    path = folder / f"{label.split(',')[0].replace(' ', '_')}.calls"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("build", [pytest.param("host", marks=pytest.mark.needs("gcc")),
                                   pytest.param("i386", marks=pytest.mark.needs("gcc"))])
def test_generated_estimator_is_the_fixed_program_bit_for_bit(sources, build):
    binary = sources / f"driver_{build}"
    subprocess.run(["gcc", *WARNINGS, *BUILDS[build], f"-I{sources}", str(sources /
                    "estimator.c"), str(DRIVER), "-o", str(binary)], check=True)
    r = replays()
    for label, expected in r.fixed.items():
        result = subprocess.run([str(binary), str(calls_file(sources, label))],
                                capture_output=True, text=True, check=True)
        lines = result.stdout.splitlines()
        assert lines[-1] == "saturations 0"
        assert len(lines) - 1 == len(expected)
        for index, (line, state) in enumerate(zip(lines, expected, strict=False)):
            assert line == " ".join(map(str, state[5])), f"{label}: call {index}"


@pytest.mark.parametrize("target", [pytest.param(t, marks=pytest.mark.needs(TARGETS[t].cc))
                                    for t in ("cortex-m0plus", "cortex-m4")])
def test_the_cortex_m_objects_hold_no_float_and_no_64_bit_helper(sources, target):
    spec = TARGETS[target]
    obj = sources / f"estimator_{target}.o"
    subprocess.run([spec.cc, *WARNINGS, *spec.cflags, "-O2", "-c", str(sources / "estimator.c"),
                    "-o", str(obj)], check=True)
    assert emulator.float_helpers(obj, target=target) == []
    assert emulator.float_instructions(obj, target=target) == []
    forbidden = DIV64_HELPERS + (MUL64_HELPERS if target == "cortex-m0plus" else ())
    assert emulator.library_helpers(obj, names=forbidden, target=target) == []
    assert emulator.library_helpers(obj, names=("est_update",), target=target) == ["est_update"]
