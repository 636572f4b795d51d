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
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType, TracebackType

import can
from can.util import channel2int

BINARY_FORMATS = ("blf", "asc")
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

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:  # clean-up after the first signal is never cut short
            return
        if self.depth:
            self.pending = signum
            return
        self.received = signum
        raise Interrupted(signum)

    @contextmanager
    def critical(self) -> Iterator[None]:
        """A block that a signal never interrupts; a signal that came meanwhile is raised after."""
        self.depth += 1
        try:
            yield
        finally:
            self.depth -= 1
            if not self.depth and self.pending is not None and self.received is None:
                self.received, self.pending = self.pending, None
                raise Interrupted(self.received)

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

    @property
    def paths(self) -> tuple[Path, Path]:
        return self.text_path, self.binary_path

    def open(self) -> FrameLog:
        self.folder.mkdir(parents=True, exist_ok=True)
        self._writers = [can.io.CanutilsLogWriter(self.text_path, channel=self.channel)]
        try:
            binary = (can.io.BLFWriter(self.binary_path, channel=1)
                      if self.binary_path.suffix == ".blf"
                      else can.io.ASCWriter(self.binary_path, channel=1))
        except BaseException:
            self._writers[0].stop()
            raise
        self._writers.append(binary)
        return self

    def _write(self, messages: Sequence[can.Message]) -> None:
        """Every message to both logs, in order; one signal-free block for the batch."""
        if not self._writers:
            raise RuntimeError(f"{self.text_path}: the frame log is not open")
        if self.guard is None:
            self._write_each(messages)
            return
        with self.guard.critical():
            self._write_each(messages)

    def _write_each(self, messages: Sequence[can.Message]) -> None:
        text, binary = self._writers
        numbers = self._channel_numbers
        for message in messages:
            text.on_message_received(message)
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
        """Pushes the text log to the file (the BLF container is written on close)."""
        for writer in self._writers:
            file = getattr(writer, "file", None)
            if file is not None and not file.closed and isinstance(writer,
                                                                   can.io.CanutilsLogWriter):
                file.flush()

    def close(self) -> None:
        """Flushes and finalises both logs (the BLF header holds the object count)."""
        writers, self._writers = self._writers, []
        if self.guard is None:
            for writer in writers:
                writer.stop()
            return
        with self.guard.critical():
            for writer in writers:
                writer.stop()

    def __enter__(self) -> FrameLog:
        return self.open()

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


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
