"""Tests for codegen.protocol: the CAN frames, their E2E protection, the DBC and the generated C.

The C (rendered from the same description with StrictUndefined, compiled warning-free with the
project's flags and run under UBSan/ASan) is driven by a small test program over stdin/stdout
and must agree with the Python encoder and assembler byte for byte and counter for counter.
"""

from __future__ import annotations

import random
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cantools
import needed_tools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from codegen import protocol as P

CONFIGS = [(2, 1), (3, 3), (5, 3), (6, 6)]
FRACS = {(2, 1): (28, 20), (3, 3): (27, 19), (5, 3): (26, 18), (6, 6): (25, 17)}
FAST = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion",
          "-Werror"]
SANITIZE = ["-fsanitize=undefined,address", "-fno-sanitize-recover=all", "-g", "-O1"]
needs_gcc = pytest.mark.needs("gcc")


def make(n: int, m: int, **kw) -> P.Protocol:
    endpoint, torque = FRACS.get((n, m), (28, 20))
    return P.describe_protocol(n, m, endpoint_frac=endpoint, torque_frac=torque, **kw)


def reseal(proto: P.Protocol, can_id: int, data: bytes, *, counter_byte: int | None = None,
           step: int | None = None) -> bytes:
    """``data`` with byte 1 or the step replaced and a correct CRC again (for index/step tests)."""
    b = bytearray(data)
    if counter_byte is not None:
        b[1] = counter_byte
    if step is not None:
        b[2:4] = (step & 0xFFFF).to_bytes(2, "little")
    b[0] = P.e2e_crc(proto.by_id(can_id).data_id, bytes(b[1:]))
    return bytes(b)


# --------------------------------------------------------------------------------------------
# CRC


def test_crc_check_value_and_autosar_vectors():
    assert P.crc8_j1850(b"123456789") == 0x4B
    assert P.crc8_j1850_bitwise(b"123456789") == 0x4B
    # AUTOSAR SWS CRC Library, CRC8 SAE J1850 examples
    vectors = {"00000000": 0x59, "F20183": 0x37, "0FAA0055": 0x79, "00FF5511": 0xB8,
               "332255AABBCCDDEEFF": 0xCB, "926B55": 0x8C, "FFFFFFFF": 0x74}
    for hexdata, crc in vectors.items():
        assert P.crc8_j1850(bytes.fromhex(hexdata)) == crc, hexdata
    assert P.crc8_j1850(b"") == 0x00  # init 0xFF xor-out 0xFF


@given(st.binary(max_size=40))
@FAST
def test_crc_table_equals_bitwise(data):
    assert P.crc8_j1850(data) == P.crc8_j1850_bitwise(data)


def test_e2e_crc_mixes_the_data_id_low_byte_first():
    payload = bytes(range(1, 8))
    assert P.e2e_crc(0x1234, payload) == P.crc8_j1850(b"\x34\x12" + payload)
    assert P.e2e_crc(0x1234, payload) != P.e2e_crc(0x3412, payload)


# --------------------------------------------------------------------------------------------
# The description


@pytest.mark.parametrize("n,m", CONFIGS)
def test_frames_ids_and_names(n, m):
    proto = make(n, m)
    names = [f.name for f in proto.frames]
    expected = ([f"TORQUE_{i}" for i in range(n)] + [f"SENSOR_Q{i}" for i in range(n)]
                + [f"SENSOR_D{j}" for j in range(m)] + [f"SETPOINT_P{i}" for i in range(n)]
                + ["STATUS"])
    assert names == expected
    assert [f.name for f in proto.all_frames] == [*expected[:-1], "HELLO", "STATUS", "DUMP"]
    for f in proto.all_frames:
        assert 0 <= f.can_id <= 0x7FF
        assert P.c_identifier(f.name) == f.name
        expected_id = {"torque": P.ID_TORQUE, "sensor_q": P.ID_SENSOR_Q,
                       "sensor_delta": P.ID_SENSOR_D, "setpoint": P.ID_SETPOINT,
                       "status": P.ID_STATUS, "hello": P.ID_HELLO,
                       "dump": P.ID_DUMP}[f.kind] + f.index
        assert f.can_id == expected_id  # the same name has the same ID in every config
        if f.kind in ("status", "hello", "dump"):  # readable by a peer of any configuration
            assert f.data_id == f.can_id
        else:
            assert f.data_id == proto.config_tag << 11 | f.can_id
    assert len({f.data_id for f in proto.all_frames}) == len(proto.all_frames)
    # priority: every torque frame wins over every input, inputs over status
    ids = {kind: [f.can_id for f in proto.of_kind(kind)] for kind in
           ("torque", "sensor_q", "sensor_delta", "setpoint", "status")}
    assert max(ids["torque"]) < min(ids["sensor_q"]) <= max(ids["sensor_delta"])
    assert max(ids["sensor_delta"]) < min(ids["setpoint"]) <= max(ids["setpoint"])
    assert max(ids["setpoint"]) < P.ID_HELLO < min(ids["status"]) < P.ID_DUMP
    assert [f.name for f in proto.input_frames] == expected[n:-1]


def test_bad_configurations_are_refused():
    for bad in ({"n": 0, "m": 1}, {"n": 9, "m": 1}, {"n": 2, "m": 0}, {"n": 2, "m": True}):
        with pytest.raises(ValueError):
            P.describe_protocol(bad["n"], bad["m"], endpoint_frac=28, torque_frac=20)
    with pytest.raises(ValueError):
        P.describe_protocol(2, 1, endpoint_frac=32, torque_frac=20)
    with pytest.raises(ValueError):
        P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20, status_period_steps=0)
    with pytest.raises(ValueError):
        P.c_identifier("int")
    with pytest.raises(ValueError):
        P.c_identifier("9lives")


# --------------------------------------------------------------------------------------------
# Python encode / decode


VALUES = [0, 1, -1, P.INT32_MIN, P.INT32_MAX, 123456789, -987654321]


@pytest.mark.parametrize("n,m", CONFIGS)
def test_round_trip_every_data_frame(n, m):
    proto = make(n, m)
    for f in proto.frames:
        if f.kind == "status":
            continue
        for k, value in enumerate(VALUES):
            step, alive = [0, 65535, 70000, 12345][k % 4], k % 16
            data = proto.encode(f.name, value, step=step, alive=alive)
            assert len(data) == P.DLC
            d = proto.decode(f.can_id, data)
            assert (d.frame, d.value, d.step, d.alive, d.index) == (
                f, value, step & 0xFFFF, alive, f.index)
            assert d.fields[f.value_signal.name] == value
            assert data[4:] == struct.pack("<i", value)
            assert data[2:4] == struct.pack("<H", step & 0xFFFF)
            assert data[1] == alive | f.index << 4
    # angles may be given as the unsigned pattern that trig.rad_to_binary returns
    a = proto.encode("SENSOR_Q0", 0xFFFFFFFF, step=1, alive=0)
    assert proto.decode(P.ID_SENSOR_Q, a).value == -1
    with pytest.raises(ValueError):
        proto.encode("SETPOINT_P0", 2**31, step=1, alive=0)
    with pytest.raises(ValueError):
        proto.encode("TORQUE_0", 0, step=1, alive=16)


@pytest.mark.parametrize("n,m", CONFIGS)
def test_round_trip_status_pages(n, m):
    proto = make(n, m)
    asm = P.Assembler(proto)
    fields = asm.status_fields(saturations=0xFFFF, rlse_resets=3)
    fields.update({name: 100 + i for i, name in enumerate(P.REJECT_FIELDS.values())})
    for page in proto.status_frame.pages:
        data = proto.encode_status(page.name, fields, step=7, alive=page.index)
        d = proto.decode(P.ID_STATUS, data)
        assert d.index == page.index and d.fields["page"] == page.index
        for f in page.fields:
            assert d.fields[f.name] == fields[f.name]
    config = proto.decode(P.ID_STATUS, proto.encode_status(6, fields, step=0, alive=0)).fields
    assert (config["n"], config["m"]) == (n, m)
    assert (config["endpoint_frac"], config["torque_frac"]) == FRACS[(n, m)]


def test_inputs_and_torque_helpers():
    proto = make(3, 3)
    frames = proto.encode_inputs([1, 2, 3], [4, 5, 6], [7, 8, 9], step=5, alive=2)
    assert [cid for cid, _ in frames] == [f.can_id for f in proto.input_frames]
    asm = P.Assembler(proto)
    results = [asm.feed(cid, data) for cid, data in frames]
    assert results[:-1] == [None] * 8
    assert results[-1].step == 5 and results[-1].values == tuple(range(1, 10))
    tau = P.Assembler(proto, proto.torque_frames)
    out = [tau.feed(cid, data) for cid, data in proto.encode_torque([-1, 0, 1], step=5, alive=0)]
    assert out[-1].by_name() == {"TORQUE_0": -1, "TORQUE_1": 0, "TORQUE_2": 1}


# --------------------------------------------------------------------------------------------
# Rejections


def test_stateless_rejections():
    proto = make(2, 1)
    good = proto.encode("SENSOR_Q1", -5, step=9, alive=4)
    with pytest.raises(P.UnknownId):
        proto.decode(0x7FF, good)
    with pytest.raises(P.UnknownId):
        proto.decode(P.ID_TORQUE + 2, good)  # TORQUE_2 does not exist for N = 2
    for length in (0, 7, 9):
        with pytest.raises(P.BadLength):
            proto.decode(0x111, (good + b"\0")[:length])
    for bit in range(64):  # J1850 detects every single-bit error, the CRC byte included
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(P.BadCrc):
            proto.decode(0x111, bytes(bad))
    with pytest.raises(P.BadCrc):  # the same bytes under another identifier
        proto.decode(0x110, good)
    with pytest.raises(P.BadIndex):
        proto.decode(0x111, reseal(proto, 0x111, good, counter_byte=0x04))
    status = proto.encode_status(0, P.Assembler(proto).status_fields(), step=0, alive=0)
    with pytest.raises(P.BadIndex):
        proto.decode(P.ID_STATUS, reseal(proto, P.ID_STATUS, status,
                                         counter_byte=len(P.STATUS_PAGES) << 4))  # no such page
    errors = (P.BadLength, P.BadCrc, P.AliveStale, P.AliveSkipped, P.UnknownId, P.BadIndex,
              P.WrongStep, P.NotPaired)
    assert all(issubclass(error, P.ProtocolError) for error in errors)
    assert {e.reason for e in errors} == set(P.Reject)


def test_config_mismatch_is_a_crc_error_but_status_still_reads():
    a = P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20)
    b = P.describe_protocol(2, 1, endpoint_frac=27, torque_frac=20)
    assert a.config_tag != b.config_tag and a.config_digest != b.config_digest
    with pytest.raises(P.BadCrc):
        b.decode(0x120, a.encode("SETPOINT_P0", 1 << 28, step=0, alive=0))
    status = a.encode_status("CONFIG", P.Assembler(a).status_fields(), step=0, alive=0)
    assert b.decode(P.ID_STATUS, status).fields["endpoint_frac"] == 28
    identity = a.encode_status("IDENTITY", P.Assembler(a).status_fields(), step=0, alive=1)
    P.check_peer_digest(a, a.decode(P.ID_STATUS, identity).fields)
    with pytest.raises(P.PeerMismatch, match=f"0x{a.config_digest:08X}, this side "
                                             f"0x{b.config_digest:08X}"):
        P.check_peer_digest(b, b.decode(P.ID_STATUS, identity).fields)


def test_the_digest_names_arm_plan_and_protocol():
    """Any change of the intermediate description or of a protocol parameter changes the
    digest; the target does not (every target of one description talks to the same plant);
    the value is CRC-32 of the canonical JSON, as an independent zlib call computes it."""
    import json
    import zlib

    identity = {"n": 2, "m": 1, "gains": {"kp": [1.5, 2.0]}, "arm": "paper-two-link"}
    base = P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20, identity=identity)
    body = {"protocol": {"version": P.PROTOCOL_VERSION, "n": 2, "m": 1, "endpoint_frac": 28,
                         "torque_frac": 20, "status_period_steps": 1, "safe_after_missing": 3,
                         "step_window": P.STEP_WINDOW}, "identity": identity}
    assert base.config_digest == zlib.crc32(
        json.dumps(body, sort_keys=True, separators=(",", ":")).encode())
    same = P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20,
                               identity={**identity, "target": {"name": "cortex-m4"}})
    assert same.config_digest == base.config_digest
    others = [
        P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20,
                            identity={**identity, "gains": {"kp": [1.5, 2.0000001]}}),
        P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20,
                            identity={**identity, "arm": "three-link"}),
        P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20, identity=identity,
                            safe_after_missing=4),
        P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20, identity=identity,
                            status_period_steps=2),
    ]
    assert len({base.config_digest, *(o.config_digest for o in others)}) == 5


def test_alive_counter_rule():
    proto = make(2, 1)
    tau = P.Assembler(proto, proto.torque_frames[:1])
    f = lambda step, alive: proto.encode("TORQUE_0", step, step=step, alive=alive)  # noqa: E731
    assert tau.accept(0x100, f(1, 15)).values == (1,)  # first frame synchronises
    assert tau.accept(0x100, f(2, 0)).values == (2,)  # 15 -> 0 wraps
    with pytest.raises(P.AliveStale):
        tau.accept(0x100, f(3, 0))
    with pytest.raises(P.AliveSkipped):
        tau.accept(0x100, f(3, 2))  # gap: rejected, resynchronised to 2
    assert tau.accept(0x100, f(4, 3)).step == 4


def test_lockstep_assembly_and_every_counter():
    proto = make(2, 1)
    asm = P.Assembler(proto)
    alive = dict.fromkeys((f.can_id for f in proto.input_frames), 0)

    def send(name, step, value=0, *, bump=True):
        frame = proto.frame(name)
        data = proto.encode(name, value, step=step, alive=alive[frame.can_id])
        if bump:
            alive[frame.can_id] = (alive[frame.can_id] + 1) % 16
        return asm.feed(frame.can_id, data)

    names = [f.name for f in proto.input_frames]
    for name in names[:-1]:
        assert send(name, 10) is None
    done = send(names[-1], 10)
    assert done.step == 10 and asm.last_done == 10
    assert send("SENSOR_Q0", 10) is None and asm.last_error.reason == P.Reject.WRONG_STEP
    assert send("SENSOR_Q1", 9) is None and asm.last_error.reason == P.Reject.WRONG_STEP
    send("SENSOR_Q1", 12)
    assert send("SENSOR_Q1", 12) is None and asm.last_error.reason == P.Reject.WRONG_STEP
    assert send("SENSOR_D0", 11) is None and asm.last_error.reason == P.Reject.WRONG_STEP
    send("SENSOR_D0", 13)  # abandons the incomplete step 12
    assert asm.steps_dropped == 1 and asm.step == 13
    assert send("SENSOR_Q0", 13, bump=False) is None  # accepted, counter not advanced after
    assert send("SENSOR_Q0", 13) is None and asm.last_error.reason == P.Reject.ALIVE_STALE
    alive[0x110] = (alive[0x110] + 3) % 16
    assert send("SENSOR_Q0", 13) is None and asm.last_error.reason == P.Reject.ALIVE_SKIPPED
    asm.feed(0x100, proto.encode("TORQUE_0", 0, step=0, alive=0))  # not an input
    asm.feed(0x111, b"\0" * 7)
    asm.feed(0x111, b"\0" * 8)
    asm.feed(0x111, reseal(proto, 0x111, proto.encode("SENSOR_Q1", 0, step=13, alive=0),
                           counter_byte=0x00))
    assert asm.rejected == {P.Reject.BAD_DLC: 1, P.Reject.BAD_CRC: 1, P.Reject.ALIVE_STALE: 1,
                            P.Reject.ALIVE_SKIPPED: 1, P.Reject.UNKNOWN_ID: 1,
                            P.Reject.BAD_INDEX: 1, P.Reject.WRONG_STEP: 4,
                            P.Reject.NOT_PAIRED: 0}
    fields = asm.status_fields()
    assert fields["rej_wrong_step"] == 4 and fields["steps_dropped"] == 1


def test_step_wraps_around_16_bits():
    proto = make(2, 1)
    asm = P.Assembler(proto)
    for k, step in enumerate((65534, 65535, 0, 1)):
        frames = proto.encode_inputs([k, k], [k], [k, k], step=step, alive=k)
        assert [asm.feed(c, d) for c, d in frames][-1].step == step
    assert P.step_newer(0, 65535) and not P.step_newer(65535, 0)
    assert not P.step_newer(0x8000, 0) and P.step_newer(0x7FFF, 0)


def test_fault_state_machine():
    proto = make(2, 1, safe_after_missing=3)
    asm = P.Assembler(proto)
    assert [asm.tick() for _ in range(5)] == [P.Fault.WAITING] * 5
    for c, d in proto.encode_inputs([0, 0], [0], [0, 0], step=0, alive=0):
        asm.feed(c, d)
    assert asm.tick() == P.Fault.OK
    assert [asm.tick() for _ in range(3)] == [P.Fault.DEGRADED, P.Fault.DEGRADED,
                                             P.Fault.SAFE_STATE]
    for c, d in proto.encode_inputs([0, 0], [0], [0, 0], step=1, alive=1):
        asm.feed(c, d)
    assert asm.tick() == P.Fault.SAFE_STATE  # latched
    assert asm.missing_periods == 3
    assert P.saturation_total([1, 2, 3]) == 6 and P.saturation_total([0xFFFF, 1]) == 0xFFFF


@given(st.integers(0, 0x7FF), st.binary(max_size=12))
@FAST
def test_random_bytes_never_crash_the_python_decoder(can_id, data):
    proto = make(3, 3)
    try:
        proto.decode(can_id, data)
    except P.ProtocolError:
        pass
    asm = P.Assembler(proto)
    asm.feed(can_id, data)
    asm.feed(can_id, data)


# --------------------------------------------------------------------------------------------
# DBC


def test_every_dbc_signal_says_what_it_means(tmp_path):
    """Issue 13: the DBC's comments say what each signal means; the data signals, the step
    field and the STATUS fault state also say at which step."""
    db = cantools.database.load_file(str(P.write_dbc(make(2, 1), tmp_path / "p.dbc")))
    for message in db.messages:
        for signal in message.signals:
            assert signal.comment and len(signal.comment) > 8, (message.name, signal.name)
    timed = {(m.name, s.name): s.comment for m in db.messages for s in m.signals
             if s.name in ("step", "tau0", "q0", "delta0", "p0", "fault")}
    assert all("step" in comment for comment in timed.values()), timed
    assert len(timed) >= 6


@pytest.mark.parametrize("n,m", [(2, 1), (6, 6)])
def test_dbc_decodes_to_named_signals(tmp_path, n, m):
    proto = make(n, m)
    path = P.write_dbc(proto, tmp_path / "flexarm.dbc")
    db = cantools.database.load_file(str(path))
    assert sorted(msg.frame_id for msg in db.messages) == sorted(
        f.can_id for f in proto.all_frames)
    for f in proto.frames:
        if f.kind == "status":
            continue
        data = proto.encode(f.name, -123456, step=4321, alive=9)
        raw = db.decode_message(f.can_id, data, scaling=False)
        assert raw == proto.decode(f.can_id, data).fields
        assert db.get_message_by_name(f.name).encode(raw, scaling=False) == data
    q = db.decode_message(P.ID_SENSOR_Q, proto.encode("SENSOR_Q0", 2**30, step=0, alive=0))
    assert q["q0"] == pytest.approx(3.141592653589793 / 2)
    fields = P.Assembler(proto).status_fields(saturations=17)
    fields["fault"] = int(P.Fault.SAFE_STATE)
    for page in proto.status_frame.pages:
        data = proto.encode_status(page.index, fields, step=3, alive=1)
        assert db.decode_message(P.ID_STATUS, data, scaling=False, decode_choices=False) == (
            proto.decode(P.ID_STATUS, data).fields)
    state = db.decode_message(P.ID_STATUS, proto.encode_status(0, fields, step=3, alive=1))
    assert str(state["page"]) == "STATE" and str(state["fault"]) == "SAFE_STATE"
    assert state["saturations"] == 17


def test_cantools_cli_decodes_a_candump_line(tmp_path):
    proto = make(2, 1)
    path = P.write_dbc(proto, tmp_path / "flexarm.dbc")
    torque = proto.encode("TORQUE_1", -(1 << 20), step=77, alive=5)
    status = proto.encode_status("STATE", P.Assembler(proto).status_fields(), step=77, alive=0)
    log = (f"(1700000000.000000) vcan0 101#{torque.hex().upper()}\n"
           f"(1700000000.001000) vcan0 130#{status.hex().upper()}\n")
    done = subprocess.run([sys.executable, "-m", "cantools", "decode", str(path)], input=log,
                          capture_output=True, text=True, timeout=60, check=True)
    out = done.stdout
    assert "TORQUE_1(" in out and "tau1: -1.0 N m" in out and "step: 77" in out
    assert "alive: 5" in out and "STATUS(" in out and "fault: WAITING" in out


# --------------------------------------------------------------------------------------------
# Bus load


def independent_frame_bits(dlc: int) -> int:
    fields = {"SOF": 1, "ID": 11, "RTR": 1, "IDE": 1, "r0": 1, "DLC": 4, "data": 8 * dlc,
              "CRC": 15}
    stuffable = sum(fields.values())
    tail = 1 + 2 + 7 + 3  # CRC delimiter, ACK slot + delimiter, EOF, interframe space
    # worst case: a stuff bit after the first 5 bits, then after every 4 (stuff bits join runs)
    return stuffable + tail + 1 + (stuffable - 5) // 4


def test_bus_load_two_one_and_six_six():
    assert P.frame_bits_worst(8) == independent_frame_bits(8) == 135
    assert all(P.frame_bits_worst(d) == independent_frame_bits(d) for d in range(9))
    load = make(2, 1).bus_load()
    frames = 2 * 2 + 1 + 2 + 1  # q, delta, p, tau, one status page
    assert load.worst_bits == frames * independent_frame_bits(8) == 1080
    assert load.worst == pytest.approx(0.216)
    print(f"\n(2, 1): {load.describe()}")
    big = make(6, 6).bus_load()
    assert big.worst_bits == 25 * 135 and big.worst == pytest.approx(0.675)
    print(f"(6, 6): {big.describe()}")
    slow = make(2, 1, status_period_steps=10).bus_load()
    assert slow.worst_bits == 1080 and slow.average_bits == pytest.approx(7.1 * 135)


@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))
@FAST
def test_exact_stuffing_never_exceeds_the_worst_case(can_id, data):
    assert 47 + 8 * len(data) <= P.frame_bits_exact(can_id, data) <= P.frame_bits_worst(len(data))


def test_exact_stuffing_of_protocol_frames():
    proto = make(6, 6)
    for f in proto.frames:
        if f.kind != "status":
            data = proto.encode(f.name, 0, step=0, alive=0)
            assert 111 <= P.frame_bits_exact(f.can_id, data) <= 135


# --------------------------------------------------------------------------------------------
# The generated C


CTRL_H = """#ifndef CTRL_H
#define CTRL_H
#include <stddef.h>
#include <stdint.h>
#define CTRL_N {n}
#define CTRL_M {m}
typedef struct {{ int32_t q[CTRL_N]; int32_t delta[CTRL_M]; }} sensor_sample;
typedef struct {{ int32_t p[CTRL_N]; }} setpoint;
typedef struct {{ int32_t tau[CTRL_N]; }} torque_cmd;
#define CTRL_STATE_WORDS 3
size_t ctrl_state_words(int32_t *out, size_t capacity);
#define CTRL_CONSTANT_WORDS 1
size_t ctrl_constant_words(int32_t *out, size_t capacity);
size_t ctrl_constant_words_from(int32_t *out, size_t first, size_t capacity);
#endif
"""
#: what the drivers' stand-in ctrl_state_words returns (the status page's state_digest)
STUB_STATE_WORDS = (0x01020304, -5, 7)

DRIVER = r"""
#include <stdio.h>
#include <string.h>
#include "can_protocol.h"

size_t ctrl_state_words(int32_t *out, size_t capacity)
{
    static const int32_t words[3] = { 0x01020304, -5, 7 };
    size_t i;
    for (i = 0u; i < 3u && i < capacity; ++i) out[i] = words[i];
    return i;
}
/* no controller constants: page CONSTANTS carries the digest of the protocol's own words
 * (Protocol.constant_words) alone */
size_t ctrl_constant_words(int32_t *out, size_t capacity)
{
    (void)out;
    (void)capacity;
    return 0u;
}
size_t ctrl_constant_words_from(int32_t *out, size_t first, size_t capacity)
{
    (void)out;
    (void)first;
    (void)capacity;
    return 0u;
}
static int get(uint8_t *b, size_t n) { return fread(b, 1u, n, stdin) == n; }
static void put(const uint8_t *b, size_t n) { (void)fwrite(b, 1u, n, stdout); }
static uint16_t le16(const uint8_t *b)
{
    return (uint16_t)((unsigned)b[0] | ((unsigned)b[1] << 8));
}
static uint32_t le32(const uint8_t *b)
{
    return (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) | ((uint32_t)b[3] << 24);
}
/* a count u8, then that many u32 */
static int get_u32s(uint32_t out[255], uint8_t *cnt)
{
    uint8_t b[4];
    unsigned i;
    if (!get(cnt, 1u)) return 0;
    for (i = 0u; i < *cnt; ++i) {
        if (!get(b, 4u)) return 0;
        out[i] = le32(b);
    }
    return 1;
}
static void put16(uint16_t v)
{
    uint8_t b[2];
    b[0] = (uint8_t)(v & 0xFFu);
    b[1] = (uint8_t)(v >> 8);
    put(b, 2u);
}
static void put32(uint32_t v)
{
    put16((uint16_t)(v & 0xFFFFu));
    put16((uint16_t)(v >> 16));
}
static void put_frame(const can_frame *f)
{
    put32(f->id);
    put(&f->dlc, 1u);
    put(f->data, 8u);
}

int main(void)
{
    protocol_rx rx;
    int c;
    protocol_rx_init(&rx);
    while ((c = getchar()) != EOF) {
        if (c == 'F') {            /* feed: id u32, dlc u8, data[8] */
            uint8_t rec[13];
            can_frame f;
            sensor_sample s;
            setpoint p;
            uint8_t r;
            unsigned i;
            if (!get(rec, sizeof rec)) return 2;
            f.id = le32(rec);
            f.dlc = rec[4];
            memcpy(f.data, &rec[5], 8u);
            memset(&s, 0, sizeof s);
            memset(&p, 0, sizeof p);
            r = (uint8_t)protocol_feed(&rx, &f, &s, &p);
            put(&r, 1u);
            for (i = 0u; i < PROTOCOL_REJECT_REASONS; ++i) put16(rx.rejected[i]);
            put16(rx.steps_dropped);
            put16(rx.resyncs);
            put16(rx.have_last ? rx.last_step : 0xFFFFu);
            for (i = 0u; i < CTRL_N; ++i) put32((uint32_t)s.q[i]);
            for (i = 0u; i < CTRL_M; ++i) put32((uint32_t)s.delta[i]);
            for (i = 0u; i < CTRL_N; ++i) put32((uint32_t)p.p[i]);
        } else if (c == 'T') {     /* torque: step u16, alive u8, tau[N] i32 */
            uint8_t rec[3 + 4 * CTRL_N];
            torque_cmd t;
            can_frame out[CTRL_N];
            unsigned i;
            if (!get(rec, sizeof rec)) return 2;
            for (i = 0u; i < CTRL_N; ++i) t.tau[i] = (int32_t)le32(&rec[3u + 4u * i]);
            memset(out, 0xA5, sizeof out);
            protocol_pack_torque(&t, le16(rec), rec[2], out);
            for (i = 0u; i < CTRL_N; ++i) put_frame(&out[i]);
        } else if (c == 'S') {     /* status: page u8, step u16, alive u8, sat u16, rlse u16 */
            uint8_t rec[8];
            protocol_status st;
            can_frame out;
            if (!get(rec, sizeof rec)) return 2;
            memset(&out, 0xA5, sizeof out);
            protocol_status_collect(&rx, rec[0], le16(&rec[4]), le16(&rec[6]), &st);
            protocol_pack_status(&st, rec[0], le16(&rec[1]), rec[3], &out);
            put_frame(&out);
        } else if (c == 'K') {     /* tick */
            uint8_t b[2];
            b[0] = protocol_tick(&rx);
            b[1] = rx.missing_periods;
            put(b, 2u);
        } else if (c == 'C') {     /* crc: data_id u16, len u8, bytes */
            uint8_t rec[3];
            uint8_t buf[256];
            uint8_t r;
            if (!get(rec, sizeof rec) || !get(buf, rec[2])) return 2;
            r = e2e_crc8(le16(rec), buf, rec[2]);
            put(&r, 1u);
        } else if (c == 'U') {     /* saturation total: count u8, counts u32 */
            uint32_t counts[255];
            uint8_t cnt;
            if (!get_u32s(counts, &cnt)) return 2;
            put16(protocol_saturation_total(counts, cnt));
        } else if (c == 'Z') {     /* crc32: count u8, words i32 */
            uint32_t counts[255];
            int32_t words[255];
            uint8_t cnt;
            unsigned i;
            if (!get_u32s(counts, &cnt)) return 2;
            for (i = 0u; i < cnt; ++i) words[i] = (int32_t)counts[i];
            put32(protocol_crc32(words, cnt));
        } else if (c == 'R') {
            protocol_rx_init(&rx);
        } else if (c == 'H') {     /* the host's gate: data frames only after a HELLO */
            rx.require_hello = 1u;
        } else if (c == 'P') {     /* pairing state: paired, hello_reply, hellos u16 */
            put(&rx.paired, 1u);
            put(&rx.hello_reply, 1u);
            put16(rx.hellos);
            rx.hello_reply = 0u;
        } else {
            return 3;
        }
    }
    (void)fflush(stdout);
    return 0;
}
"""


def driver_status_fields(asm: P.Assembler, **counts) -> dict[str, int]:
    """The status fields the C driver sends (its stand-in ctrl_state_words, no controller
    constants): a protocol described without the firmware's intermediate knows no constants
    digest (0), and the driver's page CONSTANTS digests the protocol's macros and tables."""
    fields = asm.status_fields(state_words=STUB_STATE_WORDS, **counts)
    assert fields["constants_digest"] == 0
    fields["constants_digest"] = P.state_digest(asm.protocol.constant_words())
    return fields


class CDriver:
    def __init__(self, proto: P.Protocol, exe: Path):
        self.proto, self.exe = proto, exe
        self.values = 2 * proto.n + proto.m
        self.feed_size = 1 + 2 * len(P.Reject) + 2 + 2 + 2 + 4 * self.values

    def run(self, script: bytes) -> bytes:
        done = subprocess.run([str(self.exe)], input=script, capture_output=True, timeout=60)
        assert done.returncode == 0, done.stderr.decode(errors="replace")
        assert done.stderr == b""
        return done.stdout

    @staticmethod
    def feed_cmd(can_id: int, dlc: int, data8: bytes) -> bytes:
        return b"F" + struct.pack("<IB", can_id, dlc) + data8

    def parse_feed(self, out: bytes) -> list[tuple]:
        assert len(out) % self.feed_size == 0
        records = []
        for k in range(0, len(out), self.feed_size):
            rec = out[k: k + self.feed_size]
            nrej = len(P.Reject)
            counters = struct.unpack_from(f"<{nrej}H", rec, 1)
            dropped, resyncs, last = struct.unpack_from("<HHH", rec, 1 + 2 * nrej)
            values = struct.unpack_from(f"<{self.values}i", rec, 7 + 2 * nrej)
            records.append((rec[0], counters, dropped, resyncs, last, values))
        return records


def python_feed_records(proto: P.Protocol, frames) -> list[tuple]:
    """What the C driver should print for each (can_id, dlc, data8), by the Python assembler."""
    asm = P.Assembler(proto)
    records = []
    for can_id, dlc, data8 in frames:
        data = data8[:dlc] if dlc <= 8 else data8 + bytes(dlc - 8)
        done = asm.feed(can_id, data)
        values = done.values if done else (0,) * len(asm.frames)
        records.append((int(done is not None), tuple(asm.rejected[r] for r in P.Reject),
                        asm.steps_dropped, asm.resyncs,
                        0xFFFF if asm.last_done is None else asm.last_done, values))
    return records


_BUILDS: dict[tuple, CDriver] = {}


def build(proto: P.Protocol, root: Path) -> CDriver:
    key = (proto.n, proto.m, proto.endpoint_frac, proto.torque_frac, proto.safe_after_missing)
    if key in _BUILDS:
        return _BUILDS[key]
    d = root / f"c_{proto.n}_{proto.m}"
    d.mkdir()
    sources = P.render_protocol_sources(proto)
    for name, text in sources.items():
        (d / name).write_text(text)
    (d / "ctrl.h").write_text(CTRL_H.format(n=proto.n, m=proto.m))
    (d / "driver.c").write_text(DRIVER)
    for source in ("can_protocol.c", "driver.c"):  # warnings at -O2 see more of the code
        subprocess.run(["gcc", *STRICT, "-O2", "-I", str(d), "-c", str(d / source), "-o",
                        str(d / (source + ".o"))], check=True, capture_output=True, timeout=60)
    exe = d / "driver"
    done = subprocess.run(["gcc", *STRICT, *SANITIZE, "-I", str(d), str(d / "can_protocol.c"),
                           str(d / "driver.c"), "-o", str(exe)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    _BUILDS[key] = CDriver(proto, exe)
    return _BUILDS[key]


@pytest.fixture(scope="module")
def c_root(tmp_path_factory):
    _BUILDS.clear()
    yield tmp_path_factory.mktemp("protocol_c")
    _BUILDS.clear()


def test_generated_c_is_float_free_and_documented():
    sources = P.render_protocol_sources(make(6, 6))
    for text in sources.values():
        code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
        assert not re.search(r"\b(float|double|malloc|free|calloc|realloc)\b", code)
    header = sources["can_protocol.h"]
    for api in ("e2e_crc8", "protocol_feed", "protocol_pack_torque", "protocol_pack_status",
                "protocol_tick", "CAN_FRAME_DEFINED", "#error"):
        assert api in header
    assert "#define CAN_ID_SENSOR_D5 0x11Du" in header


TARGETS = {
    "i386": ["gcc", "-m32", "-march=i386", "-mtune=i386", "-O2"],
    "cortex-m4": ["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O2",
                  "-ffreestanding"],
}


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_c_compiles_warning_free_for_the_targets(tmp_path, target):
    compiler, *flags = TARGETS[target]
    needed_tools.program(compiler)
    probe = tmp_path / "probe.c"
    probe.write_text("int probe(void);\nint probe(void) { return 0; }\n")
    if subprocess.run([compiler, *flags, "-c", str(probe), "-o", str(tmp_path / "probe.o")],
                      capture_output=True).returncode != 0:
        needed_tools.missing("gcc -m32" if "-m32" in flags else compiler)
    for n, m in CONFIGS:
        proto = make(n, m)
        d = tmp_path / f"{n}_{m}"
        d.mkdir()
        for name, text in P.render_protocol_sources(proto).items():
            (d / name).write_text(text)
        (d / "ctrl.h").write_text(CTRL_H.format(n=n, m=m))
        done = subprocess.run([compiler, *STRICT, *flags, "-I", str(d), "-c",
                               str(d / "can_protocol.c"), "-o", str(d / "p.o")],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr


@needs_gcc
def test_header_refuses_a_ctrl_h_of_other_sizes(tmp_path):
    for name, text in P.render_protocol_sources(make(2, 1)).items():
        (tmp_path / name).write_text(text)
    (tmp_path / "ctrl.h").write_text(CTRL_H.format(n=3, m=1))
    done = subprocess.run(["gcc", *STRICT, "-I", str(tmp_path), "-c",
                           str(tmp_path / "can_protocol.c"), "-o", str(tmp_path / "p.o")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "generated for CTRL_N = 2" in done.stderr


@needs_gcc
@pytest.mark.parametrize("n,m", CONFIGS)
def test_c_packs_torque_and_status_like_python(c_root, n, m):
    proto = make(n, m)
    drv = build(proto, c_root)
    rng = random.Random(n * 10 + m)
    script, expected = bytearray(), []
    for k in range(40):
        tau = [rng.choice([P.INT32_MIN, P.INT32_MAX, 0, -1, rng.randint(P.INT32_MIN, P.INT32_MAX)])
               for _ in range(n)]
        step, alive = rng.randrange(65536), k % 16
        script += b"T" + struct.pack("<HB", step, alive) + struct.pack(f"<{n}i", *tau)
        expected += proto.encode_torque(tau, step=step, alive=alive)
    fields = driver_status_fields(P.Assembler(proto), saturations=0xFFFE, rlse_resets=513)
    for page in range(len(P.STATUS_PAGES) + 2):  # pages past the last wrap around
        step, alive = rng.randrange(65536), page % 16
        script += b"S" + struct.pack("<BHBHH", page, step, alive, 0xFFFE, 513)
        data = proto.encode_status(page % len(P.STATUS_PAGES), fields, step=step, alive=alive)
        expected.append((P.ID_STATUS, data))
    out = drv.run(bytes(script))
    got = [(struct.unpack_from("<I", out, k)[0], out[k + 4], out[k + 5: k + 13])
           for k in range(0, len(out), 13)]
    assert got == [(cid, 8, data) for cid, data in expected]


@needs_gcc
@pytest.mark.parametrize("n,m", [(2, 1), (6, 6)])
def test_c_crc_and_saturation_total(c_root, n, m):
    drv = build(make(n, m), c_root)
    cases = [(0x0000, b"123456789"), (0xFFFF, b""), (0x4121, bytes(range(7))),
             (0x1234, bytes(range(255)))]
    script = b"".join(b"C" + struct.pack("<HB", i, len(d)) + d for i, d in cases)
    counts = [[], [1, 2, 3], [0xFFFFFFFF, 1], [0x8000, 0x7FFF], [0x8000, 0x8000], [0xFFFF]]
    script += b"".join(b"U" + bytes([len(c)]) + struct.pack(f"<{len(c)}I", *c) for c in counts)
    # CRC-32 of words against zlib (the independent oracle): every byte value in every lane
    rng = random.Random(n)
    blocks = [[], [0], [-1], [0x01020304, -5, 7], [rng.randint(P.INT32_MIN, P.INT32_MAX)
                                                 for _ in range(255)],
              [int.from_bytes(bytes((b, (b + 1) % 256, (b * 7) % 256, 255 - b)), "little",
                              signed=True) for b in range(255)]]
    script += b"".join(b"Z" + bytes([len(w)]) + struct.pack(f"<{len(w)}i", *w) for w in blocks)
    out = drv.run(script)
    assert list(out[: len(cases)]) == [P.e2e_crc(i, d) for i, d in cases]
    totals = struct.unpack_from(f"<{len(counts)}H", out, len(cases))
    assert list(totals) == [P.saturation_total(c) for c in counts]
    crcs = struct.unpack_from(f"<{len(blocks)}I", out, len(cases) + 2 * len(counts))
    assert list(crcs) == [zlib.crc32(struct.pack(f"<{len(w)}i", *w)) for w in blocks]
    assert len(out) == len(cases) + 2 * len(counts) + 4 * len(blocks)


def scenario(proto: P.Protocol, rng: random.Random, steps: int) -> list[tuple[int, int, bytes]]:
    """Plant traffic with losses, corruption, repeats, skipped counters, mixed steps, junk."""
    frames = list(proto.input_frames)
    alive = {f.can_id: rng.randrange(16) for f in frames}
    step = rng.randrange(65536)
    out: list[tuple[int, int, bytes]] = []
    faults = ["drop", "crc", "dlc", "repeat", "again", "skip", "step", "index", "junk",
              "foreign"]
    rate = 0.8 / len(frames)  # about one fault in every other step
    for _ in range(steps):
        order = frames[:]
        if rng.random() < 0.3:
            rng.shuffle(order)
        for f in order:
            value = rng.randint(P.INT32_MIN, P.INT32_MAX)
            data = proto.encode(f.name, value, step=step, alive=alive[f.can_id])
            fault = rng.choice(faults) if rng.random() < rate else "ok"
            alive[f.can_id] = (alive[f.can_id] + 1) % 16
            if fault == "drop":
                continue
            if fault == "crc":
                b = bytearray(data)
                b[rng.randrange(8)] ^= rng.randrange(1, 256)
                data = bytes(b)
            if fault == "skip":
                alive[f.can_id] = (alive[f.can_id] + rng.randrange(1, 15)) % 16
            if fault == "step":
                data = reseal(proto, f.can_id, data, step=step + rng.choice([-2, -1, 1, 2, 40000]))
            if fault == "index":
                data = reseal(proto, f.can_id, data,
                              counter_byte=(data[1] & 0x0F) | rng.randrange(16) << 4)
            dlc = rng.choice([0, 1, 7, 9, 15]) if fault == "dlc" else 8
            if fault == "junk":
                out.append((rng.randrange(2**32), rng.randrange(256), rng.randbytes(8)))
            elif fault == "foreign":
                other = rng.choice([*proto.torque_frames, proto.status_frame])
                out.append((other.can_id, 8, rng.randbytes(8)))
            out.append((f.can_id, dlc, data))
            if fault == "repeat":
                out.append((f.can_id, 8, data))
            if fault == "again":  # the same value resent in sequence: a second value for step
                again = proto.encode(f.name, value, step=step, alive=alive[f.can_id])
                alive[f.can_id] = (alive[f.can_id] + 1) % 16
                out.append((f.can_id, 8, again))
        step = (step + rng.choice([1, 1, 1, 1, 2, 0, -1])) % 65536
        if rng.random() < 0.03:  # the plant restarts its counter or jumps: a lost sequence
            step = rng.choice([0, rng.randrange(65536)])
    return out


@needs_gcc
@pytest.mark.parametrize("n,m", CONFIGS)
def test_c_assembler_agrees_with_python(c_root, n, m):
    proto = make(n, m)
    drv = build(proto, c_root)
    frames = scenario(proto, random.Random(1000 + 10 * n + m), 120)
    got = drv.parse_feed(drv.run(b"".join(drv.feed_cmd(*f) for f in frames)))
    want = python_feed_records(proto, frames)
    assert got == want
    final = want[-1]
    assert sum(r[0] for r in want) > 20  # many steps completed
    # every rejection reason occurred (NOT_PAIRED: only with require_hello, tested apart)
    assert all(c > 0 for r, c in zip(P.Reject, final[1], strict=True)
               if r != P.Reject.NOT_PAIRED), final[1]
    assert final[3] > 0  # and sequences were lost and followed (resyncs)
    assert final[2] > 0  # and steps were abandoned


@needs_gcc
def test_c_assembler_explicit_sequence(c_root):
    proto = make(2, 1)
    drv = build(proto, c_root)
    good = proto.encode_inputs([10, -20], [30], [40, -50], step=7, alive=3)
    frames = [(c, 8, d) for c, d in good]
    frames += [(good[0][0], 8, good[0][1])]  # stale repeat after completion
    nxt = proto.encode_inputs([1, 2], [3], [4, 5], step=8, alive=4)
    frames += [(c, 8, d) for c, d in nxt[:2]]
    frames += [(0x7FF, 8, bytes(8)), (nxt[2][0], 3, nxt[2][1]), (nxt[2][0], 8, bytes(8))]
    frames += [(c, 8, d) for c, d in nxt[2:]]
    # the step window at its boundary: 8 + 17 may not start a step, 8 + 16 may
    frames += [(0x110, 8, proto.encode("SENSOR_Q0", 0, step=8 + P.STEP_WINDOW + 1, alive=5)),
               (0x110, 8, proto.encode("SENSOR_Q0", 0, step=8 + P.STEP_WINDOW, alive=6))]
    got = drv.parse_feed(drv.run(b"".join(drv.feed_cmd(*f) for f in frames)))
    assert got == python_feed_records(proto, frames)
    assert got[-2][1][P.Reject.WRONG_STEP] == 1 and got[-1][1] == got[-2][1]
    got, frames = got[:-2], frames[:-2]
    assert got[4][0] == 1 and got[4][5] == (10, -20, 30, 40, -50) and got[4][4] == 7
    assert got[-1][0] == 1 and got[-1][5] == (1, 2, 3, 4, 5) and got[-1][4] == 8
    rejected = dict(zip(P.Reject, got[-1][1], strict=True))
    assert rejected[P.Reject.ALIVE_STALE] == 1 and rejected[P.Reject.UNKNOWN_ID] == 1
    assert rejected[P.Reject.BAD_DLC] == 1 and rejected[P.Reject.BAD_CRC] == 1


@needs_gcc
def test_c_fault_state_and_status_counters(c_root):
    proto = make(3, 3)
    drv = build(proto, c_root)
    asm = P.Assembler(proto)
    inputs = proto.encode_inputs([1, 2, 3], [4, 5, 6], [7, 8, 9], step=0, alive=0)
    inputs.append((0x123, bytes(8)))  # SETPOINT_P3 does not exist for N = 3
    script = b"K" * 3 + b"".join(drv.feed_cmd(c, 8, d) for c, d in inputs) + b"K" * 5
    expected = []
    for _ in range(3):
        expected.append((int(asm.tick()), asm.missing_periods))
    for c, d in inputs:
        asm.feed(c, d)
    for _ in range(5):
        expected.append((int(asm.tick()), asm.missing_periods))
    fields = driver_status_fields(asm, saturations=9, rlse_resets=2)
    assert fields["rej_unknown_id"] == 1 and fields["fault"] == P.Fault.SAFE_STATE
    script += b"".join(b"S" + struct.pack("<BHBHH", page, 0, page, 9, 2)
                       for page in range(len(P.STATUS_PAGES)))
    out = drv.run(script)
    fed = 6 + len(inputs) * drv.feed_size
    ticks = [tuple(out[k: k + 2]) for k in [0, 2, 4, *range(fed, fed + 10, 2)]]
    assert ticks == expected
    assert [P.Fault(t[0]) for t in ticks] == [P.Fault.WAITING] * 3 + [
        P.Fault.OK, P.Fault.DEGRADED, P.Fault.DEGRADED, P.Fault.SAFE_STATE, P.Fault.SAFE_STATE]
    status = out[fed + 10:]
    assert len(status) == 13 * len(P.STATUS_PAGES)
    for page in range(len(P.STATUS_PAGES)):
        rec = status[13 * page: 13 * page + 13]
        assert rec[5:] == proto.encode_status(page, fields, step=0, alive=page)


@needs_gcc
@given(st.lists(st.tuples(st.sampled_from([0x100, 0x110, 0x111, 0x118, 0x120, 0x121, 0x130,
                                           0x7FF, 0x80000110, 0]),
                          st.integers(0, 255), st.binary(min_size=8, max_size=8)),
                min_size=1, max_size=60))
@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_random_frames_never_crash_the_c_decoder(c_root, frames):
    proto = make(2, 1)
    drv = build(proto, c_root)
    got = drv.parse_feed(drv.run(b"".join(drv.feed_cmd(*f) for f in frames)))
    assert got == python_feed_records(proto, frames)


def _lockout_traffic(proto: P.Protocol) -> tuple[list[tuple[int, int, bytes]], dict]:
    """Steps 930-932, then at 933 SENSOR_D0 carries step 10149 under a valid CRC (what a
    3-bit corruption the CRC-8 misses did in the fault campaign), steps 934-935; at 936 a
    frame of step 941 (inside the window), 937-938; then the plant restarts at step 0, 1, 2.
    Returns the frames and the index of the last frame of each genuine step."""
    alive = dict.fromkeys((f.can_id for f in proto.input_frames), 0)
    frames, last_frame = [], {}

    def step(k: int, *, fake: int | None = None, tag: str | None = None) -> None:
        for f in proto.input_frames:
            shown = fake if fake is not None and f.name == "SENSOR_D0" else k
            frames.append((f.can_id, 8, proto.encode(f.name, k, step=shown,
                                                     alive=alive[f.can_id])))
            alive[f.can_id] = (alive[f.can_id] + 1) % 16
        last_frame[tag or k] = len(frames) - 1

    for k in (930, 931, 932):
        step(k)
    step(933, fake=10149, tag="933 corrupted")
    step(934)
    step(935)
    step(936, fake=941, tag="936 corrupted")
    step(937)
    step(938)
    for k in (0, 1, 2):
        step(k, tag=f"restart {k}")
    return frames, last_frame


def test_no_frame_locks_the_receiver_out_and_a_restarted_plant_is_followed():
    """The requirement (issue 13): a valid frame of a far step costs its own step only; one
    inside the window its own and the next (the K = 5 genuine frames that follow it are what
    abandons it); a plant that restarts at step 0 is answered from its
    second step on, in SAFE_STATE (a lost sequence), which the HAL's recovery rule leaves."""
    proto = make(2, 1)
    frames, last = _lockout_traffic(proto)
    asm = P.Assembler(proto)
    done = {}
    for i, (can_id, _, data) in enumerate(frames):
        got = asm.feed(can_id, data)
        if got is not None:
            done[i] = got.step
        if i in last.values():
            asm.tick()
    completed = list(done.values())
    assert completed == [930, 931, 932, 934, 935, 938, 1, 2]
    # abandoned: 933 (its D0 missing), 936 (for the fake 941), 941 (after Q0..D0 of 937),
    # 937 (missing Q0, Q1), step 0 of the restart (only its last frame was taken)
    assert asm.steps_dropped == 5
    assert asm.resyncs == 1 and asm.fault == P.Fault.SAFE_STATE
    # WRONG_STEP: the fake 10149; P0, P1 of 936 and Q0, Q1 of 937; Q0..P0 of restart step 0
    assert asm.rejected[P.Reject.WRONG_STEP] == 1 + 4 + 4
    # the restart: K - 1 frames of step 0 rejected, the K-th followed, step 1 completes
    assert done[last["restart 1"]] == 1


@needs_gcc
def test_c_receiver_follows_the_same_lockout_rule(c_root):
    proto = make(2, 1)
    drv = build(proto, c_root)
    frames, _ = _lockout_traffic(proto)
    got = drv.parse_feed(drv.run(b"".join(drv.feed_cmd(*f) for f in frames)))
    assert got == python_feed_records(proto, frames)
    assert [r[4] for r in got if r[0]] == [930, 931, 932, 934, 935, 938, 1, 2]
    assert got[-1][3] == 1 and got[-1][2] == 5


def _pairing_traffic(proto: P.Protocol, other: P.Protocol) -> list[tuple[int, int, bytes]]:
    """A step before any HELLO, a HELLO of another configuration and a step, a HELLO with
    a bad CRC, our HELLO and two steps."""
    frames = []
    alive = 0

    def step(k):
        nonlocal alive
        frames.extend((c, 8, d) for c, d in proto.encode_inputs([k, 1], [2], [3, 4], step=k,
                                                               alive=alive))
        alive = (alive + 1) % 16

    step(0)
    frames.append((P.ID_HELLO, 8, other.encode_hello()))
    step(1)
    bad = bytearray(proto.encode_hello())
    bad[0] ^= 1
    frames.append((P.ID_HELLO, 8, bytes(bad)))
    frames.append((P.ID_HELLO, 8, proto.encode_hello()))
    step(2)
    step(3)
    return frames


def test_a_mismatched_peer_is_refused_every_time_and_a_matching_one_accepted():
    """Two configurations that differ only in the plan (one Q format): every data frame of
    the plant is NOT_PAIRED until a HELLO with the firmware's own digest; a HELLO with the
    other digest does not pair (and is answered, hello_reply, so the plant can say why)."""
    proto = P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20, identity={"plan": 1})
    other = P.describe_protocol(2, 1, endpoint_frac=28, torque_frac=20, identity={"plan": 2})
    assert proto.config_tag == other.config_tag  # the old 5-bit tag could not tell them apart
    asm = P.Assembler(proto, require_hello=True)
    done = [asm.feed(c, d) for c, _, d in _pairing_traffic(proto, other)]
    assert [d.step for d in done if d is not None] == [2, 3]
    assert asm.rejected[P.Reject.NOT_PAIRED] == 10 and asm.rejected[P.Reject.BAD_CRC] == 1
    assert asm.hellos == 2 and asm.paired and asm.status_fields()["rej_not_paired"] == 10
    refused = P.Assembler(other, require_hello=True)  # the other side of the pair
    refused.feed(P.ID_HELLO, proto.encode_hello())
    for k in range(20):
        for c, d in proto.encode_inputs([0, 0], [0], [0, 0], step=k, alive=k % 16):
            assert refused.feed(c, d) is None
    assert refused.rejected[P.Reject.NOT_PAIRED] == 100 and not refused.paired


@needs_gcc
def test_c_receiver_pairs_like_python(c_root):
    proto = make(2, 1)
    other = P.describe_protocol(2, 1, endpoint_frac=proto.endpoint_frac,
                                torque_frac=proto.torque_frac, identity={"another": "arm"})
    drv = build(proto, c_root)
    frames = _pairing_traffic(proto, other)
    out = drv.run(b"H" + b"".join(drv.feed_cmd(*f) for f in frames) + b"P")
    got = drv.parse_feed(out[:-4])
    asm = P.Assembler(proto, require_hello=True)
    want = []
    for can_id, _, data in frames:
        done = asm.feed(can_id, data)
        want.append((int(done is not None), tuple(asm.rejected[r] for r in P.Reject),
                     asm.steps_dropped, asm.resyncs,
                     0xFFFF if asm.last_done is None else asm.last_done,
                     done.values if done else (0,) * len(asm.frames)))
    assert got == want
    assert out[-4:] == bytes((1, 1)) + (2).to_bytes(2, "little")  # paired, reply due, 2 HELLOs
    assert [r[4] for r in got if r[0]] == [2, 3]
