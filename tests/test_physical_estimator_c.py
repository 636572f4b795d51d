"""firmware_templates/core/physical/estimator.c.j2 against the FixedBackend EstimatorProgram:
rendered with the plan measured on the float runs of tests/physical_estimator_record.py, built
warning-free (-Wall -Wextra -Wpedantic -Wconversion -Wsign-conversion -Werror) for the host
under UBSan and ASan and for i386 (-m32, with the 32-bit core's 64/32 division), driven over
the recorded fixed-point calls (tests/c/physical_estimator_driver.c); every state word after
every call equals the Python program's, bit for bit; so do Cortex-M4 and Cortex-M0+ builds
run in the project's emulator (codegen.emulator.count_instructions, unicorn), each printing
its instructions per update. The Cortex-M0+ and M4 objects link no float and no 64-bit multiply
or division helper."""

from __future__ import annotations

import random
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from physical_estimator_record import THREE_LINK, replays

from codegen import emulator
from codegen.constant_words import estimator_table
from codegen.targets import DIV64_HELPERS, MUL64_HELPERS, TARGETS
from codegen.templates import environment, templates_root
from reference.fixed.backend import FixedBackend
from reference.fixed.physical.estimator import EstimatorProgram, firmware_constants

DRIVER = Path(__file__).parent / "c" / "physical_estimator_driver.c"
BENCH = Path(__file__).parent / "c" / "physical_estimator_bench.c"
KINDS = {"start": 0, "update": 1, "gap": 2, "reseed": 3}
WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion",
            "-Werror")
BUILDS = {
    "host": ("-O1", "-g", "-fsanitize=undefined,address", "-fno-sanitize-recover=all"),
    "i386": ("-m32", "-O2", "-DQMATH_DIV64=0"),
}


def render(arm: str, folder: Path) -> Path:
    """estimator.c and .h rendered for the recorded runs' plan of ``arm``, with qmath.h and
    constant_words.h."""
    r = replays(arm)
    context = firmware_constants(EstimatorProgram(FixedBackend(r.plan), r.constants))
    env = environment(templates_root())
    for name in ("estimator.c", "estimator.h"):
        template = env.get_template(f"core/physical/{name}.j2")
        (folder / name).write_text(template.render(est=context,
                                                   constant_table=estimator_table(context)))
    for name in ("qmath.h", "constant_words.h"):
        (folder / name).write_text((templates_root() / "core" / name).read_text())
    return folder


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> Path:
    return render("paper-two-link", tmp_path_factory.mktemp("estimator"))


#: the recorded call kinds as the driver reads them: the law's spike gate calls the
#: estimator's gap (tests/physical_estimator_record.py replays it so)
DRIVER_KIND = {"spike": "gap"}


def calls_file(folder: Path, label: str, arm: str = "paper-two-link") -> Path:
    lines = [" ".join([DRIVER_KIND.get(kind, kind), *map(str, residual), *map(str, phi)])
             if residual else DRIVER_KIND.get(kind, kind)
             for kind, residual, phi in ((c[0], *(c[1:] or (None, None)))
                                         for c in replays(arm).fixed_inputs[label])]
    path = folder / f"{label.split(',')[0].replace(' ', '_')}.calls"
    path.write_text("\n".join(lines) + "\n")
    return path


def check_driver(sources: Path, build: str, arm: str) -> None:
    """Build the driver with ``build``'s flags and compare every call of every run of ``arm``."""
    binary = sources / f"driver_{build}"
    subprocess.run(["gcc", *WARNINGS, *BUILDS[build], f"-I{sources}", str(sources /
                    "estimator.c"), str(DRIVER), "-o", str(binary)], check=True)
    r = replays(arm)
    for label, expected in r.fixed.items():
        result = subprocess.run([str(binary), str(calls_file(sources, label, arm))],
                                capture_output=True, text=True, check=True)
        lines = result.stdout.splitlines()
        assert lines[-1] == "saturations 0"
        assert len(lines) - 1 == len(expected)
        for index, (line, state) in enumerate(zip(lines, expected, strict=False)):
            assert line == " ".join(map(str, state[5])), f"{label}: call {index}"


@pytest.mark.parametrize("build", [pytest.param("host", marks=pytest.mark.needs("gcc")),
                                   pytest.param("i386", marks=pytest.mark.needs("gcc"))])
def test_generated_estimator_is_the_fixed_program_bit_for_bit(sources, build):
    check_driver(sources, build, "paper-two-link")


def stress_calls(seed: int = 5, count: int = 400) -> list[tuple]:
    """Calls far outside the plan: recorded 12-bit inputs scaled up to 1e5 times, 1 in 10 with
    an entry at INT32_MIN, INT32_MAX or 0, and random gaps and reseeds (saturations on every
    path: the filters, the errors, the projection's ratios, the energies' accumulator)."""
    rng = random.Random(seed)
    recorded = [c for c in replays().fixed_inputs["12-bit encoders"] if len(c) > 1]

    def word(value: float) -> int:
        return max(-(2**31), min(2**31 - 1, int(value)))

    calls = [("start", *recorded[0][1:])]
    for _ in range(count):
        draw = rng.random()
        if draw < 0.05:
            calls.append(("gap",) if draw < 0.03 else ("reseed",))
            continue
        _, residual, phi = rng.choice(recorded)
        scale = rng.choice([1, 1, 1, 10, 100, 1000, 1e5])
        values = [word(v * scale) for v in (*residual, *phi)]
        if rng.random() < 0.1:
            values[rng.randrange(len(values))] = rng.choice([-(2**31), 2**31 - 1, 0])
        calls.append(("update", values[:len(residual)], values[len(residual):]))
    return calls


@pytest.mark.needs("gcc")
def test_saturations_are_the_programs_too(sources):
    """Every saturation path of the C counts and clips as the Python program does."""
    r = replays()
    backend = FixedBackend(r.plan)
    program = EstimatorProgram(backend, r.constants)
    state = program.initial_state()
    calls, expected = stress_calls(), []
    for kind, *inputs in calls:
        getattr(program, kind)(state, *inputs)
        expected.append(" ".join(map(str, state.flat())))
    assert backend.sat.total() > 1000                  # the paths are exercised
    path = sources / "stress.calls"
    path.write_text("\n".join(" ".join([kind, *(str(v) for part in inputs for v in part)])
                              for kind, *inputs in calls) + "\n")
    binary = sources / "driver_stress"
    subprocess.run(["gcc", *WARNINGS, *BUILDS["host"], f"-I{sources}",
                    str(sources / "estimator.c"), str(DRIVER), "-o", str(binary)], check=True)
    lines = subprocess.run([str(binary), str(path)], capture_output=True, text=True,
                           check=True).stdout.splitlines()
    assert lines[:-1] == expected
    assert lines[-1] == f"saturations {backend.sat.total()}"


@pytest.mark.needs("gcc")
def test_generated_estimator_for_the_three_link_arm_is_the_fixed_program(tmp_path):
    """n = 3, m = 2: 8 parameters, 5 rows, 12 regressor entries; host build (UBSan, ASan)."""
    check_driver(render(THREE_LINK, tmp_path), "host", THREE_LINK)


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


#: each Cortex-M core's linker script (the family shares hal/cortex_m4's startup)
LINKER_SCRIPTS = {"cortex-m4": "cortex_m4/stm32f405.ld",
                  "cortex-m0plus": "cortex_m0plus/microbit.ld"}


def cortex_m_elf(sources: Path, target: str) -> Path:
    """The estimator and the bench shell linked bare-metal with the Cortex-M HAL's startup."""
    spec, hal = TARGETS[target], templates_root() / "hal"
    elf = sources / f"bench_{target}.elf"
    subprocess.run([spec.cc, *WARNINGS, *spec.cflags, f"-I{sources}", f"-I{hal / 'cortex_m4'}",
                    str(sources / "estimator.c"), str(BENCH), str(hal / "cortex_m4" /
                                                                  "startup.c"),
                    str(hal / "cortex_m4" / "startup_memory.c"),
                    str(hal / "cortex_m4" / "libc_min.c"), "-nostdlib", "-T",
                    str(hal / LINKER_SCRIPTS[target]),
                    "-Wl,--gc-sections", *(f"-Wl,-u,{name}" for name in (
                        "bench_init", "bench_step", "bench_call")), "-lgcc", "-o", str(elf)],
                   check=True)
    return elf


def bench_calls(label: str) -> list[tuple[bytes]]:
    r = replays()
    rows, entries = r.constants.n + r.constants.m, 2 * r.constants.n + 3 * r.constants.m
    packed = []
    for call in r.fixed_inputs[label]:
        words = [KINDS[call[0]], *(call[1] if len(call) > 1 else [0] * rows),
                 *(call[2] if len(call) > 1 else [0] * entries)]
        packed.append((struct.pack(f"<{len(words)}i", *words),))
    return packed


@pytest.mark.parametrize("target", [pytest.param(t, marks=pytest.mark.needs(TARGETS[t].cc))
                                    for t in LINKER_SCRIPTS])
def test_cortex_m_estimator_is_the_fixed_program_bit_for_bit(sources, target, capsys):
    """In unicorn's model of the core (a Cortex-M0 for the M0+: it faults on SMULL, SDIV)."""
    label = "payload 2 kg"
    r = replays()
    elf = cortex_m_elf(sources, target)
    calls = bench_calls(label)
    words = len(r.fixed[label][0][5])
    result = emulator.count_instructions(elf, calls, function="bench_call",
                                         setup=("bench_init",), out_size=4 * (words + 1),
                                         target=target)
    for index, (output, state) in enumerate(zip(result.outputs, r.fixed[label], strict=True)):
        *got, saturations = struct.unpack(f"<{words + 1}i", output)
        assert got == list(state[5]) and saturations == 0, f"call {index}"
    steps = emulator.count_instructions(elf, calls[:200], function="bench_step",
                                        setup=("bench_init",), out_size=4 * r.constants.size,
                                        target=target)
    per_call = np.array(steps.per_call)
    updates = per_call[1:]                       # every update of this run learns (no gap)
    with capsys.disabled():
        print(f"\n{target} instructions: start {per_call[0]}, update mean {updates.mean():.0f}, "
              f"max {updates.max()}; stack {steps.stack_bytes} bytes")
