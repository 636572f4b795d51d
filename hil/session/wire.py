"""What travels on the bus for one firmware: its protocol and Q formats (:class:`WireFormat`), the
identifier block both sides accept, and the 32-bit word convention of the frames.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from can.interfaces.socketcan.constants import CAN_RTR_FLAG

from codegen.protocol import (
    Protocol,
    describe_protocol,
)
from reference.fixed.qformat import QFormat

#: the protocol's identifier block, the acceptance filter of both sides: 0x100..0x13F, data
#: frames with 11-bit identifiers only (the kernel filter's mask also covers the RTR flag)
ID_BLOCK, ID_BLOCK_MASK = 0x100, 0x7C0
CAN_FILTERS = [{"can_id": ID_BLOCK, "can_mask": ID_BLOCK_MASK | CAN_RTR_FLAG, "extended": False}]


@dataclass(frozen=True)
class WireFormat:
    """What a firmware folder's frames carry: the protocol and the two Q formats of its values."""

    protocol: Protocol
    endpoint: QFormat
    torque: QFormat
    #: ``intermediate.json`` "state_layout": (field, shape) of every state word, for names
    state_layout: tuple = ()

    @classmethod
    def of_firmware(cls, folder: str | Path) -> WireFormat:
        """From ``folder/intermediate.json`` (sizes and the plan's formats the C was built with)."""
        path = Path(folder) / "intermediate.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not a generated firmware folder")
        data = json.loads(path.read_text())
        formats = data["formats"]
        wire = cls.of_sizes(data["n"], data["m"], formats["endpoint"], formats["torque"], data)
        layout = tuple((name, tuple(shape)) for name, shape in data.get("state_layout", ()))
        return cls(wire.protocol, wire.endpoint, wire.torque, layout)

    def word_names(self) -> list[str]:
        """``theta_e[0][1]``, ... : the name of every state word, in DUMP order."""
        names = []
        for name, shape in self.state_layout:
            for index in np.ndindex(*shape) if shape else [()]:
                names.append(name + "".join(f"[{i}]" for i in index))
        return names

    @classmethod
    def of_sizes(cls, n: int, m: int, endpoint_frac: int, torque_frac: int,
                 identity: dict | None = None) -> WireFormat:
        """``identity``: the intermediate description (its digest is the firmware's)."""
        protocol = describe_protocol(n, m, endpoint_frac=endpoint_frac, torque_frac=torque_frac,
                                     identity=identity)
        return cls(protocol, QFormat(endpoint_frac, 32), QFormat(torque_frac, 32))


def in_id_block(message: can.Message) -> bool:
    """Whether the acceptance filters of both sides let ``message`` through."""
    return (not message.is_extended_id and not message.is_remote_frame
            and message.arbitration_id & ID_BLOCK_MASK == ID_BLOCK)


def int32(word: int) -> int:
    """A 32-bit pattern (binary angles come as 0 .. 2^32 - 1) as int32 two's complement."""
    word &= 0xFFFFFFFF
    return word - (1 << 32) if word & 0x80000000 else word
