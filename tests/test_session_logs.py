"""The frame log writes classic data frames in batches: flush() (every 64 steps of a run) and
close() put every frame noted so far in the files, in order, with frames of other kinds (an
extended identifier, a remote frame) between them where they came."""

from __future__ import annotations

import can

from hil.logs import FrameLog, read_frames


def _frame(k: int, **kw) -> can.Message:
    return can.Message(timestamp=1.7e9 + k / 100, arbitration_id=0x100 + k % 5,
                       data=bytes([k % 256]) * 8, is_extended_id=False, channel="vcan0", **kw)


def test_flush_writes_every_frame_noted_so_far(tmp_path):
    with FrameLog(tmp_path, channel="vcan0") as log:
        log.sent_all([_frame(k) for k in range(10)])
        log.received_all([_frame(k) for k in range(10, 13)])
        log.flush()
        lines = (tmp_path / "frames.log").read_text().splitlines()
        assert len(lines) == 13
        assert lines[0].endswith(" T") and lines[-1].endswith(" R")
        log.sent(_frame(13))
    assert len((tmp_path / "frames.log").read_text().splitlines()) == 14


def test_other_frames_keep_their_place_between_batched_ones(tmp_path):
    frames = [_frame(0), _frame(1),
              can.Message(timestamp=1.7e9 + 0.02, arbitration_id=0x1ABCDE, data=b"\x01\x02",
                          is_extended_id=True, channel="vcan0"),
              _frame(3),
              can.Message(timestamp=1.7e9 + 0.04, arbitration_id=0x123, is_remote_frame=True,
                          dlc=2, is_extended_id=False, channel="vcan0"),
              _frame(5)]
    with FrameLog(tmp_path, channel="vcan0") as log:
        log.sent_all(frames)
    for path in (tmp_path / "frames.log", tmp_path / "frames.blf"):
        back = read_frames(path)
        assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in back] == \
            [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in frames], path
        assert [bytes(m.data) for m in back if not m.is_remote_frame] == \
            [bytes(m.data) for m in frames if not m.is_remote_frame], path


def test_records_are_logged_as_python_cans_writers_log_their_messages(tmp_path):
    """Frames handed over as ``struct can_frame`` records (the tester's fast path: sent with one
    timestamp, received with one each, short frames with stray bytes past their length),
    between messages, give both files byte for byte as python-can's writers fed each frame as
    a message (the oracle), over more frames than one batch and one BLF container."""
    from hil.link import CAN_FRAME
    from hil.logs import BLF_COMPRESSION, PENDING_FRAMES

    messages, calls = [], []
    for k in range(2 * PENDING_FRAMES):
        rx = k % 3 != 0
        frames = [(0x100 + (k + j) % 0x40, (k + j) % 9 if k % 7 == 0 else 8,
                   bytes((k + j + b) % 256 for b in range(8))) for j in range(1 + k % 5)]
        stamps = [1.7e9 + k / 200 + j * 1e-6 for j in range(len(frames))] if rx \
            else 1.7e9 + k / 200
        records = b"".join(CAN_FRAME.pack(i, dlc, data) for i, dlc, data in frames)
        calls.append(("received" if rx else "sent", records, len(frames), stamps))
        for j, (i, dlc, data) in enumerate(frames):
            messages.append(can.Message(timestamp=stamps[j] if rx else stamps,
                                        arbitration_id=i, data=data[:dlc], dlc=dlc,
                                        is_extended_id=False, channel="vcan0", is_rx=rx))
        if k % 97 == 0:  # a message between the records, in its place
            extra = can.Message(timestamp=1.7e9 + k / 200, arbitration_id=0x1ABCDE,
                                data=b"\x01", is_extended_id=True, channel="vcan0")
            calls.append(("message", extra))
            messages.append(extra)
    with FrameLog(tmp_path / "ours", channel="vcan0") as log:
        for call in calls:
            if call[0] == "message":
                log.sent(call[1])
            else:
                getattr(log, f"{call[0]}_records")(*call[1:], "vcan0")
    (tmp_path / "direct").mkdir()
    writers = [can.io.CanutilsLogWriter(tmp_path / "direct" / "frames.log", channel="vcan0"),
               can.io.BLFWriter(tmp_path / "direct" / "frames.blf", channel=1,
                                compression_level=BLF_COMPRESSION)]
    for message in messages:
        for writer in writers:
            writer.on_message_received(message)
    for writer in writers:
        writer.stop()
    assert len(messages) * 48 > writers[1].max_container_size  # more than one container
    for name in ("frames.log", "frames.blf"):
        assert (tmp_path / "ours" / name).read_bytes() == \
            (tmp_path / "direct" / name).read_bytes(), name
    assert len(read_frames(tmp_path / "ours" / "frames.blf")) == len(messages)
