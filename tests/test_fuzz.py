"""Fuzzing: Hypothesis properties of the Python protocol, libFuzzer on the generated C.

Python side: :mod:`codegen.protocol`'s decoder and :class:`Assembler` on arbitrary frames
(sealed, corrupted, garbage) raise nothing but the documented ``ProtocolError`` subclasses,
round-trip every frame they accept, and keep their counters consistent (one rejection counted
per rejected frame, none otherwise, never decreasing; a rejected frame changes nothing).

C side (``codegen.fuzz``, clang with libFuzzer, ASan and UBSan): the harnesses of
``tests/fuzz/`` are built against freshly generated firmware for the paper arm (2, 1) and a
synthetic (6, 6), each runs a bounded number of executions with no finding, and every saved
input under ``tests/fuzz/regressions/<harness>/`` (and every seed) replays without a crash.
Deliberately broken copies of the generated C show that a sanitizer report and a violated
invariant are both found, saved, minimized and replayed.
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path

import needed_tools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from codegen import fuzz as F
from codegen import protocol as P

CONFIGS = {(2, 1): (30, 22), (6, 6): (29, 22), (3, 3): (27, 19)}
PROTOCOLS = {nm: P.describe_protocol(*nm, endpoint_frac=e, torque_frac=t, safe_after_missing=3)
             for nm, (e, t) in CONFIGS.items()}
PROPS = settings(max_examples=150, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
RUNS, SECONDS = 20_000, 6  # per harness in CI: whichever ends first


# --------------------------------------------------------------------------------------------
# Python: strategies


@st.composite
def frames(draw, proto: P.Protocol):
    """(can_id, data): a sealed frame of the protocol, maybe corrupted, or plain garbage."""
    choice = draw(st.integers(0, 9))
    if choice == 0:  # anything at all
        return draw(st.integers(0, 2**32 - 1)), draw(st.binary(max_size=12))
    if choice == 1:  # an identifier of the block, random bytes
        return 0x100 + draw(st.integers(0, 0x3F)), draw(st.binary(min_size=8, max_size=8))
    frame = draw(st.sampled_from(proto.frames))
    step = draw(st.integers(0, 12)) + draw(st.sampled_from([0, 0, 65530, 32760]))
    alive = draw(st.integers(0, 15))
    if frame.kind == "status":
        page = draw(st.integers(0, 15))
        body = draw(st.binary(min_size=4, max_size=4))
        payload = bytes((alive | page << 4,)) + (step & 0xFFFF).to_bytes(2, "little") + body
    else:
        index = frame.index if draw(st.integers(0, 7)) else draw(st.integers(0, 15))
        value = draw(st.integers(P.INT32_MIN, P.INT32_MAX))
        payload = (bytes((alive | index << 4,)) + (step & 0xFFFF).to_bytes(2, "little")
                   + (value & 0xFFFFFFFF).to_bytes(4, "little"))
    data = bytes((P.e2e_crc(frame.data_id, payload),)) + payload
    corrupt = draw(st.integers(0, 9))
    if corrupt == 0:
        bit = draw(st.integers(0, 63))
        data = bytes(b ^ (1 << bit % 8 if i == bit // 8 else 0) for i, b in enumerate(data))
    elif corrupt == 1:
        data = data[: draw(st.integers(0, 7))]
    return frame.can_id, data


def lockstep(proto: P.Protocol):
    """Plausible plant traffic: steps of every input frame with small disorder, and ticks."""
    inputs = proto.input_frames

    @st.composite
    def traffic(draw):
        events = []
        alive = {f.can_id: draw(st.integers(0, 15)) for f in inputs}
        step = draw(st.integers(0, 65535))
        for _ in range(draw(st.integers(1, 8))):
            for f in inputs:
                action = draw(st.integers(0, 19))
                if action == 0:
                    continue  # lost
                a = alive[f.can_id]
                if action == 1:
                    a = (a + draw(st.integers(1, 15))) % 16  # skipped counter
                s = step + (draw(st.integers(-2, 2)) if action == 2 else 0)
                value = draw(st.integers(P.INT32_MIN, P.INT32_MAX))
                events.append((f.can_id, proto.encode(f.name, value, step=s % 65536, alive=a)))
                alive[f.can_id] = (a + 1) % 16
                if action == 3:
                    events.append(events[-1])  # repeated
                if action == 4:
                    events.append(draw(frames(proto)))
            events.append(None)  # a control period
            step += draw(st.sampled_from([1, 1, 1, 2, 0]))
        return events

    return traffic()


# --------------------------------------------------------------------------------------------
# Python: properties


def reencode(proto: P.Protocol, decoded: P.Decoded) -> bytes:
    f = decoded.frame
    if f.kind == "status":
        return proto.encode_status(decoded.index, decoded.fields, step=decoded.step,
                                   alive=decoded.alive)
    return proto.encode(f.name, decoded.value, step=decoded.step, alive=decoded.alive)


@pytest.mark.parametrize("nm", sorted(PROTOCOLS))
@given(data=st.data())
@PROPS
def test_decode_raises_only_protocol_errors_in_order_and_round_trips(nm, data):
    proto = PROTOCOLS[nm]
    can_id, raw = data.draw(frames(proto))
    frame = proto.by_id(can_id)
    try:
        decoded = proto.decode(can_id, raw)
    except P.ProtocolError as error:
        # the first failing check in the documented order is the one raised
        if frame is None:
            assert isinstance(error, P.UnknownId)
        elif len(raw) != P.DLC:
            assert isinstance(error, P.BadLength)
        elif P.e2e_crc(frame.data_id, raw[1:]) != raw[0]:
            assert isinstance(error, P.BadCrc)
        else:
            assert isinstance(error, P.BadIndex)
        assert error.reason in set(P.Reject)
        return
    assert decoded.frame is frame and len(raw) == P.DLC
    assert reencode(proto, decoded) == bytes(raw)  # nothing lost, nothing invented
    assert 0 <= decoded.alive <= 15 and 0 <= decoded.step <= 0xFFFF


def check_feed(asm: P.Assembler, can_id: int, raw: bytes) -> None:
    """One feed with every counter and state rule checked against the state before."""
    before = (dict(asm.rejected), asm.steps_dropped, asm.arrived, asm.step, asm.last_done,
              list(asm.values), asm.fault, asm.missing_periods)
    resyncs = asm.resyncs
    done = asm.feed(can_id, raw)
    moved = {r: asm.rejected[r] - before[0][r] for r in P.Reject}
    assert all(d >= 0 for d in moved.values())
    assert 0 <= asm.steps_dropped - before[1] <= 1
    assert asm.candidate_count < asm.resync_after  # nothing holds the receiver longer
    if asm.resyncs != resyncs:  # a lost sequence, followed: SAFE_STATE unless still WAITING
        assert asm.resyncs == resyncs + 1 and asm.last_done is None and done is None
        assert asm.fault == (P.Fault.WAITING if before[6] == P.Fault.WAITING
                             else P.Fault.SAFE_STATE)
        assert asm.missing_periods == before[7]
    else:
        assert (asm.fault, asm.missing_periods) == before[6:]
    if asm.last_error is not None:  # rejected: its reason counted once, nothing else changed
        assert done is None and isinstance(asm.last_error, P.ProtocolError)
        assert moved == {r: int(r == asm.last_error.reason) for r in P.Reject}
        assert (asm.steps_dropped, asm.arrived, asm.step, asm.last_done, asm.values) == (
            before[1], before[2], before[3], before[4], before[5])
        return
    assert sum(moved.values()) == 0
    slot = [f.can_id for f in asm.frames].index(can_id)
    value = proto_value(raw)
    assert asm.values[slot] == value
    if before[4] is not None and asm.last_done is not None:  # the step window
        assert 1 <= (int.from_bytes(raw[2:4], "little") - before[4]) % 65536 <= P.STEP_WINDOW
    if done is not None:
        assert done.step == asm.last_done == int.from_bytes(raw[2:4], "little")
        assert done.values[slot] == value and len(done.values) == len(asm.frames)
        assert asm.arrived == 0 and asm.steps_dropped == before[1]
    else:
        assert asm.arrived >> slot & 1 and asm.arrived != asm.complete_mask


def proto_value(raw: bytes) -> int:
    return int.from_bytes(raw[4:8], "little", signed=True)


def check_tick(asm: P.Assembler, latched: bool) -> bool:
    completed = asm.completed_since_tick
    latched = latched or asm.fault == P.Fault.SAFE_STATE  # (a lost sequence since the tick)
    fault = asm.tick()
    assert fault in set(P.Fault)
    if latched:
        assert fault == P.Fault.SAFE_STATE
    elif completed:
        assert fault == P.Fault.OK and asm.missing_periods == 0
    if asm.last_done is None:
        assert fault == P.Fault.WAITING or asm.resyncs and fault == P.Fault.SAFE_STATE
    if fault == P.Fault.DEGRADED:
        assert 1 <= asm.missing_periods < asm.protocol.safe_after_missing
    if fault == P.Fault.SAFE_STATE:
        assert asm.missing_periods >= asm.protocol.safe_after_missing or asm.resyncs
    return fault == P.Fault.SAFE_STATE


@pytest.mark.parametrize("nm", [(2, 1), (3, 3)])
@given(data=st.data())
@PROPS
def test_assembler_counters_are_consistent_on_lockstep_traffic(nm, data):
    proto = PROTOCOLS[nm]
    asm = P.Assembler(proto)
    latched = False
    for event in data.draw(lockstep(proto)):
        if event is None:
            latched = check_tick(asm, latched)
        else:
            check_feed(asm, *event)
    fields = asm.status_fields()
    assert all(fields[P.REJECT_FIELDS[r]] == asm.rejected[r] for r in P.Reject)


@given(data=st.data())
@PROPS
def test_assembler_never_raises_on_arbitrary_frames(data):
    proto = PROTOCOLS[(2, 1)]
    asm = P.Assembler(proto)
    latched = False
    for _ in range(data.draw(st.integers(1, 40))):
        if data.draw(st.integers(0, 5)) == 0:
            latched = check_tick(asm, latched)
            continue
        can_id, raw = data.draw(frames(proto))
        try:
            asm.accept(can_id, raw)
        except P.ProtocolError:
            pass
        check_feed(asm, can_id, raw)


# --------------------------------------------------------------------------------------------
# C: libFuzzer harnesses


def _clang_with_libfuzzer(tmp: Path) -> str | None:
    try:
        clang = F.find_clang()
    except F.FuzzError:
        return None
    probe = tmp / "probe.c"
    probe.write_text("#include <stddef.h>\n#include <stdint.h>\n"
                     "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n);\n"
                     "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) "
                     "{ (void)d; (void)n; return 0; }\n")
    done = subprocess.run([clang, *F.SANITIZE, str(probe), "-o", str(tmp / "probe")],
                          capture_output=True, check=False)
    return clang if done.returncode == 0 else None


@pytest.fixture(scope="module")
def fuzz_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    if _clang_with_libfuzzer(root) is None:
        needed_tools.missing("clang with libFuzzer")
    return root


@pytest.fixture(scope="module")
def harnesses(fuzz_root):
    return F.build_all(fuzz_root / "build", jobs=2)


@pytest.fixture(scope="module")
def results(harnesses, fuzz_root):
    # longest first, two at a time
    order = sorted(harnesses, key=lambda h: (h.kind != "ctrl", -h.size.n))
    found = F.fuzz(order, runs=RUNS, seconds=SECONDS, jobs=2, save=fuzz_root / "findings",
                   minimize_seconds=5)
    return {r.harness: r for r in found}


def test_every_harness_is_built_for_both_sizes(harnesses):
    assert sorted(h.name for h in harnesses) == ["ctrl-2-1", "ctrl-6-6", "protocol-2-1",
                                                 "protocol-6-6"]
    for h in harnesses:
        assert h.binary.is_file() and len(list(h.seeds.iterdir())) >= 4
        assert all(p.stat().st_size <= h.max_len for p in h.seeds.iterdir())
        # the harness was compiled against the folder generated for its own size
        limits = (h.folder.parent / h.size.label / "firmware" / "fuzz_limits.h").read_text()
        assert "FUZZ_TORQUE_LIMIT" in limits


@pytest.mark.parametrize("name", ["protocol-2-1", "protocol-6-6", "ctrl-2-1", "ctrl-6-6"])
def test_fuzzing_finds_nothing(results, name):
    r = results[name]
    assert not r.crashed, (
        f"{name}: libFuzzer found a crash, saved as {[str(p) for p in r.saved]}; keep it with "
        f"'flexarm fuzz' (tests/fuzz/regressions/{name}/)\n{r.report}")
    assert r.executions >= 50 and r.coverage > 50 and r.features > r.coverage
    assert r.corpus_units >= 4
    print(f"\n{r.describe()}")


def test_stats_are_parsed_from_libfuzzer_output():
    text = ("#2\tINITED cov: 10 ft: 11 corp: 1/1b exec/s: 0 rss: 30Mb\n"
            "#20000\tDONE   cov: 295 ft: 1305 corp: 116/5Kb lim: 92 exec/s: 12112 rss: 40Mb\n"
            "Done 20000 runs in 1 second(s)\nstat::number_of_executed_units: 20000\n"
            "stat::average_exec_per_sec:     12112\nstat::new_units_added:          68\n")
    figures = F.parse_output(text)
    assert figures == {"runs": 20000, "cov": 295, "ft": 1305, "corp": 116,
                       "number_of_executed_units": 20000, "average_exec_per_sec": 12112,
                       "new_units_added": 68}


@pytest.mark.parametrize("name", ["protocol-2-1", "protocol-6-6", "ctrl-2-1", "ctrl-6-6"])
def test_regressions_and_seeds_replay_without_a_crash(harnesses, name):
    h = next(h for h in harnesses if h.name == name)
    saved = F.regression_inputs(name)
    replayed = F.replay(h, [*saved, *sorted(h.seeds.iterdir())])
    assert replayed.ok, f"{name}: a saved input crashes the harness\n{replayed.output[-3000:]}"
    assert replayed.output.count("Executed ") == len(saved) + len(list(h.seeds.iterdir()))


def replay_in_python(proto: P.Protocol, data: bytes) -> tuple[int, P.Fault]:
    """The protocol harness's record semantics on the Python assembler: (steps done, fault)."""
    asm = P.Assembler(proto)
    done = 0
    for k in range(0, len(data) - F.PROTOCOL_RECORD + 1, F.PROTOCOL_RECORD):
        ctl, can_id, dlc = struct.unpack_from("<BIB", data, k)
        body = bytearray(data[k + 6: k + 14])
        if ctl & F.CTL_BLOCK:
            can_id = 0x100 + (can_id & 0x3F)
        if ctl & F.CTL_SEAL:
            data_id = can_id if can_id == P.ID_STATUS else proto.config_tag << 11 | can_id & 0x7FF
            body[0] = P.e2e_crc(data_id, bytes(body[1:]))
        raw = bytes(body[:dlc]) if dlc <= 8 else bytes(body) + bytes(dlc - 8)
        done += asm.feed(can_id, raw) is not None
        if ctl & F.CTL_TICK:
            asm.tick()
    return done, asm.fault


@pytest.mark.parametrize("name", ["protocol-2-1", "protocol-6-6"])
def test_protocol_seeds_complete_steps_and_reach_the_safe_state(harnesses, name):
    h = next(h for h in harnesses if h.name == name)
    proto = P.describe_protocol(h.size.n, h.size.m, **_fracs(h))
    outcome = {p.name: replay_in_python(proto, p.read_bytes()) for p in h.seeds.iterdir()}
    assert outcome["steps"] == (8, P.Fault.OK) and outcome["wrap"] == (4, P.Fault.OK)
    assert outcome["safe-state"] == (3, P.Fault.SAFE_STATE)
    assert outcome["faults"][0] >= 2 and outcome["foreign"][0] == 0


def _fracs(h: F.Harness) -> dict[str, int]:
    intermediate = json.loads((h.folder.parent / h.size.label / "firmware" /
                               "intermediate.json").read_text())
    return {"endpoint_frac": intermediate["formats"]["endpoint"],
            "torque_frac": intermediate["formats"]["torque"]}


def _broken(harnesses, fuzz_root, name: str, old: str, new: str) -> F.Harness:
    """The harness ``name`` rebuilt against a copy of its firmware with one edit."""
    h = next(h for h in harnesses if h.name == name)
    fw_folder = h.folder.parent / h.size.label / "firmware"
    copy = fuzz_root / f"broken-{name}-{abs(hash(new)) % 10**6}"
    shutil.copytree(fw_folder, copy / "firmware")
    source = copy / "firmware" / "protocol" / "can_protocol.c"
    text = source.read_text()
    assert old in text
    source.write_text(text.replace(old, new, 1))
    fw = F.Firmware(h.size, copy / "firmware", {}, None, [])
    seeds = {p.name: p.read_bytes() for p in h.seeds.iterdir()}
    return F.build_harness(h.kind, fw, copy, F.find_clang(), seeds)


def test_a_sanitizer_report_is_found_saved_minimized_and_replayed(harnesses, fuzz_root):
    broken = _broken(harnesses, fuzz_root, "protocol-2-1",
                     "rx->value[slot] = to_int32(get_u32(&f->data[PROTOCOL_OFF_VALUE]));",
                     "rx->value[slot] = to_int32(get_u32(&f->data[PROTOCOL_OFF_VALUE]));"
                     "{ volatile int32_t probe = rx->value[slot] + INT32_MAX; (void)probe; }")
    result = F.run_harness(broken, runs=5000, seconds=10)
    assert result.crashed and result.artifacts, result.report
    assert "runtime error: signed integer overflow" in result.report
    saved = F.save_findings(broken, result, fuzz_root / "regressions", minimize_seconds=1)
    assert saved and saved == F.regression_inputs(broken.name, fuzz_root / "regressions")
    assert "signed integer overflow" in saved[0].with_suffix(".txt").read_text()
    assert saved[0].stat().st_size <= result.artifacts[0].stat().st_size
    assert not F.replay(broken, saved).ok


def test_a_violated_invariant_is_found(harnesses, fuzz_root):
    # a CRC failure that is not counted: the harness sees a rejection without a counter
    broken = _broken(harnesses, fuzz_root, "protocol-2-1",
                     "return reject(rx, PROTOCOL_REJ_BAD_CRC);", "return 0;")
    result = F.run_harness(broken, runs=5000, seconds=10)
    assert result.crashed and "invariant violated" in result.report, result.report


@pytest.mark.runs_readme_command("fuzz --seconds --out")
def test_cli_prints_figures_and_writes_a_summary(fuzz_root, capsys):
    from hil.cli.main import EXIT_BAD_INPUT, main

    out = fuzz_root / "cli"
    assert main(["fuzz", "--runs", "3000", "--seconds", "3", "--sizes", "2-1",
                 "--harness", "protocol", "--out", str(out),
                 "--regressions", str(fuzz_root / "cli-regressions")]) == 0
    text = capsys.readouterr().out
    assert "protocol-2-1" in text and "execs" in text and "no finding" in text
    assert (out / "fuzz.json").is_file()
    assert main(["fuzz", "--sizes", "9-9", "--out", str(out)]) == EXIT_BAD_INPUT
    assert capsys.readouterr().err.startswith("flexarm fuzz: error: ")


def test_cli_module_follows_the_subcommand_contract():
    from hil.cli import fuzz as cli
    from hil.cli import main

    assert cli.HELP and cli.__doc__ and "flexarm fuzz" in cli.__doc__
    assert "fuzz" in main.COMMANDS, "flexarm fuzz is not a registered subcommand"
    with pytest.raises(SystemExit) as exit_info:
        main.build_parser().parse_args(["fuzz", "--help"])
    assert exit_info.value.code == 0
