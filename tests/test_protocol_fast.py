"""The protocol's fast receive path against its specification: ``e2e_crc`` (written out for a
frame's seven bytes) equals the bit-by-bit CRC-8 J1850 over the data ID and the payload, and
``Protocol.decode_value`` (what the assemblers use) gives ``Protocol.decode``'s step, alive
counter and value, or raises its error with its message, on valid, resealed and corrupted
frames of every identifier."""

from __future__ import annotations

import zlib

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from codegen import protocol as P

PROTOCOLS = [P.describe_protocol(n, m, endpoint_frac=e, torque_frac=t)
             for n, m, e, t in ((2, 1, 28, 20), (3, 3, 27, 19), (6, 6, 25, 17))]


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0xFFFF), st.binary(min_size=0, max_size=9))
def test_e2e_crc_is_the_bitwise_crc_over_the_data_id_and_payload(data_id, payload):
    spec = P.crc8_j1850_bitwise(bytes((data_id & 0xFF, data_id >> 8)) + payload)
    assert P.e2e_crc(data_id, payload) == spec


def _outcome(call):
    try:
        return call()
    except P.ProtocolError as error:
        return type(error), str(error)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(PROTOCOLS), st.data())
def test_decode_value_is_decode_on_every_data_frame(proto, data):
    frame = data.draw(st.sampled_from([f for f in proto.all_frames
                                       if f.kind not in ("status", "hello", "dump")]))
    value = data.draw(st.integers(P.INT32_MIN, P.INT32_MAX))
    step = data.draw(st.integers(0, 0xFFFF))
    raw = bytearray(proto.encode(frame.name, value, step=step,
                                 alive=data.draw(st.integers(0, 15))))
    how = data.draw(st.sampled_from(["valid", "index", "crc", "length", "id"]))
    can_id = frame.can_id
    if how == "index":  # another signal index, correctly sealed: BadIndex
        raw[1] = (raw[1] & 0x0F) | data.draw(st.integers(0, 15)) << 4
        raw[0] = P.e2e_crc(frame.data_id, bytes(raw[1:]))
    elif how == "crc":
        raw[data.draw(st.integers(0, 7))] ^= data.draw(st.integers(1, 255))
    elif how == "length":
        raw = raw[:data.draw(st.integers(0, 7))]
    elif how == "id":
        can_id = data.draw(st.integers(0, 0x7FF))
        other = proto.by_id(can_id)
        assume(other is None or other.kind not in ("status", "hello", "dump"))
    expected = _outcome(lambda: proto.decode(can_id, bytes(raw)))
    got = _outcome(lambda: proto.decode_value(can_id, bytes(raw)))
    if isinstance(expected, P.Decoded):
        assert got == (expected.frame, expected.step, expected.alive, expected.value)
        if how == "valid":
            assert got[1:] == (step, raw[1] & 0x0F, value)
    else:
        assert got == expected


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(PROTOCOLS), st.data())
def test_encode_is_the_specified_layout(proto, data):
    """Byte 0 the CRC over the data ID and bytes 1-7, byte 1 alive | index << 4, bytes 2-3
    the step's low 16 bits, bytes 4-7 the int32 value, little-endian (binary angles also as
    their unsigned pattern); encode_inputs and encode_torque give the same frames."""
    frame = data.draw(st.sampled_from([f for f in proto.frames if f.kind != "status"]))
    angle = frame.value_signal.kind == "angle"
    value = data.draw(st.integers(P.INT32_MIN, P.TURN - 1 if angle else P.INT32_MAX))
    step, alive = data.draw(st.integers(0, 0x3FFFF)), data.draw(st.integers(0, 15))
    payload = bytes((alive | frame.index << 4, step & 0xFF, step >> 8 & 0xFF)) + \
        (value & 0xFFFFFFFF).to_bytes(4, "little")
    crc = P.crc8_j1850_bitwise(bytes((frame.data_id & 0xFF, frame.data_id >> 8)) + payload)
    assert proto.encode(frame.name, value, step=step, alive=alive) == bytes((crc,)) + payload
    words = {f.name: data.draw(st.integers(P.INT32_MIN, P.INT32_MAX)) for f in proto.frames
             if f.kind != "status"}
    inputs = proto.encode_inputs(*([words[f.name] for f in proto.of_kind(kind)]
                                   for kind in ("sensor_q", "sensor_delta", "setpoint")),
                                 step=step, alive=alive)
    torque = proto.encode_torque([words[f.name] for f in proto.torque_frames], step=step,
                                 alive=alive)
    for can_id, raw in inputs + torque:
        name = proto.by_id(can_id).name
        assert raw == proto.encode(name, words[name], step=step, alive=alive)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-(2**40), 2**40), max_size=300))
def test_state_digest_is_the_crc32_of_the_little_endian_words(words):
    spec = zlib.crc32(b"".join((w & 0xFFFFFFFF).to_bytes(4, "little") for w in words))
    assert P.state_digest(words) == spec
    assert P.state_digest(iter(words)) == spec
