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
