"""The bus side of one run (:class:`Exchange`): sending, receiving, decoding, counting and logging
frames, and the start-up exchange (HELLO, IDENTITY, CONSTANTS, DUMP).

Where the link moves ``struct can_frame`` records (``hil.link.FrameLink``, the stand-in) the
frames go as records from the encoder to the socket, the log and the model, and come back as
records to the log and the decoder (:meth:`Exchange.send_inputs`, :meth:`Exchange.receive`):
no python-can ``Message`` per frame.  Frames a ``tamper`` hook changes go as messages
(:meth:`Exchange.send`), and so does anything the records path does not take (a record with a
flag or more than 8 bytes, a link without records, a model whose ``receive`` is its own
without its own ``receive_inputs``: ``hil.faults.FaultModel`` has both, so a campaign case with no
fault takes the records path).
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
from ..link import CAN_FRAME, FRAME_FLAGS, unpack_messages
from ..logs import FrameLog
from .comparison import word_differences
from .errors import HilError, MismatchedPeer
from .model import ExpectedAnswer, FirmwareModel
from .result import SessionResult
from .wire import ID_BLOCK, ID_BLOCK_MASK, in_id_block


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
        #: records through the link (see the module docstring); the model takes them whole
        #: when its receive is FirmwareModel's own (a subclass's may look at each message)
        self.records = hasattr(self.link, "send_records") and \
            hasattr(self.link, "receive_records")
        #: (a subclass whose receive is its own takes records only with its own
        #: receive_inputs too: hil.faults.FaultModel)
        self.model_records = type(model).receive is FirmwareModel.receive or \
            type(model).receive_inputs is not FirmwareModel.receive_inputs
        inputs = [f.kind for f in protocol.input_frames]
        self.input_kinds = [(kind, inputs.count(kind)) for kind in dict.fromkeys(inputs)]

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

    def send_records(self, records: bytes, values: Sequence[int],
                     step: int) -> tuple[float, ExpectedAnswer | None]:
        """:meth:`send` of step ``step``'s input frames as ``Protocol.input_records`` encoded
        them (alive counter ``step & 0x0F``; ``values``: the words they carry), where the link
        takes records (:attr:`records`)."""
        alive = step & 0x0F
        count = len(values)
        self.awaited_step, self.status_for_step = step & 0xFFFF, 0
        first = time.time()  # one clock read for the batch: under UML each costs ~20 us
        self.link.send_records(records, count)
        self.log.sent_records(records, count, first, self.channel)
        sent = self.result.frames_sent
        for kind, frames in self.input_kinds:
            sent[kind] += frames
        if self.model_records:
            return first, self.model.receive_inputs(step, alive, values, records)
        expected = None
        for message in unpack_messages(records, count, self.channel, [first] * count):
            message.is_rx = False
            expected = self.model.receive(message) or expected
        return first, expected

    def receive(self, timeout: float, *, precise: bool = False) -> int:
        """Handles every frame queued, waiting up to ``timeout`` for the first; how many.
        ``precise``: the wait paces a schedule (see :meth:`FrameLink.receive`)."""
        if self.records:
            records, count, stamps = self.link.receive_records(timeout, precise=precise)
            if not count:
                return 0
            frames = list(CAN_FRAME.iter_unpack(records))
            if all(not word & FRAME_FLAGS and dlc <= 8 for word, dlc, _ in frames):
                self.log.received_records(records, count, stamps, self.channel)
                for (can_id, dlc, data), stamp in zip(frames, stamps, strict=True):
                    self._handle(can_id, can_id & ID_BLOCK_MASK == ID_BLOCK,
                                 data if dlc == 8 else data[:dlc], stamp)
                return count
            messages = unpack_messages(records, count, self.channel, stamps)
        else:
            messages = self.link.receive(timeout, precise=precise)
        if messages:
            self.log.received_all(messages)
        for message in messages:
            self.handle(message)
        return len(messages)

    def handle(self, message: can.Message) -> None:
        """One received frame (already in the log): counted, decoded, acted on."""
        self._handle(message.arbitration_id, in_id_block(message),
                     bytes(message.data[: message.dlc]), message.timestamp)

    def _handle(self, can_id: int, in_block: bool, data: bytes, timestamp: float) -> None:
        kind = self.kind_of.get(can_id, "other") if in_block else "other"
        self.result.frames_received[kind] += 1
        if can_id in self.torque_ids and kind == "torque":
            done = self.torque_rx.feed(can_id, data)
            if self.torque_rx.last_error is not None:
                self.result.plant_rejected[self.torque_rx.last_error.reason.name] += 1
            if done is not None:
                self.answer = (done.step, done.values, timestamp)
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
            fields = decoded.fields  # decode's own dict: every field but these two kept
            del fields["crc"], fields["alive"]
            if self.in_hello and self.identity is None and fields["page"] == IDENTITY_PAGE:
                self.identity = fields  # the answer to our HELLO (not a periodic page)
                return
            if self.in_hello and self.identity is not None and self.constants is None \
                    and fields["page"] == CONSTANTS_PAGE:
                self.constants = fields  # sent right after IDENTITY in that answer
                return
            status = self.result.status
            status.update(fields)  # the page's fields, not its page and step
            del status["page"], status["step"]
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
