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


def _vector(data, size: int, top: int, bottom: int = P.INT32_MIN - 3):
    return data.draw(st.lists(st.integers(bottom, top), min_size=size, max_size=size))


def _state(rx: P.Assembler) -> dict:
    """An assembler's whole state (its alive counters as a dict; the protocol left out)."""
    return {**{k: v for k, v in rx.__dict__.items() if k not in ("protocol", "alive")},
            "alive": dict(rx.alive.last)}


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(PROTOCOLS), st.data())
def test_input_records_are_the_encoded_frames_as_can_frame_records(proto, data):
    """``input_records``: the bytes of ``CAN_FRAME.pack(can_id, 8, data)`` of every frame of
    ``encode_inputs`` (binary angles also as their unsigned pattern) and the int32 words they
    carry, or the same error; values outside int32 included."""
    from hil.link import CAN_FRAME

    q, delta = _vector(data, proto.n, P.TURN), _vector(data, proto.m, P.TURN)
    p = _vector(data, proto.n, P.INT32_MAX + 3)
    step, alive = data.draw(st.integers(-1, 0x3FFFF)), data.draw(st.integers(-1, 16))

    def spec():
        frames = proto.encode_inputs(q, delta, p, step=step, alive=alive)
        return (b"".join(CAN_FRAME.pack(can_id, 8, raw) for can_id, raw in frames),
                tuple(proto.decode_value(can_id, raw)[3] for can_id, raw in frames))

    def outcome(call):
        try:
            return call()
        except ValueError as error:
            return str(error)

    assert outcome(lambda: proto.input_records(q, delta, p, step=step, alive=alive)) == \
        outcome(spec)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(PROTOCOLS), st.data())
def test_feed_inputs_ends_as_feeding_the_frames_one_by_one(proto, data):
    """An assembler fed whole steps (``feed_inputs``, frame by frame where it declines) and one
    fed every frame agree after every step: the same completed steps and the same state
    (alive counters, pending step, rejections, fault state), over steps that repeat, skip,
    jump out of the window, reuse an alive counter, and HELLOs that pair or not."""
    hello = data.draw(st.booleans())
    whole, single = (P.Assembler(proto, require_hello=hello) for _ in range(2))
    step = data.draw(st.integers(0, 0xFFFF))
    for _ in range(data.draw(st.integers(1, 25))):
        if hello and data.draw(st.integers(0, 6)) == 0:
            digest = proto.config_digest if data.draw(st.booleans()) else 1
            for rx in (whole, single):
                rx.feed(P.ID_HELLO, proto.encode_hello(digest))
        step = (step + data.draw(st.sampled_from([1, 1, 1, 0, 2, 17, 40000]))) & 0xFFFF
        alive = step & 0x0F if data.draw(st.integers(0, 5)) else data.draw(st.integers(0, 15))
        q, delta, p = (_vector(data, k, P.INT32_MAX, P.INT32_MIN)
                       for k in (proto.n, proto.m, proto.n))
        if data.draw(st.integers(0, 6)) == 0:  # one frame of the step alone, first
            can_id, raw = proto.encode_inputs(q, delta, p, step=step, alive=alive)[0]
            for rx in (whole, single):
                rx.feed(can_id, raw)
            alive = (alive + 1) & 0x0F
        records, values = proto.input_records(q, delta, p, step=step, alive=alive)
        before = _state(whole)
        done = whole.feed_inputs(step, alive, values)
        if done is P.NOT_AT_ONCE:
            assert _state(whole) == before  # declined: nothing changed
            done = None
            for can_id, raw in proto.encode_inputs(q, delta, p, step=step, alive=alive):
                done = whole.feed(can_id, raw) or done
        expected = None
        for can_id, raw in proto.encode_inputs(q, delta, p, step=step, alive=alive):
            expected = single.feed(can_id, raw) or expected
        assert done == expected
        state, other = _state(whole), _state(single)
        assert (state.pop("last_error") is None) == (other.pop("last_error") is None)
        assert state == other


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(PROTOCOLS), st.data())
def test_feed_values_of_torque_sets_ends_as_feeding_the_frames_one_by_one(proto, data):
    """The plant's torque receiver (``hil.faults.FaultModel``'s) fed whole torque sets
    (``feed_values``, frame by frame where it declines) and one fed every frame of
    ``encode_torque`` agree after every set: the same completed steps and state, over steps
    that repeat, skip or jump out of the window, alive counters reused, single frames first."""
    whole, single = (P.Assembler(proto, proto.torque_frames) for _ in range(2))
    step = data.draw(st.integers(0, 0xFFFF))
    for _ in range(data.draw(st.integers(1, 25))):
        step = (step + data.draw(st.sampled_from([1, 1, 1, 0, 2, 17, 40000]))) & 0xFFFF
        alive = step & 0x0F if data.draw(st.integers(0, 5)) else data.draw(st.integers(0, 15))
        tau = _vector(data, proto.n, P.INT32_MAX, P.INT32_MIN)
        if data.draw(st.integers(0, 6)) == 0:  # one frame of the set alone, first
            can_id, raw = proto.encode_torque(tau, step=step, alive=alive)[0]
            for rx in (whole, single):
                rx.feed(can_id, raw)
            alive = (alive + 1) & 0x0F
        before = _state(whole)
        done = whole.feed_values(step, alive, tau)
        if done is P.NOT_AT_ONCE:
            assert _state(whole) == before  # declined: nothing changed
            done = None
            for can_id, raw in proto.encode_torque(tau, step=step, alive=alive):
                done = whole.feed(can_id, raw) or done
        expected = None
        for can_id, raw in proto.encode_torque(tau, step=step, alive=alive):
            expected = single.feed(can_id, raw) or expected
        assert done == expected
        state, other = _state(whole), _state(single)
        assert (state.pop("last_error") is None) == (other.pop("last_error") is None)
        assert state == other
