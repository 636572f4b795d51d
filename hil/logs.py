"""Logging every CAN frame of a HIL run in formats other tools read, safely on error and Ctrl-C.

:class:`FrameLog` writes each frame, sent (``T``) or received (``R``), to a candump ``.log``
(python-can ``CanutilsLogWriter``, the ``candump -L`` format that ``cantools decode`` and
``canplayer`` read) and at the same time to a binary ``.blf`` (Vector BLF, python-can
``BLFWriter``) or a text ``.asc``.  Both are flushed and finalised when the block ends, however
it ends (an exception, Ctrl-C, SIGTERM).

:class:`SignalGuard` turns SIGINT and SIGTERM into :class:`Interrupted` (a
``KeyboardInterrupt``) but never in the middle of writing a frame to the logs (the signal is
held until the write is done), and holds every further signal after the first one so that the
clean-up (logs, firmware) runs to its end.

:func:`read_frames` reads any of these logs back with python-can's ``LogReader``.
"""

from __future__ import annotations

import signal
import struct
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType, TracebackType

import can
import numpy as np
from can.util import channel2int

from .link import CAN_FRAME

BINARY_FORMATS = ("blf", "asc")
#: classic data frames noted before they are written in one batch (a HIL step has about 8;
#: run_session also flushes every 64 steps)
PENDING_FRAMES = 1024
#: zlib level of the BLF containers: 1, Z_BEST_SPEED (python-can's default, 6, took three
#: times as long for the same size on a HIL run's frames: 3.2 against 1.0 ms a 128 KiB
#: container); any level is a standard BLF container
BLF_COMPRESSION = 1
HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")


class SignalGuard:
    """SIGINT/SIGTERM -> :class:`Interrupted`, deferred while inside :meth:`critical`.

    Only the main thread can own signal handlers; elsewhere the guard does nothing.
    """

    def __init__(self, signals: tuple[int, ...] = HANDLED_SIGNALS):
        self.signals = signals
        self.depth = 0
        self.pending: int | None = None
        self.received: int | None = None
        self._previous: dict[int, object] = {}
        self._block = _Critical(self)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:  # clean-up after the first signal is never cut short
            return
        if self.depth:
            self.pending = signum
            return
        self.received = signum
        raise Interrupted(signum)

    def critical(self) -> _Critical:
        """A block that a signal never interrupts; a signal that came meanwhile is raised after
        (``with guard.critical():``; the guard is its own context manager, no generator: the
        frame logs enter it twice a step)."""
        return self._block

    def __enter__(self) -> SignalGuard:
        if threading.current_thread() is threading.main_thread():
            for signum in self.signals:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()


class _Critical:
    """:meth:`SignalGuard.critical`'s block: signals held from ``__enter__`` to ``__exit__``
    (nested blocks count), one held meanwhile raised as :class:`Interrupted` after."""

    __slots__ = ("guard",)

    def __init__(self, guard: SignalGuard):
        self.guard = guard

    def __enter__(self) -> None:
        self.guard.depth += 1

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        guard = self.guard
        guard.depth -= 1
        if not guard.depth and guard.pending is not None and guard.received is None:
            guard.received, guard.pending = guard.pending, None
            raise Interrupted(guard.received)


class FrameLog:
    """Every frame of a run in ``DIR/STEM.log`` and ``DIR/STEM.blf`` (or ``.asc``).

    ``with FrameLog(folder) as log: log.sent(msg); log.received(msg)``.  A frame needs its
    ``timestamp`` (seconds since the epoch, as SocketCAN stamps received frames).
    """

    def __init__(self, folder: str | Path, stem: str = "frames", binary: str = "blf",
                 channel: str = "vcan0", guard: SignalGuard | None = None):
        if binary not in BINARY_FORMATS:
            raise ValueError(f"binary log format {binary!r} is not one of {BINARY_FORMATS}")
        self.folder = Path(folder)
        self.text_path = self.folder / f"{stem}.log"
        self.binary_path = self.folder / f"{stem}.{binary}"
        self.channel = channel
        self.guard = guard
        self.frames_sent = 0
        self.frames_received = 0
        self._writers: list[can.io.generic.MessageWriter] = []
        #: channel name -> the number python-can's BLF and ASC writers derive from it
        self._channel_numbers: dict = {}
        self._blf: _BlfRecords | None = None  # python-can's BLF records, packed in one go
        self._blf_numbers: dict = {}          # channel name -> its BLF channel number
        #: classic data frames noted, not yet written, in batches: (``struct can_frame``
        #: records, how many, their timestamp or a list of one each, channel, received)
        self._pending: list[tuple] = []
        self._pending_frames = 0

    @property
    def paths(self) -> tuple[Path, Path]:
        return self.text_path, self.binary_path

    def open(self) -> FrameLog:
        self.folder.mkdir(parents=True, exist_ok=True)
        self._writers = [can.io.CanutilsLogWriter(self.text_path, channel=self.channel)]
        try:
            binary = (can.io.BLFWriter(self.binary_path, channel=1,
                                       compression_level=BLF_COMPRESSION)
                      if self.binary_path.suffix == ".blf"
                      else can.io.ASCWriter(self.binary_path, channel=1))
        except BaseException:
            self._writers[0].stop()
            raise
        self._writers.append(binary)
        self._blf = _BlfRecords.of(binary)
        return self

    def _write(self, messages: Sequence[can.Message]) -> None:
        """Every message to both logs, in order; one signal-free block for the batch.  Classic
        11-bit data frames are noted (their fields, as they are now) and written in batches
        (:meth:`_drain`: when ``PENDING_FRAMES`` are waiting, on :meth:`flush` and on
        :meth:`close`); anything else is written at once, after what is waiting."""
        if not self._writers:
            raise RuntimeError(f"{self.text_path}: the frame log is not open")
        if self.guard is None:
            self._note(messages)
            return
        with self.guard.critical():
            self._note(messages)

    def _note(self, messages: Sequence[can.Message]) -> None:
        pending = self._pending
        for message in messages:
            if _plain(message):
                pending.append((CAN_FRAME.pack(message.arbitration_id, message.dlc,
                                               bytes(message.data)), 1, message.timestamp,
                                message.channel, message.is_rx))
                self._pending_frames += 1
                continue
            self._drain()  # anything else through python-can's own writers, in order
            pending = self._pending
            text, binary = self._writers
            text.on_message_received(message)
            self._binary_one(binary, message)
        if self._pending_frames >= PENDING_FRAMES:
            self._drain()

    def sent_records(self, records: bytes, count: int, timestamp: float, channel: str) -> None:
        """:meth:`sent_all` of ``count`` classic data frames (11-bit identifiers, at most 8
        bytes) given as ``struct can_frame`` records (``hil.link.CAN_FRAME``: no flag in the
        identifier word), all put on the bus at ``timestamp``: the same lines and objects."""
        self.frames_sent += count
        self._records((records, count, timestamp, channel, False))

    def received_records(self, records: bytes, count: int, timestamps: Sequence[float],
                         channel: str) -> None:
        """:meth:`received_all` of such records, one timestamp each (as
        ``FrameLink.receive_records`` gives them)."""
        self.frames_received += count
        self._records((records, count, list(timestamps), channel, True))

    def _records(self, batch: tuple) -> None:
        if not self._writers:
            raise RuntimeError(f"{self.text_path}: the frame log is not open")
        records, count, timestamps, channel, is_rx = batch
        if type(channel) is not str or channel.isdigit():  # python-can's writers number it
            stamps = timestamps if type(timestamps) is list else [timestamps] * count
            self._write([can.Message(timestamp=t, arbitration_id=can_id, is_extended_id=False,
                                     dlc=dlc, data=data[:dlc], channel=channel, is_rx=is_rx,
                                     check=False)
                         for (can_id, dlc, data), t in zip(CAN_FRAME.iter_unpack(records),
                                                           stamps, strict=True)])
            return
        if self.guard is None:
            self._note_records(batch, count)
            return
        with self.guard.critical():
            self._note_records(batch, count)

    def _note_records(self, batch: tuple, count: int) -> None:
        """A batch of ``count`` records noted (as :meth:`_note` notes messages), written once
        ``PENDING_FRAMES`` are waiting."""
        self._pending.append(batch)
        self._pending_frames += count
        if self._pending_frames >= PENDING_FRAMES:
            self._drain()

    def _drain(self) -> None:
        """Writes the frames waiting: the candump lines with one call, the BLF objects packed
        at once into python-can's container buffer (or, for another binary format, through its
        writer)."""
        pending, self._pending, self._pending_frames = self._pending, [], 0
        if not pending:
            return
        text, binary = self._writers
        records = b"".join([batch[0] for batch in pending])
        table = np.frombuffer(records, dtype=_FRAME_DTYPE)
        ids, lengths = table["id"].tolist(), table["dlc"].tolist()
        hexes = records.hex().upper()  # 32 digits a record, the data from the 17th on
        stamps: list = []
        lines = []
        first = text.last_timestamp  # python-can holds every line at or after the first's
        i = 0
        heads = _CANDUMP_HEADS
        seen, head, head_channel = None, "", None  # "(time) channel ", made once a time
        for _, count, timestamps, channel, is_rx in pending:
            batch = timestamps if type(timestamps) is list else [timestamps] * count
            stamps += batch
            if first is None:
                first = text.last_timestamp = batch[0] or 0.0
            tail = " R\n" if is_rx else " T\n"
            for timestamp in batch:
                if timestamp != seen or channel is not head_channel:
                    seen, head_channel = timestamp, channel
                    head = f"({first if timestamp < first else timestamp:f}) {channel} "
                at = 32 * i + 16
                lines.append(head + heads[ids[i]] + hexes[at:at + 2 * lengths[i]] + tail)
                i += 1
        text.file.write("".join(lines))
        if self._blf is not None:
            counts = [batch[1] for batch in pending]
            self._blf.add_records(
                table, stamps,
                np.repeat(np.array([batch[4] for batch in pending], dtype=bool), counts),
                np.repeat(np.array([self._blf_channel(batch[3]) for batch in pending],
                                   dtype=np.uint16), counts))
            return
        for batch_records, count, timestamps, channel, is_rx in pending:
            batch = timestamps if type(timestamps) is list else [timestamps] * count
            for (can_id, dlc, data), timestamp in zip(CAN_FRAME.iter_unpack(batch_records),
                                                      batch, strict=True):
                self._binary_one(binary, can.Message(
                    timestamp=timestamp, arbitration_id=can_id, is_extended_id=False, dlc=dlc,
                    data=data[:dlc], is_rx=is_rx, channel=channel, check=False))

    def _blf_channel(self, name: str) -> int:
        """The channel number python-can's BLF writer records for channel ``name``."""
        number = self._blf_numbers.get(name)
        if number is None:
            found = channel2int(name)
            number = self._blf_numbers[name] = (self._writers[1].channel if found is None
                                                else found + 1)
        return number

    def _binary_one(self, binary, message: can.Message) -> None:
        numbers = self._channel_numbers
        name = message.channel
        if name not in numbers:
            numbers[name] = channel2int(name)
        # the binary writers number the channel with channel2int (a regular expression
        # per frame): handed the number it would find, the same record, without the match
        message.channel = numbers[name]
        try:
            binary.on_message_received(message)
        finally:
            message.channel = name

    def sent(self, message: can.Message) -> None:
        """A frame this side put on the bus (direction T)."""
        self.sent_all((message,))

    def received(self, message: can.Message) -> None:
        """A frame this side read from the bus (direction R)."""
        self.received_all((message,))

    def sent_all(self, messages: Sequence[can.Message]) -> None:
        """Frames this side put on the bus, in order (one step's batch)."""
        for message in messages:
            message.is_rx = False
        self.frames_sent += len(messages)
        self._write(messages)

    def received_all(self, messages: Sequence[can.Message]) -> None:
        """Frames this side read from the bus, in order (one read's batch)."""
        for message in messages:
            message.is_rx = True
        self.frames_received += len(messages)
        self._write(messages)

    def flush(self) -> None:
        """Writes the frames waiting and pushes the text log to the file (the BLF container is
        written on close)."""
        if self._writers:
            if self.guard is None:
                self._drain()
            else:
                with self.guard.critical():
                    self._drain()
        for writer in self._writers:
            file = getattr(writer, "file", None)
            if file is not None and not file.closed and isinstance(writer,
                                                                   can.io.CanutilsLogWriter):
                file.flush()

    def close(self) -> None:
        """Flushes and finalises both logs (the BLF header holds the object count)."""
        if not self._writers:
            return
        if self.guard is None:
            self._finish()
            return
        with self.guard.critical():
            self._finish()

    def _finish(self) -> None:
        try:
            self._drain()
        finally:
            writers, self._writers = self._writers, []
            for writer in writers:
                writer.stop()

    def __enter__(self) -> FrameLog:
        return self.open()

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def _plain(message: can.Message) -> bool:
    """A classic data frame with an 11-bit identifier, as many data bytes as its DLC says and a
    named channel: what the batched writers handle (anything else goes through python-can's
    writers)."""
    return not (message.is_error_frame or message.is_extended_id or message.is_remote_frame
                or message.is_fd) and type(message.channel) is str \
        and not message.channel.isdigit() and message.timestamp is not None \
        and len(message.data) == message.dlc <= 8


#: each 11-bit identifier as a candump line writes it, "1A0#"
_CANDUMP_HEADS = tuple(f"{can_id:03X}#" for can_id in range(0x800))
#: a ``struct can_frame`` record (``hil.link.CAN_FRAME``) as numpy reads a batch of them
_FRAME_DTYPE = np.dtype([("id", "=u4"), ("dlc", "u1"), ("pad", "V3"), ("data", "u1", (8,))])


class _BlfRecords:
    """python-can ``BLFWriter.on_message_received``'s CAN_MESSAGE object for a :func:`_plain`
    frame, the same bytes, packed with one ``struct`` call into the writer's container buffer
    (which the writer compresses, writes and finalises as before)."""

    #: OBJ_HEADER_BASE (LOBJ, header size, version 1, object size, CAN_MESSAGE), OBJ_HEADER_V1
    #: (TIME_ONE_NANS, 0, 0, timestamp in ns), CAN_MSG (channel, flags, dlc, id, 8 data bytes)
    RECORD = struct.Struct("<4sHHLL" "LHHQ" "HBBL8s")
    HEADER = 32
    TIME_ONE_NANS = 0x00000002
    CAN_MESSAGE = 1
    DIR = 0x1  # transmitted

    def __init__(self, writer: can.io.BLFWriter):
        self.writer = writer

    @classmethod
    def of(cls, writer) -> _BlfRecords | None:
        """For a python-can BLF writer whose buffer this knows; None for anything else."""
        needed = ("_buffer", "_buffer_size", "object_count", "start_timestamp",
                  "stop_timestamp", "max_container_size", "_flush")
        if isinstance(writer, can.io.BLFWriter) and all(hasattr(writer, a) for a in needed):
            return cls(writer)
        return None

    #: RECORD as a numpy structured type: a batch of objects filled column by column
    DTYPE = np.dtype([("signature", "S4"), ("header_size", "<u2"), ("header_version", "<u2"),
                      ("object_size", "<u4"), ("object_type", "<u4"), ("time_kind", "<u4"),
                      ("client_index", "<u2"), ("object_version", "<u2"),
                      ("timestamp", "<u8"), ("channel", "<u2"), ("flags", "u1"),
                      ("dlc", "u1"), ("can_id", "<u4"), ("data", "u1", (8,))])

    def add_records(self, table: np.ndarray, timestamps: Sequence[float], received: np.ndarray,
                    channels: np.ndarray) -> None:
        """Appends one object per frame of ``table`` (``_FRAME_DTYPE`` records of classic data
        frames), each received (or sent) at its timestamp on its BLF channel number: the bytes
        ``RECORD.pack`` gives each, in one array (its data bytes past the DLC zero, as
        python-can pads them), then the containers python-can would have written."""
        w = self.writer
        count = len(table)
        if w.start_timestamp is None:
            w.start_timestamp = int(timestamps[0] * 1000) / 1000
        w.stop_timestamp = timestamps[-1]
        objects = np.zeros(count, dtype=self.DTYPE)
        objects["signature"] = b"LOBJ"
        objects["header_size"] = self.HEADER
        objects["header_version"] = 1
        objects["object_size"] = self.RECORD.size
        objects["object_type"] = self.CAN_MESSAGE
        objects["time_kind"] = self.TIME_ONE_NANS
        # int((t - start) * 1e9), at least 0: the same float operations, truncated as int()
        nanoseconds = ((np.asarray(timestamps, dtype=np.float64) - w.start_timestamp)
                       * 1e9).astype(np.int64)
        objects["timestamp"] = np.maximum(nanoseconds, 0)
        objects["channel"] = channels
        objects["flags"] = np.where(received, 0, self.DIR)
        dlc = table["dlc"]
        objects["dlc"] = dlc
        objects["can_id"] = table["id"]
        data = table["data"]
        if (dlc < 8).any():
            data = np.where(np.arange(8) < dlc[:, None], data, 0)
        objects["data"] = data
        w._buffer.append(objects.tobytes())
        w._buffer_size += count * self.RECORD.size
        w.object_count += count
        while w._buffer_size >= w.max_container_size:  # each container exactly full, as
            before = w._buffer_size                     # when python-can adds them one by one
            w._flush()
            if w._buffer_size >= before:  # a closed file: python-can's flush writes nothing
                break


def read_frames(path: str | Path) -> list[can.Message]:
    """Every frame of a ``.log``, ``.blf`` or ``.asc`` log (python-can ``LogReader``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such log")
    try:
        with can.LogReader(path) as reader:
            return list(reader)
    except (ValueError, OSError, can.CanError) as error:
        raise ValueError(f"{path}: not a readable CAN log: {error}") from error
