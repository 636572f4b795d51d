"""The bus side of one run (:class:`Exchange`): sending, receiving, decoding, counting and logging
frames, and the start-up exchange (HELLO, IDENTITY, CONSTANTS, DUMP).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import can

from codegen.protocol import (
    CONSTANTS_PAGE,
    ID_DUMP,
    ID_HELLO,
    ID_STATUS,
    IDENTITY_PAGE,
    AliveTracker,
    Assembler,
    Decoded,
    PeerMismatch,
    Protocol,
    ProtocolError,
    Reject,
    check_config_digest,
    check_peer_digest,
)

from ..board.nodes import open_link
from ..logs import FrameLog
from .comparison import word_differences
from .errors import HilError, MismatchedPeer
from .model import ExpectedAnswer, FirmwareModel
from .result import SessionResult
from .wire import in_id_block


class Exchange:
    """The bus side of one run: sending, receiving, decoding, counting, logging."""

    def __init__(self, bus: can.BusABC, log: FrameLog, protocol: Protocol, channel: str,
                 result: SessionResult, model: FirmwareModel, link=open_link):
        self.link = link(bus, channel)  # FrameLink on SocketCAN (``link``: what opens it)
        self.log = log
        self.protocol = protocol
        self.channel = channel
        self.result = result
        self.model = model  # what the firmware will do with what we send
        self.names: list[str] = []  # state word names (WireFormat.word_names)
        self.torque_rx = Assembler(protocol, protocol.torque_frames)
        self.status_alive = AliveTracker()
        self.kind_of = {f.can_id: f.kind for f in protocol.all_frames}
        self.torque_ids = {f.can_id for f in protocol.torque_frames}
        self.answer: tuple[int, tuple[int, ...], float] | None = None  # step, words, timestamp
        self.status_for_step = 0  # STATUS frames received carrying the step awaited
        self.awaited_step: int | None = None
        self.plant_step = 0
        self.dump_alive = AliveTracker()
        self.dump: dict[int, int] = {}          # word index -> word, since the last HELLO
        self.identity: dict | None = None       # the IDENTITY page answering the last HELLO
        self.constants: dict | None = None      # the CONSTANTS page answering it
        self.in_hello = False

    def message(self, can_id: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=can_id, data=data, is_extended_id=False,
                           channel=self.channel)

    def send(self, messages: Sequence[can.Message],
             step: int) -> tuple[float, ExpectedAnswer | None]:
        """Sends the frames in order; returns the wall time of the first and the firmware's
        answer to them as the model predicts it (None: they complete no step)."""
        self.awaited_step, self.status_for_step = step & 0xFFFF, 0
        first = time.time()  # one clock read for the batch: under UML each costs ~40 us
        for message in messages:
            message.timestamp = first
            message.channel = self.channel
        self.link.send(messages)
        self.log.sent_all(messages)
        expected = None
        for message in messages:
            self.result.frames_sent[self.kind_of.get(message.arbitration_id, "other")] += 1
            expected = self.model.receive(message) or expected
        return first, expected

    def receive(self, timeout: float, *, precise: bool = False) -> int:
        """Handles every frame queued, waiting up to ``timeout`` for the first; how many.
        ``precise``: the wait paces a schedule (see :meth:`FrameLink.receive`)."""
        messages = self.link.receive(timeout, precise=precise)
        if messages:
            self.log.received_all(messages)
        for message in messages:
            self.handle(message)
        return len(messages)

    def handle(self, message: can.Message) -> None:
        """One received frame (already in the log): counted, decoded, acted on."""
        can_id = message.arbitration_id
        kind = self.kind_of.get(can_id, "other") if in_id_block(message) else "other"
        self.result.frames_received[kind] += 1
        data = bytes(message.data[: message.dlc])
        if can_id in self.torque_ids and kind == "torque":
            done = self.torque_rx.feed(can_id, data)
            if self.torque_rx.last_error is not None:
                self.result.plant_rejected[self.torque_rx.last_error.reason.name] += 1
            if done is not None:
                self.answer = (done.step, done.values, message.timestamp)
            return
        if kind == "dump" and can_id == ID_DUMP:
            decoded = self._checked(can_id, data, self.dump_alive)
            if decoded is not None:
                self.dump[decoded.fields["word_index"]] = decoded.value
            return
        if kind == "status" and can_id == ID_STATUS:
            decoded = self._checked(can_id, data, self.status_alive)
            if decoded is None:
                return
            fields = {k: v for k, v in decoded.fields.items() if k not in ("crc", "alive")}
            if self.in_hello and self.identity is None and fields["page"] == IDENTITY_PAGE:
                self.identity = fields  # the answer to our HELLO (not a periodic page)
                return
            if self.in_hello and self.identity is not None and self.constants is None \
                    and fields["page"] == CONSTANTS_PAGE:
                self.constants = fields  # sent right after IDENTITY in that answer
                return
            self.result.status.update({k: v for k, v in fields.items()
                                       if k not in ("page", "step")})
            self.result.status_history.append({"plant_step": self.plant_step, **fields})
            if decoded.step == self.awaited_step:
                self.status_for_step += 1
            return
        # another node's frame inside our block (our own frames never come back)
        self.result.plant_rejected[Reject.UNKNOWN_ID.name] += 1

    def _checked(self, can_id: int, data: bytes, alive: AliveTracker) -> Decoded | None:
        """A DUMP or STATUS frame decoded and its alive counter checked; None (the rejection
        counted by reason) when it fails either."""
        try:
            decoded = self.protocol.decode(can_id, data)
            alive.check(can_id, decoded.alive)
        except ProtocolError as error:
            self.result.plant_rejected[error.reason.name] += 1
            return None
        return decoded

    def hello(self, timeout_s: float, words: int, when: str,
              not_compared: str | None = None) -> dict:
        """The start-up exchange (also after a firmware restart, and at the end): sends HELLO
        with the plant's digest, then receives STATUS page IDENTITY and ``words`` DUMP frames
        (the firmware's state words); the plant's receivers of those start afresh.  Raises
        :class:`MismatchedPeer` when the firmware's digest is not the plant's; records the
        exchange in ``result.hellos`` and any state word that differs from the model's
        (``not_compared``: why the words are not compared, recorded instead)."""
        self.status_alive = AliveTracker()
        self.torque_rx.alive = AliveTracker()
        self.dump_alive = AliveTracker()
        self.dump, self.identity, self.constants, self.in_hello = {}, None, None, True
        self.awaited_step = None
        message = self.message(ID_HELLO, self.protocol.encode_hello())
        message.timestamp = time.time()
        self.link.send([message])
        self.log.sent(message)
        self.result.frames_sent["hello"] += 1
        self.model.receive(message)
        give_up = time.monotonic() + timeout_s
        try:
            while self.identity is None or len(self.dump) < words or (
                    self.protocol.constants_digest and self.constants is None):
                remaining = give_up - time.monotonic()
                if remaining <= 0:
                    got = "no IDENTITY page" if self.identity is None else (
                        f"{len(self.dump)} of {words} DUMP frames" if len(self.dump) < words
                        else "no CONSTANTS page")
                    raise HilError(f"{when}: {got} from the firmware within {timeout_s:g} s "
                                   f"of the HELLO (a firmware without the start-up exchange, "
                                   f"or none on {self.channel}); every frame is in "
                                   f"{self.log.text_path}")
                self.receive(remaining)
        finally:
            self.in_hello = False
        try:  # the other arm, plan or protocol? (then the words mean nothing here)
            check_config_digest(self.protocol, self.identity)
        except PeerMismatch as error:
            raise MismatchedPeer(f"{when}: {error}") from None
        dump = [self.dump[i] for i in sorted(self.dump)]
        self.result.hellos.append({"when": when, "identity": self.identity,
                                   "constants": self.constants, "words": dump,
                                   "words_not_compared": not_compared})
        reply = self.model.hello_replies[-1] if self.model.hello_replies else None
        differ = []
        if reply is not None and reply.words is not None and not_compared is None:
            differ = word_differences(dump, reply.words, self.names, when)
            self.result.word_mismatches += differ
        try:  # the same description: are the binary's constants its constants?
            check_peer_digest(self.protocol, self.identity, constants=self.constants)
        except PeerMismatch as error:
            words_too = f"; {'; '.join(differ[:3])}" if differ else ""
            raise MismatchedPeer(f"{when}: {error}{words_too}") from None
        return self.identity

    def drain(self, seconds: float) -> None:
        """Reads whatever arrives within ``seconds`` (trailing status frames)."""
        give_up = time.perf_counter() + seconds
        while True:
            remaining = give_up - time.perf_counter()
            if remaining <= 0 or not self.receive(remaining, precise=True):
                return
