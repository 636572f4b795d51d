"""hil.link.FrameLink on the bus: batched sendmmsg/recvmmsg move the same frames as python-can."""

from __future__ import annotations

import time

import can
import pytest

from hil.link import FrameLink

CHANNEL = "vcan0"


@pytest.fixture
def buses():
    sender = can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False)
    receiver = can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False)
    yield sender, receiver
    sender.shutdown()
    receiver.shutdown()


def frames(count: int) -> list[can.Message]:
    out = []
    for i in range(count):
        extended = i % 5 == 4
        out.append(can.Message(arbitration_id=(0x1ABCDE00 + i) if extended else 0x100 + i % 0x40,
                               is_extended_id=extended, dlc=i % 9,
                               data=bytes((i + k) & 0xFF for k in range(i % 9))))
    return out


def test_sent_frames_arrive_in_order_with_their_ids_lengths_and_data(buses):
    sender, receiver = buses
    link = FrameLink(sender, CHANNEL, capacity=8)
    sent = frames(21)                      # three batches of at most 8
    link.send(sent)
    assert link.system_calls == 3
    got = [receiver.recv(1.0) for _ in sent]
    assert all(message is not None for message in got)
    assert [(m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data)) for m in got] == \
        [(m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data)) for m in sent]


def test_received_frames_come_in_batches_with_kernel_timestamps(buses):
    sender, receiver = buses
    link = FrameLink(receiver, CHANNEL, capacity=32)
    sent = frames(40)
    before = time.time()
    for message in sent:
        sender.send(message)
    after = time.time()
    first = link.receive(1.0)
    assert len(first) == 32                # one call takes what is queued, up to capacity
    rest = link.receive(1.0)
    got = first + rest
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == \
        [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in sent]
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps)
    assert before - 0.01 <= stamps[0] and stamps[-1] <= after + 0.01
    assert all(m.is_rx and m.channel == CHANNEL for m in got)


def test_an_empty_bus_gives_an_empty_batch_after_the_timeout(buses):
    _, receiver = buses
    link = FrameLink(receiver, CHANNEL)
    assert link.receive(0) == []           # never blocks
    started = time.perf_counter()
    assert link.receive(0.05) == []
    waited = time.perf_counter() - started
    assert waited >= 0.04, f"returned after {waited:.3f} s"
