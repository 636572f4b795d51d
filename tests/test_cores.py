"""The bare-metal cores beside the Cortex-M4: Cortex-M0+, Cortex-M33 and RV32IMC.

Each is built from the same core and its HAL (codegen/targets.py) and run in its qemu machine
(microbit, mps2-an505, virt): the paper arm's closed loop and the synthetic Table 2 sizes are
bit-exact with the Python model; the images hold no floating point and none of the libgcc
helpers the core must not need there (64-bit division everywhere, 64-bit multiply on
ARMv6-M); qmath.h's operations equal reference/fixed/qformat.py at the extremes on each
target, and natively with the 32-bit-core code paths (products from 16-bit halves, software
clz, 64/32 division by 16-bit digits) under UBSan and ASan.
"""

from __future__ import annotations

import random
import re
import shutil
import struct
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from test_qmath_c import cases

from codegen import emulator
from codegen.build import build
from codegen.generate import generate, generate_synthetic
from codegen.render import templates_root
from codegen.synthetic import integer_inputs, synthetic_constants, synthetic_inputs, synthetic_plan
from codegen.targets import DIV64_HELPERS, MUL64_HELPERS, TARGETS
from codegen.verify import compare, model_trace, read_outputs, run_target, write_inputs
from reference.fixed.controller import scenario_constants

CORES = ("cortex-m0plus", "cortex-m33", "riscv32")
DRIVER = Path(__file__).parent / "c" / "qmath_record_driver.c"
RECORD_WORDS = 68


def needs(target: str):
    """The compiler and emulator of ``target``, through the one missing-tool rule
    (tests/needed_tools.py: a failure under CI, a skip elsewhere)."""
    return pytest.mark.needs(TARGETS[target].cc, TARGETS[target].machine.qemu)


CORE_PARAMS = [pytest.param(target, marks=needs(target)) for target in CORES]


class AheadBuilds:
    """Builds started ahead, two at a time: one bare-metal build is one compiler process, so
    two keep both cores of a 2-core machine busy. ``get(key)`` waits for that build (and
    raises what it raised); a key whose compiler is missing is not started ahead (its test is
    skipped or failed by its ``needs`` mark before it asks)."""

    def __init__(self, jobs: dict, workers: int = 2):
        self.pool = ThreadPoolExecutor(workers)
        self.futures = {key: self.pool.submit(job) for key, job in jobs.items()}

    def get(self, key):
        return self.futures[key].result()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def installed(target: str) -> bool:
    return shutil.which(TARGETS[target].cc) is not None


@pytest.fixture(scope="module")
def built(golden_plan, tmp_path_factory):
    """One generated and built paper-arm folder per target, shared by the tests below."""
    def job(target: str):
        def run() -> Path:
            folder = tmp_path_factory.mktemp(target)
            generate("paper-two-link", target, folder, golden_plan, adaptation="paper")
            build(folder)
            return folder
        return run

    builds = AheadBuilds({target: job(target) for target in CORES if installed(target)})
    yield builds.get
    builds.close()


@pytest.mark.parametrize("target", CORE_PARAMS)
def test_bit_exact_over_the_whole_closed_loop(built, golden_plan, golden_closed_loop, target):
    scenario, io = golden_closed_loop
    folder = built(target)
    intermediate = emulator_intermediate(folder)
    trace = model_trace(scenario_constants(scenario), golden_plan.fracs(), intermediate,
                        io.q_sensor, io.delta_sensor, io.setpoint)
    run_target(TARGETS[target], folder / "build" / "verify.elf",
               write_inputs(trace, folder / "in.bin"), folder / "out.bin")
    result = compare(trace, read_outputs(folder / "out.bin", intermediate), intermediate, target)
    assert result.ok, result.line()
    assert result.compared == 1201 and result.saturations == 0


@pytest.mark.parametrize("target", CORE_PARAMS)
def test_start_up_digests_hold_no_copy_of_the_constants(built, target):
    """protocol_rx_init (the CONSTANTS digest) and retain_plan_hash digest every constant word
    streamed through a small buffer: each call's stack high-water mark on the target's core
    stays below a quarter of the words' own size (they were 4 KB on the stack)."""
    from codegen.bench import init_stack

    folder = built(target)
    words = int(re.search(r"#define CTRL_CONSTANT_WORDS \((\d+)\)",
                          (folder / "core" / "ctrl.h").read_text()).group(1))
    assert words > 800                                  # the sin/cos table's 768 among them
    for name, (stack, instructions) in init_stack(folder, target).items():
        assert 0 < stack < words, name                  # bytes, against 4 bytes a word
        assert instructions > words, name               # every word was read


def emulator_intermediate(folder: Path) -> dict:
    from codegen.build import read_intermediate

    return read_intermediate(folder)


@pytest.mark.parametrize("target", CORE_PARAMS)
def test_images_hold_no_floating_point_and_no_forbidden_helper(built, target):
    elf = built(target) / "build" / "verify.elf"
    assert emulator.float_helpers(elf, target=target) == []
    assert emulator.float_instructions(elf, target=target) == []
    forbidden = TARGETS[target].forbidden_helpers
    assert set(DIV64_HELPERS) <= set(forbidden)
    assert emulator.library_helpers(elf, names=forbidden, target=target) == []
    # the checks see what they look for: the same build calls the helpers it links
    assert emulator.library_helpers(elf, names=("ctrl_step", "hal_verify_read"),
                                    target=target) == ["ctrl_step", "hal_verify_read"]


@pytest.mark.parametrize("target", CORE_PARAMS)
def test_the_checks_find_float_and_library_helpers_in_a_bad_object(tmp_path, target):
    spec = TARGETS[target]
    source = tmp_path / "bad.c"
    source.write_text("long long q(long long a, long long b) { return a / b; }\n"
                      "long long p(long long a, long long b) { return a * b; }\n"
                      "float f(float x, int i) { return x * (float)i; }\n")
    arch = [f for f in spec.cflags if f.startswith(("-mcpu", "-march", "-mabi", "-mthumb"))]
    soft = tmp_path / "soft.elf"
    subprocess.run([spec.cc, *arch, "-O2", "-nostdlib", "-Wl,--unresolved-symbols=ignore-all",
                    "-Wl,-e,q", str(source), "-lgcc", "-o", str(soft)], check=True)
    assert emulator.float_helpers(soft, target=target)
    assert emulator.library_helpers(soft, names=DIV64_HELPERS, target=target)
    if target == "cortex-m0plus":
        assert emulator.library_helpers(soft, names=MUL64_HELPERS, target=target)
    hard = tmp_path / "hard.o"
    flags = (["-march=rv32imafc", "-mabi=ilp32f"] if target == "riscv32" else
             [*arch, "-mfloat-abi=hard", "-mfpu=fpv5-sp-d16"] if target == "cortex-m33" else None)
    if flags is not None:                              # the M0+ has no floating-point unit
        subprocess.run([spec.cc, *flags, "-O2", "-c", str(source), "-o", str(hard)], check=True)
        assert emulator.float_instructions(hard, target=target)


SIZES = ((3, 3), (5, 3), (6, 6))
SYNTHETIC_STEPS = 40
SYNTHETIC = [pytest.param(target, n, m, marks=needs(target)) for target in CORES
             for n, m in SIZES]


@pytest.fixture(scope="module")
def synthetic_builds(tmp_path_factory):
    """Every synthetic size generated and built for every core ahead (``AheadBuilds``); the
    inputs and plan of a size are measured once, for its three targets."""
    measured = {}
    for n, m in SIZES:
        constants = synthetic_constants(n, m)
        floats = synthetic_inputs(constants, SYNTHETIC_STEPS)
        measured[n, m] = floats, synthetic_plan(constants, floats)

    def job(target: str, n: int, m: int):
        def run():
            folder = tmp_path_factory.mktemp(f"{target}-{n}-{m}")
            floats, plan = measured[n, m]
            intermediate, constants = generate_synthetic(n, m, target, folder, plan)
            return folder, build(folder), intermediate, constants, floats, plan
        return run

    builds = AheadBuilds({(target, n, m): job(target, n, m) for target in CORES
                          for n, m in SIZES if installed(target)})
    yield builds.get
    builds.close()


@pytest.mark.parametrize("target, n, m", SYNTHETIC)
def test_synthetic_table2_sizes_are_bit_exact(synthetic_builds, target, n, m):
    folder, harness, intermediate, constants, floats, plan = synthetic_builds((target, n, m))
    q, delta, setpoint = integer_inputs(floats, plan.fracs()["endpoint"])
    trace = model_trace(constants, plan.fracs(), intermediate, q, delta, setpoint)
    run_target(TARGETS[target], harness, write_inputs(trace, folder / "in.bin"),
               folder / "out.bin")
    result = compare(trace, read_outputs(folder / "out.bin", intermediate), intermediate,
                     f"{target} ({n},{m})")
    assert result.ok and result.compared == SYNTHETIC_STEPS, result.line()
    assert emulator.library_helpers(harness, names=TARGETS[target].forbidden_helpers,
                                    target=target) == []


# ---------------------------------------------------------------------------------------------
# qmath.h at the extremes, as binary records


def product_cases(seed: int = 11, count: int = 400):
    """q_smul64 / q_umul64 on extremes and random words: (text, expected) like cases()."""
    rng = random.Random(seed)
    extremes = [-2**31, -2**31 + 1, -65537, -65536, -1, 0, 1, 65535, 65536, 2**31 - 1]
    for _ in range(count):
        a, b = (rng.choice(extremes) if rng.random() < 0.4 else rng.randint(-2**31, 2**31 - 1)
                for _ in range(2))
        signed = (a * b) & (2**64 - 1)
        unsigned = (a & 0xFFFFFFFF) * (b & 0xFFFFFFFF)
        low = signed & 0xFFFFFFFF
        yield f"M {a} {b}", (low - 2**32 if low >= 2**31 else low, signed >> 32,
                             unsigned >> 32, unsigned & 0xFFFFFFFF, 0)


def constant_factor_cases(seed: int = 13, count: int = 600):
    """q_smul64_k(a, k), the product by a (usually constant) factor: k = +-2^z (a shift on
    ARMv6-M), k = k1 2^16 (two MULS) at k1's extremes, and any other k, times extreme and
    random a; the high word in the word counter's slot. Expected: Python's exact a k."""
    rng = random.Random(seed)
    extremes = [-2**31, -2**31 + 1, -65537, -65536, -65535, -1, 0, 1, 65535, 65536, 2**31 - 1]
    factors = ([s * 2**z for z in range(31) for s in (1, -1)] + [-2**31]
               + [k1 << 16 for k1 in (-2**15, -2**15 + 1, -1, 1, 2**15 - 1, 200, -400)])
    for _ in range(count):
        a = rng.choice(extremes) if rng.random() < 0.4 else rng.randint(-2**31, 2**31 - 1)
        pick = rng.random()
        k = (rng.choice(factors) if pick < 0.6 else
             rng.randint(-2**15, 2**15 - 1) << 16 if pick < 0.8 else
             rng.randint(-2**31, 2**31 - 1))
        product = (a * k) & (2**64 - 1)
        low = product & 0xFFFFFFFF
        yield f"K {a} {k}", (low - 2**32 if low >= 2**31 else low, product >> 32, 0, 0, 0)


def encode(text: str) -> bytes:
    """One driver record from a cases() line (see qmath_record_driver.c)."""
    op, *fields = text.split()
    values = [int(v) for v in fields]
    if op in "LDS":
        values[0] -= 1                                 # count - 1 in the record
    words = [ord(op), *values]
    words += [0] * (RECORD_WORDS - len(words))
    return struct.pack(f"<{RECORD_WORDS}i", *words)


def all_cases():
    return (list(cases(seed=7, count=1500)) + list(product_cases())
            + list(constant_factor_cases()))


def check_driver_outputs(batch, raw: bytes) -> None:
    got = struct.unpack(f"<{len(raw) // 4}i", raw)
    assert len(got) == 5 * len(batch)
    saturating = 0
    for index, (text, expected) in enumerate(batch):
        row = got[5 * index: 5 * index + 5]
        row = (row[0], *(v & 0xFFFFFFFF for v in row[1:]))
        assert row == expected, f"{text}: C {row}, Python {expected}"
        saturating += text[0] not in "MK" and any(expected[1:])
    assert saturating > 100


@pytest.mark.parametrize("target", CORE_PARAMS)
def test_qmath_equals_qformat_at_the_extremes_on_the_target(built, tmp_path, target):
    spec = TARGETS[target]
    folder = built(target)
    elf = tmp_path / "qmath.elf"
    subprocess.run([spec.cc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion",
                    "-Wsign-conversion", "-Werror", *spec.cflags, "-Icore", "-Iverify",
                    *(f"-Ihal/{d}" for d in spec.hal_dirs), "-o", str(elf), str(DRIVER),
                    *spec.verify_sources, *spec.ldflags, *spec.ldlibs], cwd=folder, check=True)
    assert emulator.library_helpers(elf, names=spec.forbidden_helpers, target=target) == []
    batch = all_cases()
    (tmp_path / "in.bin").write_bytes(b"".join(encode(text) for text, _ in batch))
    emulator.run_verify_elf(elf, tmp_path / "in.bin", tmp_path / "out.bin", target=target)
    check_driver_outputs(batch, (tmp_path / "out.bin").read_bytes())


def test_qmath_32_bit_core_paths_natively_under_sanitizers(tmp_path):
    """The ARMv6-M code paths of qmath.h (the RV32IMC ones but the division's digits, which
    test_qmath_c's div32 build takes), forced on the host and checked by UBSan."""
    binary = tmp_path / "qmath_records"
    hal = templates_root() / "hal" / "host" / "hal_verify.c"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O1", "-g",
                    "-fsanitize=undefined,address", "-fno-sanitize-recover=all",
                    "-DQMATH_MUL64=0", "-DQMATH_CLZ=0", "-DQMATH_DIV64=0", "-DQMATH_DIV32=0",
                    f"-I{templates_root() / 'core'}", f"-I{templates_root() / 'verify'}",
                    str(DRIVER), str(hal), "-o", str(binary)], check=True)
    batch = all_cases()
    (tmp_path / "in.bin").write_bytes(b"".join(encode(text) for text, _ in batch))
    subprocess.run([str(binary), str(tmp_path / "in.bin"), str(tmp_path / "out.bin")],
                   check=True)
    check_driver_outputs(batch, (tmp_path / "out.bin").read_bytes())
