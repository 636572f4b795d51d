"""Build and run the libFuzzer harnesses of the generated firmware; keep what they find.

Two harnesses (C sources in ``tests/fuzz/``), each compiled with clang
``-fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all`` against a firmware folder
generated afresh for one size:

``protocol``
    the frame decoder and input assembler (``protocol_feed``) on a sequence of arbitrary CAN
    frames, then the controller's input path (``ctrl_step`` on every completed step, torque
    and status packing), with explicit invariants (``tests/fuzz/fuzz_protocol.c``).
``ctrl``
    ``ctrl_step`` alone on arbitrary sensor and setpoint words for many steps
    (``tests/fuzz/fuzz_ctrl.c``).

Sizes: ``2-1`` is the paper arm (generated with the golden scaling plan), the others are
synthetic controllers (``codegen.synthetic``).  A harness is named ``<kind>-<n>-<m>``.  Seed
corpora are frames and inputs encoded by :mod:`codegen.protocol` and the Python models.  A
crashing input is copied to ``tests/fuzz/regressions/<harness>/`` (with the sanitizer report
beside it as ``<name>.txt``), which :func:`replay` runs again through the harness binary.

Layout of the output folder ``DIR``::

    DIR/<n>-<m>/firmware/        the generated firmware (codegen.generate), fuzz_limits.h
    DIR/<harness>/<harness>      the fuzzer binary
    DIR/<harness>/seeds/         the seed corpus (rewritten on every build)
    DIR/<harness>/corpus/        what libFuzzer added (kept between runs)
    DIR/<harness>/artifacts/     crash-*, timeout-*, leak-*, oom-* inputs
    DIR/<harness>/fuzz.log       the last run's output
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import shutil
import struct
import subprocess
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

from reference.errors import RunFailedError

from . import protocol as P

REPO = Path(__file__).resolve().parent.parent
FUZZ_SOURCES = REPO / "tests" / "fuzz"
REGRESSIONS = FUZZ_SOURCES / "regressions"
PAPER_PLAN = REPO / "tests" / "golden" / "paper-two-link" / "plan.json"

KINDS = ("protocol", "ctrl")
DEFAULT_SIZES = ((2, 1), (6, 6))
SANITIZE = ("-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=all")
CFLAGS = ("-std=c99", "-g", "-O1", "-fno-omit-frame-pointer", "-Wall", "-Wextra",
          "-Wpedantic", "-Wconversion", "-Wsign-conversion")
SOURCES = {"protocol": ("core/ctrl.c", "core/ctrl_constant_words.c", "core/trig.c",
                        "protocol/can_protocol.c"),
           "ctrl": ("core/ctrl.c", "core/trig.c")}
ARTIFACT_PREFIXES = ("crash-", "timeout-", "leak-", "oom-")
#: one record of the protocol harness: control byte, id u32, dlc u8, data[8]
PROTOCOL_RECORD = 14
CTL_SEAL, CTL_TICK, CTL_BLOCK, CTL_INIT = 0x01, 0x02, 0x04, 0x08
CTRL_INIT, CTRL_DELTA = 0x01, 0x02
SEED_STEPS = 20
ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:symbolize=1",
       "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1:symbolize=1"}


class FuzzError(RunFailedError):
    """clang or libFuzzer is missing, or a harness does not build."""


# ---------------------------------------------------------------------------------------------
# Sizes and their firmware


@dataclass(frozen=True)
class Size:
    """One firmware configuration: the paper arm for (2, 1), a synthetic controller otherwise."""

    n: int
    m: int

    @property
    def label(self) -> str:
        return f"{self.n}-{self.m}"

    @property
    def is_paper(self) -> bool:
        return (self.n, self.m) == (2, 1)

    @classmethod
    def parse(cls, text: str) -> Size:
        match = re.fullmatch(r"\s*(\d+)\s*[-,x]\s*(\d+)\s*", text)
        if not match:
            raise ValueError(f"size {text!r}: expected N-M, e.g. 2-1 or 6-6")
        size = cls(int(match.group(1)), int(match.group(2)))
        if not size.is_paper and not (2 <= size.n <= 6 and 1 <= size.m <= size.n):
            raise ValueError(f"size {text!r}: 2-1 (paper arm) or 2 <= N <= 6, 1 <= M <= N")
        return size


@dataclass
class Firmware:
    """A generated folder and the integer inputs of a short run, for the seeds."""

    size: Size
    folder: Path
    intermediate: dict
    protocol: P.Protocol
    inputs: list[tuple[list[int], list[int], list[int]]]  # (q, delta, p) per step


def generate_firmware(size: Size, folder: Path, steps: int = SEED_STEPS) -> Firmware:
    """Generate the host firmware of ``size`` into ``folder`` (afresh) and record inputs."""
    from reference.fixed.plan import ScalingPlan, propose_plan

    from .generate import generate, generate_synthetic
    from .synthetic import integer_inputs, synthetic_constants, synthetic_inputs, synthetic_plan

    folder = Path(folder)
    if folder.exists():
        shutil.rmtree(folder)
    if size.is_paper:
        # the paper's law on the stored paper plan (the decoders and input path are the same
        # for every law)
        plan = (ScalingPlan.load(PAPER_PLAN) if PAPER_PLAN.is_file()
                else propose_plan(adaptation="paper"))
        intermediate = generate("paper-two-link", "host", folder, plan, adaptation="paper")
        inputs = _paper_inputs(plan, steps)
    else:
        constants = synthetic_constants(size.n, size.m)
        floats = synthetic_inputs(constants, 200)
        plan = synthetic_plan(constants, floats)
        intermediate, _ = generate_synthetic(size.n, size.m, "host", folder, plan)
        q, delta, p = integer_inputs(floats[:steps], intermediate["formats"]["endpoint"])
        inputs = list(zip(q, delta, p, strict=True))
    protocol = P.describe_protocol(size.n, size.m,
                                   endpoint_frac=intermediate["formats"]["endpoint"],
                                   torque_frac=intermediate["formats"]["torque"])
    write_limits(intermediate, folder / "fuzz_limits.h")
    return Firmware(size, folder, intermediate, protocol,
                    [([int(v) for v in q], [int(v) for v in d], [int(v) for v in p])
                     for q, d, p in inputs])


def _paper_inputs(plan, steps: int):
    """The integer inputs of the first ``steps`` steps of the paper arm's fixed-point loop."""
    from reference.cases import Scenario
    from reference.fixed.backend import FixedBackend
    from reference.fixed.controller import ProgramController

    scenario = Scenario.load()
    short = Scenario(scenario.arm, replace(scenario.options,
                                           duration=steps * scenario.options.period))
    controller = ProgramController(short, FixedBackend(plan.fracs()))
    short.run(controller)
    io = controller.io
    return list(zip(io.q_sensor, io.delta_sensor, io.setpoint, strict=True))[:steps]


def write_limits(intermediate: dict, path: Path) -> Path:
    """``fuzz_limits.h``: the torque limits and the saturation-counter count of the folder."""
    limits = intermediate["held"]["torque_limit"]
    counters = len(intermediate["signals"]) * len(intermediate["saturation_kinds"])
    if len(limits) != intermediate["n"] or not all(0 < v <= P.INT32_MAX for v in limits):
        raise FuzzError(f"torque limits {limits} are not N positive int32 words")
    path.write_text(
        "/* fuzz_limits.h: generated by codegen/fuzz.py from intermediate.json. */\n"
        "#ifndef FUZZ_LIMITS_H\n#define FUZZ_LIMITS_H\n"
        f"#define FUZZ_TORQUE_LIMIT {{ {', '.join(str(int(v)) for v in limits)} }}\n"
        f"#define FUZZ_SATURATION_COUNTERS {counters}\n"
        "#endif\n")
    return path


# ---------------------------------------------------------------------------------------------
# Seeds


def protocol_record(can_id: int, dlc: int, data: bytes, ctl: int = 0) -> bytes:
    """One record of the protocol harness (see tests/fuzz/fuzz_protocol.c)."""
    data = bytes(data)[:8].ljust(8, b"\0")
    return struct.pack("<BIB", ctl, can_id & 0xFFFFFFFF, dlc & 0xFF) + data


def ctrl_record(q: Sequence[int], delta: Sequence[int], p: Sequence[int], ctl: int = 0) -> bytes:
    """One record of the ctrl harness (see tests/fuzz/fuzz_ctrl.c)."""
    words = [int(v) & 0xFFFFFFFF for v in (*q, *delta, *p)]
    return bytes((ctl,)) + struct.pack(f"<{len(words)}I", *words)


def _steps(proto: P.Protocol, inputs, start: int = 0, *, tick: bool = True,
           alive0: int = 0) -> bytes:
    out = bytearray()
    for k, (q, delta, p) in enumerate(inputs):
        frames = proto.encode_inputs(q, delta, p, step=start + k, alive=(alive0 + k) % 16)
        for j, (can_id, data) in enumerate(frames):
            last = j == len(frames) - 1
            out += protocol_record(can_id, 8, data, CTL_TICK if tick and last else 0)
    return bytes(out)


def protocol_seeds(fw: Firmware) -> dict[str, bytes]:
    """Valid and faulty frame sequences encoded by codegen.protocol."""
    proto, inputs = fw.protocol, fw.inputs
    seeds = {"one-step": _steps(proto, inputs[:1]),
             "steps": _steps(proto, inputs[:8]),
             "wrap": _steps(proto, inputs[:4], start=65534, alive0=14)}
    # a step, then silence until SAFE_STATE, then steps again (answered with zero torque)
    silent = protocol_record(0x7FF, 0, b"", CTL_TICK)  # an unknown frame, then a period
    seeds["safe-state"] = (_steps(proto, inputs[:1]) + silent * (proto.safe_after_missing + 1)
                           + _steps(proto, inputs[1:3], start=1, alive0=1))
    seeds["faults"] = _faulty_traffic(proto, inputs[:10],
                                     random.Random(fw.size.n * 10 + fw.size.m))
    status = proto.encode_status(0, P.Assembler(proto).status_fields(), step=0, alive=0)
    torque = proto.encode_torque([0] * proto.n, step=0, alive=0)
    seeds["foreign"] = (protocol_record(P.ID_STATUS, 8, status)
                        + b"".join(protocol_record(c, 8, d) for c, d in torque)
                        + protocol_record(0x80000110, 8, bytes(8))
                        + protocol_record(0x110, 8, bytes(8), CTL_SEAL | CTL_BLOCK))
    return seeds


def _faulty_traffic(proto: P.Protocol, inputs, rng: random.Random) -> bytes:
    """Steps with one fault each: a dropped, corrupted, repeated, skipped, late or misindexed
    frame (at a random position), with a clean step first."""
    out = bytearray()
    alive = dict.fromkeys((f.can_id for f in proto.input_frames), 0)
    faults = ["ok", "drop", "repeat", "crc", "ok", "dlc", "skip", "old-step", "ok", "index"]
    for k, (q, delta, p) in enumerate(inputs):
        values = [*q, *delta, *p]
        at = rng.randrange(len(values))
        for j, (f, value) in enumerate(zip(proto.input_frames, values, strict=True)):
            data = proto.encode(f.name, value, step=k, alive=alive[f.can_id])
            alive[f.can_id] = (alive[f.can_id] + 1) % 16
            fault = faults[k % len(faults)] if j == at else "ok"
            if fault == "drop":
                continue
            if fault == "crc":
                data = bytes((data[0] ^ 0x5A,)) + data[1:]
            if fault == "skip":
                alive[f.can_id] = (alive[f.can_id] + 3) % 16
            if fault in ("old-step", "index"):  # resealed by the harness (CTL_SEAL)
                b = bytearray(data)
                if fault == "old-step":
                    b[2:4] = ((k - 1) & 0xFFFF).to_bytes(2, "little")
                else:
                    b[1] = (b[1] & 0x0F) | ((f.index + 1) % 16) << 4
                out += protocol_record(f.can_id, 8, bytes(b), CTL_SEAL)
                continue
            out += protocol_record(f.can_id, 7 if fault == "dlc" else 8, data)
            if fault == "repeat":
                out += protocol_record(f.can_id, 8, data)
        out += protocol_record(0x7FF, 8, bytes(8), CTL_TICK)
    return bytes(out)


def ctrl_seeds(fw: Firmware) -> dict[str, bytes]:
    """The recorded integer inputs, a slow ramp from them, and extreme words."""
    n, m = fw.size.n, fw.size.m
    inputs = fw.inputs
    seeds = {"run": b"".join(ctrl_record(*step) for step in inputs)}
    q, delta, p = inputs[0]
    ramp = ctrl_record(q, delta, p)
    ramp += ctrl_record([1 << 16] * n, [1 << 12] * m, [-(1 << 16)] * n,
                        CTRL_DELTA | 1 << 2 | 0xF0) * 4
    seeds["ramp"] = ramp
    extremes = [P.INT32_MIN, P.INT32_MAX, 0, -1]
    seeds["extremes"] = b"".join(
        ctrl_record([v] * n, [v] * m, [extremes[(k + 1) % 4]] * n, 0x30)
        for k, v in enumerate(extremes))
    seeds["reinit"] = ctrl_record(q, delta, p, 0x70) + ctrl_record(q, delta, p, CTRL_INIT)
    return seeds


# ---------------------------------------------------------------------------------------------
# Building


@dataclass(frozen=True)
class Harness:
    """One built fuzzer."""

    kind: str
    size: Size
    binary: Path
    folder: Path
    max_len: int

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.size.label}"

    @property
    def seeds(self) -> Path:
        return self.folder / "seeds"

    @property
    def corpus(self) -> Path:
        return self.folder / "corpus"

    @property
    def artifacts(self) -> Path:
        return self.folder / "artifacts"


def harness_name(kind: str, size: Size) -> str:
    return f"{kind}-{size.label}"


def find_clang() -> str:
    """The clang that links libFuzzer here (FuzzError with the apt line if none)."""
    for candidate in (os.environ.get("CLANG"), "clang", "clang-14"):
        if candidate and shutil.which(candidate):
            return candidate
    raise FuzzError("clang is not installed (apt-get install -y --no-install-recommends "
                    "clang libclang-rt-14-dev)")


def max_len(kind: str, size: Size) -> int:
    """Input size bound: 16 steps of every input frame, or 32 ctrl records (up to 512 steps)."""
    words = 2 * size.n + size.m
    return PROTOCOL_RECORD * words * 16 if kind == "protocol" else (1 + 4 * words) * 32


def build_harness(kind: str, fw: Firmware, out: Path, clang: str | None = None,
                  seeds: dict[str, bytes] | None = None) -> Harness:
    """Compile harness ``kind`` against the firmware folder; writes its seed corpus (``seeds``,
    by default :func:`protocol_seeds` or :func:`ctrl_seeds` of ``fw``)."""
    if kind not in KINDS:
        raise ValueError(f"harness kind {kind!r}: one of {', '.join(KINDS)}")
    clang = clang or find_clang()
    folder = Path(out) / harness_name(kind, fw.size)
    folder.mkdir(parents=True, exist_ok=True)
    binary = folder / harness_name(kind, fw.size)
    command = [clang, *CFLAGS, *SANITIZE, "-I", str(fw.folder), "-I", str(fw.folder / "core"),
               "-I", str(fw.folder / "protocol"), "-I", str(FUZZ_SOURCES),
               str(FUZZ_SOURCES / f"fuzz_{kind}.c"),
               *(str(fw.folder / s) for s in SOURCES[kind]), "-o", str(binary)]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise FuzzError(f"{binary.name}: build failed:\n{done.stderr[-4000:]}")
    harness = Harness(kind, fw.size, binary, folder, max_len(kind, fw.size))
    if harness.seeds.exists():
        shutil.rmtree(harness.seeds)
    harness.seeds.mkdir()
    if seeds is None:
        seeds = protocol_seeds(fw) if kind == "protocol" else ctrl_seeds(fw)
    for name, data in seeds.items():
        (harness.seeds / name).write_bytes(data[: harness.max_len])
    harness.corpus.mkdir(exist_ok=True)
    harness.artifacts.mkdir(exist_ok=True)
    return harness


def build_all(out: Path, sizes: Iterable[Size] = tuple(Size(*s) for s in DEFAULT_SIZES),
              kinds: Iterable[str] = KINDS, jobs: int = 2) -> list[Harness]:
    """Generate every size's firmware afresh and build every harness against it."""
    out = Path(out)
    clang = find_clang()
    kinds = tuple(kinds)
    firmwares = [generate_firmware(size, out / size.label / "firmware") for size in sizes]
    tasks = [(kind, fw) for fw in firmwares for kind in kinds]
    with ThreadPoolExecutor(max(1, jobs)) as pool:
        return list(pool.map(lambda t: build_harness(t[0], t[1], out, clang), tasks))


# ---------------------------------------------------------------------------------------------
# Running


@dataclass
class FuzzResult:
    """One run of one harness: libFuzzer's final figures and what it found."""

    harness: str
    returncode: int
    seconds: float
    executions: int = 0
    exec_per_second: float = 0.0
    coverage: int = 0           # cov: instrumented edges reached
    features: int = 0           # ft:
    corpus_units: int = 0
    new_units: int = 0
    peak_rss_mb: int = 0
    artifacts: list[Path] = field(default_factory=list)
    saved: list[Path] = field(default_factory=list)
    report: str = ""            # the sanitizer / invariant report of a finding
    log: Path | None = None

    @property
    def crashed(self) -> bool:
        return bool(self.artifacts) or self.returncode != 0

    def describe(self) -> str:
        finding = (f"CRASH ({', '.join(p.name for p in self.artifacts) or 'no artifact'})"
                   if self.crashed else "no finding")
        return (f"{self.harness:<14s} {self.executions:>10,d} execs {self.exec_per_second:>9,.0f}"
                f"/s  cov {self.coverage:>4d}  ft {self.features:>5d}  corpus "
                f"{self.corpus_units:>4d}  {self.seconds:6.1f} s  {finding}")


_STATUS = re.compile(r"^#(\d+)\s+\w+\s+cov: (\d+) ft: (\d+) corp: (\d+)/", re.M)
_STAT = re.compile(r"^stat::(\w+):\s+(\d+)", re.M)
_ARTIFACT = re.compile(r"Test unit written to (\S+)")


def parse_output(text: str) -> dict[str, int]:
    """The figures of a libFuzzer log: the last status line and the -print_final_stats block."""
    figures: dict[str, int] = {}
    lines = _STATUS.findall(text)
    if lines:
        runs, cov, ft, corp = (int(v) for v in lines[-1])
        figures.update(runs=runs, cov=cov, ft=ft, corp=corp)
    for key, value in _STAT.findall(text):
        figures[key] = int(value)
    return figures


def _report(text: str) -> str:
    """The part of the log that says what went wrong (sanitizer or invariant report)."""
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines)
              if "invariant violated" in line or "runtime error:" in line
              or line.startswith("==") and "ERROR:" in line]
    if not starts:
        return "\n".join(lines[-30:])
    end = next((i for i in range(starts[0], len(lines)) if "Test unit written" in lines[i]),
               len(lines) - 1)
    return "\n".join(lines[starts[0]: end + 1])


def run_harness(h: Harness, *, runs: int | None = None, seconds: float | None = None,
                seed: int = 1, extra: Sequence[str] = ()) -> FuzzResult:
    """Fuzz ``h`` for ``runs`` executions and/or ``seconds`` (whichever ends first)."""
    if runs is None and seconds is None:
        seconds = 30
    command = [str(h.binary), f"-seed={seed}", f"-max_len={h.max_len}", "-timeout=10",
               "-rss_limit_mb=2048", "-print_final_stats=1",
               f"-artifact_prefix={h.artifacts}/", *extra]
    if runs is not None:
        command.append(f"-runs={int(runs)}")
    if seconds is not None:
        command.append(f"-max_total_time={max(1, round(seconds))}")
    command += [str(h.corpus), str(h.seeds)]
    before = set(_artifacts(h.artifacts))
    start = time.monotonic()
    done = subprocess.run(command, capture_output=True, text=True, check=False,
                          env={**os.environ, **ENV})
    elapsed = time.monotonic() - start
    text = done.stdout + done.stderr
    log = h.folder / "fuzz.log"
    log.write_text(text)
    figures = parse_output(text)
    executions = figures.get("number_of_executed_units", figures.get("runs", 0))
    written = [Path(p) for p in _ARTIFACT.findall(text)]
    artifacts = sorted({*[p for p in written if p.is_file()],
                        *(set(_artifacts(h.artifacts)) - before)})
    result = FuzzResult(
        h.name, done.returncode, elapsed, executions,
        executions / elapsed if elapsed > 0 else 0.0, figures.get("cov", 0),
        figures.get("ft", 0), figures.get("corp", 0), figures.get("new_units_added", 0),
        figures.get("peak_rss_mb", 0), artifacts, log=log)
    if result.crashed:
        result.report = _report(text)
    return result


def _artifacts(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.startswith(ARTIFACT_PREFIXES)] \
        if folder.is_dir() else []


def minimize(h: Harness, crash: Path, seconds: float = 20) -> Path:
    """A smaller input with the same crash (libFuzzer -minimize_crash); ``crash`` if none."""
    target = crash.with_name(f"minimized-{crash.name}")
    subprocess.run([str(h.binary), "-minimize_crash=1", f"-max_total_time={round(seconds)}",
                    f"-exact_artifact_path={target}", str(crash)], capture_output=True,
                   check=False, env={**os.environ, **ENV})
    return target if target.is_file() and target.stat().st_size <= crash.stat().st_size \
        else crash


def save_findings(h: Harness, result: FuzzResult, regressions: Path = REGRESSIONS, *,
                  minimize_seconds: float = 20) -> list[Path]:
    """Copies every finding (minimized) to ``regressions/<harness>/`` with its report."""
    folder = Path(regressions) / h.name
    saved = []
    for artifact in result.artifacts:
        small = minimize(h, artifact, minimize_seconds) if minimize_seconds > 0 else artifact
        data = small.read_bytes()
        kind = artifact.name.split("-", 1)[0]
        folder.mkdir(parents=True, exist_ok=True)
        target = folder / f"{kind}-{hashlib.sha1(data).hexdigest()[:16]}"
        target.write_bytes(data)
        replayed = replay(h, [target])
        target.with_suffix(".txt").write_text(
            f"harness {h.name}; found by libFuzzer ({artifact.name}), {len(data)} bytes\n"
            f"input (hex): {data.hex()}\n\n{_report(replayed.output) or result.report}\n")
        saved.append(target)
    result.saved = saved
    return saved


@dataclass
class Replay:
    harness: str
    files: list[Path]
    returncode: int
    output: str

    @property
    def ok(self) -> bool:
        return self.returncode == 0


def regression_inputs(name: str, regressions: Path = REGRESSIONS) -> list[Path]:
    """The saved inputs of harness ``name`` (every file but reports and dotfiles)."""
    folder = Path(regressions) / name
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix not in (".txt", ".md") and not p.name.startswith("."))


def replay(h: Harness, files: Sequence[Path]) -> Replay:
    """Runs each file once through the harness (libFuzzer's file mode); ok if none crashes."""
    files = [Path(f) for f in files]
    if not files:
        return Replay(h.name, [], 0, "")
    done = subprocess.run([str(h.binary), "-timeout=10", "-rss_limit_mb=2048",
                           *(str(f) for f in files)], capture_output=True, text=True,
                          check=False, env={**os.environ, **ENV})
    return Replay(h.name, files, done.returncode, done.stdout + done.stderr)


def fuzz(harnesses: Sequence[Harness], *, runs: int | None = None,
         seconds: float | None = None, jobs: int = 1, seed: int = 1,
         save: Path | None = REGRESSIONS, minimize_seconds: float = 20,
         progress: Callable[[FuzzResult], None] | None = None) -> list[FuzzResult]:
    """Runs every harness (``jobs`` at a time); saves findings under ``save`` (None: don't)."""

    def one(h: Harness) -> FuzzResult:
        result = run_harness(h, runs=runs, seconds=seconds, seed=seed)
        if result.crashed and save is not None:
            save_findings(h, result, save, minimize_seconds=minimize_seconds)
        if progress is not None:
            progress(result)
        return result

    with ThreadPoolExecutor(max(1, jobs)) as pool:
        return list(pool.map(one, harnesses))


def write_summary(results: Sequence[FuzzResult], path: Path) -> Path:
    """``fuzz.json``: the figures of every harness."""
    rows = [{"harness": r.harness, "executions": r.executions, "seconds": round(r.seconds, 3),
             "exec_per_second": round(r.exec_per_second, 1), "coverage": r.coverage,
             "features": r.features, "corpus": r.corpus_units, "new_units": r.new_units,
             "peak_rss_mb": r.peak_rss_mb, "crashed": r.crashed,
             "findings": [str(p) for p in r.saved or r.artifacts]} for r in results]
    path.write_text(json.dumps(rows, indent=1) + "\n")
    return path
