"""Batched frame I/O on the SocketCAN socket that python-can opened: many frames per system call.

python-can's ``SocketcanBus`` opens, binds and filters the raw CAN socket (kernel acceptance
filter, ``SO_TIMESTAMPNS``); :class:`FrameLink` then moves a control step's frames through it
with ``sendmmsg(2)`` and ``recvmmsg(2)`` (glibc, through ctypes) instead of one ``send`` or
``recvmsg`` per frame, and waits inside ``recvmmsg`` (``MSG_WAITFORONE``, the socket's
``SO_RCVTIMEO`` as the time limit) instead of a ``select`` before each read.  The frames on
the bus are the same; what changes is the number of system calls.  That matters where each
one is expensive: under User-Mode Linux a system call costs 7-45 us (``time.time()`` timed
in the guest), and ``SocketcanBus.send`` makes three per frame (``time.time``, ``select``,
``send``), its ``recv`` two (``select``, ``recvmsg``).

Received frames carry the kernel's receive timestamp, as python-can's do.

The tester's fast path moves the records themselves (:meth:`FrameLink.send_records`,
:meth:`FrameLink.receive_records`: ``struct can_frame`` bytes, no python-can ``Message`` per
frame); :meth:`FrameLink.send` and :meth:`FrameLink.receive` are the same calls on messages.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import select
import socket
import struct
from collections.abc import Sequence

import can
from can.interfaces.socketcan.constants import (
    CAN_EFF_FLAG,
    CAN_ERR_FLAG,
    CAN_RTR_FLAG,
    SO_TIMESTAMPNS,
)
from can.interfaces.socketcan.constants import MAX_11_BIT_ID as CAN_SFF_MASK
from can.interfaces.socketcan.constants import MAX_29_BIT_ID as CAN_EFF_MASK

#: recvmmsg: block for the first frame only (Linux's value: neither Python's socket module nor
#: python-can defines it)
MSG_WAITFORONE = 0x10000

#: struct can_frame: can_id (u32), len (u8), 3 padding bytes, data[8]
CAN_FRAME = struct.Struct("=IB3x8s")
TIMESPEC = struct.Struct("@qq")
TIMEVAL = struct.Struct("@ll")
SEND_RETRIES = 100         # waits for room in a full transmit queue before giving up
SEND_RETRY_WAIT_S = 0.01


class _Iovec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _Msghdr(ctypes.Structure):
    _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32),
                ("msg_iov", ctypes.POINTER(_Iovec)), ("msg_iovlen", ctypes.c_size_t),
                ("msg_control", ctypes.c_void_p), ("msg_controllen", ctypes.c_size_t),
                ("msg_flags", ctypes.c_int)]


class _Mmsghdr(ctypes.Structure):
    _fields_ = [("msg_hdr", _Msghdr), ("msg_len", ctypes.c_uint)]


#: struct cmsghdr: cmsg_len (size_t), cmsg_level (int), cmsg_type (int), then the data
_CMSG_HEADER = ctypes.sizeof(ctypes.c_size_t) + 2 * ctypes.sizeof(ctypes.c_int)
_CMSG_SPACE = _CMSG_HEADER + TIMESPEC.size
#: one receive's control message as the kernel lays it out: cmsghdr, then the timespec
_CMSG_TIMESTAMP = struct.Struct("@Niiqq")
assert _CMSG_TIMESTAMP.size == _CMSG_SPACE
#: the CAN_ID word's flags: a record with any of them is no classic 11-bit data frame
FRAME_FLAGS = CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG


def _libc():
    library = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    for name in ("sendmmsg", "recvmmsg"):
        if not hasattr(library, name):
            raise OSError(f"this C library has no {name}(2)")
    library.sendmmsg.argtypes = [ctypes.c_int, ctypes.POINTER(_Mmsghdr), ctypes.c_uint,
                                 ctypes.c_int]
    library.recvmmsg.argtypes = [ctypes.c_int, ctypes.POINTER(_Mmsghdr), ctypes.c_uint,
                                 ctypes.c_int, ctypes.c_void_p]
    library.sendmmsg.restype = library.recvmmsg.restype = ctypes.c_int
    return library


class _Vector:
    """``capacity`` message headers, each over one 16-byte frame buffer (and, for receiving,
    room for one SO_TIMESTAMPNS control message)."""

    def __init__(self, capacity: int, control: bool):
        self.capacity = capacity
        self.frames = ctypes.create_string_buffer(CAN_FRAME.size * capacity)
        self.control = ctypes.create_string_buffer(_CMSG_SPACE * capacity) if control else None
        self.iov = (_Iovec * capacity)()
        self.headers = (_Mmsghdr * capacity)()
        base = ctypes.addressof(self.frames)
        for i in range(capacity):
            self.iov[i].iov_base = base + i * CAN_FRAME.size
            self.iov[i].iov_len = CAN_FRAME.size
            header = self.headers[i].msg_hdr
            header.msg_iov = ctypes.pointer(self.iov[i])
            header.msg_iovlen = 1
        if control:  # every header as it was before any receive, restored in one copy
            base = ctypes.addressof(self.control)
            for i in range(capacity):
                header = self.headers[i].msg_hdr
                header.msg_control = base + i * _CMSG_SPACE
                header.msg_controllen = _CMSG_SPACE
            self._pristine = bytes(self.headers)
        self.used = 0  # headers the kernel filled on the last receive

    def reset(self) -> None:
        """Restores the headers (control lengths) that the kernel overwrote on the last
        receive and clears the control messages (a frame without one reads as time 0.0)."""
        if self.control is None or not self.used:
            return
        ctypes.memmove(self.headers, self._pristine, len(self._pristine))
        ctypes.memset(self.control, 0, _CMSG_SPACE * self.used)
        self.used = 0


def pack_messages(records, messages: Sequence[can.Message]) -> None:
    """``messages`` as ``struct can_frame`` records from the start of ``records`` (a writable
    buffer with room for them), as ``sendmmsg`` hands them to the kernel."""
    for i, message in enumerate(messages):
        can_id = message.arbitration_id
        if message.is_extended_id:
            can_id = (can_id & CAN_EFF_MASK) | CAN_EFF_FLAG
        else:
            can_id &= CAN_SFF_MASK
        if message.is_remote_frame:
            can_id |= CAN_RTR_FLAG
        CAN_FRAME.pack_into(records, i * CAN_FRAME.size, can_id, message.dlc,
                            bytes(message.data))


def unpack_messages(frames: bytes, count: int, channel: str,
                    timestamps: Sequence[float]) -> list[can.Message]:
    """The first ``count`` ``struct can_frame`` records of ``frames`` as python-can messages
    (received: ``is_rx``), with their receive times."""
    messages = []
    for i in range(count):
        can_id, dlc, data = CAN_FRAME.unpack_from(frames, i * CAN_FRAME.size)
        messages.append(can.Message(
            timestamp=timestamps[i],
            arbitration_id=can_id & (CAN_EFF_MASK if can_id & CAN_EFF_FLAG else CAN_SFF_MASK),
            is_extended_id=bool(can_id & CAN_EFF_FLAG),
            is_remote_frame=bool(can_id & CAN_RTR_FLAG),
            is_error_frame=bool(can_id & CAN_ERR_FLAG),
            dlc=dlc, data=data[:min(dlc, 8)], channel=channel, is_rx=True,
            check=False))
    return messages


class FrameBuffer:
    """Frame records queued in memory as the kernel hands them over (``struct can_frame``):
    the bench's in-process stand-in for a socket (``hil.session.standin``)."""

    def __init__(self, capacity: int):
        self.records = bytearray(CAN_FRAME.size * capacity)
        self.count = 0

    def put(self, can_id: int, data: bytes) -> None:
        """One standard data frame (``data``: at most 8 bytes)."""
        if (self.count + 1) * CAN_FRAME.size > len(self.records):
            self.records.extend(bytes(len(self.records)))
        CAN_FRAME.pack_into(self.records, self.count * CAN_FRAME.size, can_id & CAN_SFF_MASK,
                            len(data), data)
        self.count += 1

    def take_records(self) -> tuple[bytes, int]:
        """Every record queued and how many; the queue is then empty."""
        count, self.count = self.count, 0
        return bytes(self.records[:count * CAN_FRAME.size]), count

    def put_records(self, records: bytes) -> None:
        """Records as :meth:`take_records` gives them, queued after the others."""
        end = self.count * CAN_FRAME.size
        self.records[end:end + len(records)] = records
        self.count += len(records) // CAN_FRAME.size


class FrameLink:
    """``send(messages)`` and ``receive(timeout)`` on ``bus``'s socket, batched.

    ``bus`` is a python-can ``SocketcanBus`` (its ``socket`` is used as it is configured);
    ``capacity`` bounds the frames moved by one call.
    """

    def __init__(self, bus: can.BusABC, channel: str, capacity: int = 32):
        self.bus = bus
        self.channel = channel
        self.fd = bus.socket.fileno()
        self._libc = _libc()
        self._out = _Vector(capacity, control=False)
        self._in = _Vector(capacity, control=True)
        self.system_calls = 0  # sendmmsg, recvmmsg and setsockopt calls made
        self._receive_timeout: float | None = None  # SO_RCVTIMEO now (None: for ever)

    def send(self, messages: Sequence[can.Message]) -> None:
        """Puts ``messages`` on the bus in order; raises ``can.CanOperationError`` on failure."""
        for start in range(0, len(messages), self._out.capacity):
            self._send_batch(messages[start:start + self._out.capacity])

    def send_each(self, messages: Sequence[can.Message]) -> list[bool]:
        """Puts ``messages`` on the bus in order, batched; per frame whether it went out (one
        the full transmit queue kept out after ``SEND_RETRIES`` waits is skipped, and the
        next ones are tried)."""
        sent: list[bool] = []
        while len(sent) < len(messages):
            batch = messages[len(sent):len(sent) + self._out.capacity]
            try:
                self._send_batch(batch)
                sent += [True] * len(batch)
            except can.CanOperationError as error:
                done = getattr(error, "frames_sent", 0)
                sent += [True] * done + [False]
        return sent

    def send_records(self, records: bytes, count: int) -> None:
        """:meth:`send` of ``count`` frames given as ``struct can_frame`` records (``records``:
        ``count`` x 16 bytes, e.g. ``Protocol.input_records``)."""
        capacity, size = self._out.capacity, CAN_FRAME.size
        for start in range(0, count, capacity):
            batch = min(capacity, count - start)
            ctypes.memmove(self._out.frames, records[start * size:(start + batch) * size]
                           if start or batch != count else records, batch * size)
            self._send_packed(batch)

    def _send_batch(self, messages: Sequence[can.Message]) -> None:
        pack_messages(self._out.frames, messages)
        self._send_packed(len(messages))

    def _send_packed(self, count: int) -> None:
        """The first ``count`` records of the send buffer onto the bus, in order."""
        done, retries = 0, 0
        while done < count:
            self.system_calls += 1
            sent = self._libc.sendmmsg(self.fd, ctypes.byref(self._out.headers[done]),
                                       count - done, 0)
            if sent < 0:
                code = ctypes.get_errno()
                if code in (errno.ENOBUFS, errno.EINTR) and retries < SEND_RETRIES:
                    retries += 1            # the interface's queue is full: wait, then retry
                    self.system_calls += 1
                    select.select([], [self.fd], [], SEND_RETRY_WAIT_S)
                    continue
                error = can.CanOperationError(
                    f"sendmmsg on {self.channel}: {os.strerror(code)} (frame {done + 1} of "
                    f"{count}, after {retries} retries)", code)
                error.frames_sent = done  # those before it went out
                raise error
            done += sent

    def receive(self, timeout: float | None, *, precise: bool = False) -> list[can.Message]:
        """Every frame queued now; when there is none, waits up to ``timeout`` seconds (None:
        for ever) for the first.  An empty list means the time ran out (or a signal came).

        The wait is inside ``recvmmsg``, whose time limit (``SO_RCVTIMEO``) the kernel counts
        in scheduler ticks (milliseconds): right for a limit that data normally beats.
        ``precise`` waits in ``select`` instead (a high-resolution timer, one more system
        call), for waits that pace a schedule."""
        records, count, stamps = self.receive_records(timeout, precise=precise)
        return unpack_messages(records, count, self.channel, stamps) if count else []

    def receive_records(self, timeout: float | None, *,
                        precise: bool = False) -> tuple[bytes, int, list[float]]:
        """:meth:`receive` as ``(records, count, timestamps)``: the ``struct can_frame``
        records as the kernel filled them (``count`` x 16 bytes, its flags in the identifier
        word, :data:`FRAME_FLAGS`) and each one's receive time."""
        if timeout is not None and timeout <= 0:
            return self._take(socket.MSG_DONTWAIT)
        if precise:
            taken = self._take(socket.MSG_DONTWAIT)
            if taken[1]:
                return taken
            self.system_calls += 1
            readable, _, _ = select.select([self.fd], [], [], timeout)
            return self._take(socket.MSG_DONTWAIT) if readable else taken
        self._set_receive_timeout(timeout)
        return self._take(MSG_WAITFORONE)

    def _set_receive_timeout(self, timeout: float | None) -> None:
        """SO_RCVTIMEO, set only when it changes (a lockstep run waits with one value)."""
        if timeout == self._receive_timeout:
            return
        if timeout is None:
            seconds = microseconds = 0  # 0: no limit
        else:
            seconds, microseconds = divmod(max(1, round(timeout * 1e6)), 1_000_000)
        self.system_calls += 1
        self.bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                                   TIMEVAL.pack(seconds, microseconds))
        self._receive_timeout = timeout

    def _take(self, flags: int) -> tuple[bytes, int, list[float]]:
        self._in.reset()
        self.system_calls += 1
        count = self._libc.recvmmsg(self.fd, self._in.headers, self._in.capacity, flags, None)
        if count < 0:
            code = ctypes.get_errno()
            if code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return b"", 0, []
            raise can.CanOperationError(f"recvmmsg on {self.channel}: {os.strerror(code)}",
                                        code)
        self._in.used = count
        if not count:
            return b"", 0, []
        control = ctypes.string_at(self._in.control, count * _CMSG_SPACE)
        return ctypes.string_at(self._in.frames, count * CAN_FRAME.size), count, [
            seconds + nanoseconds * 1e-9
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS else 0.0
            for _, level, kind, seconds, nanoseconds in _CMSG_TIMESTAMP.iter_unpack(control)]
