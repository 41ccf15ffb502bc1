"""The cart's CAN protocol: ``hil/cart.dbc`` plus an alive counter and a CRC-8
on every frame, encoded and checked in one place for both nodes.

Every frame carries a 4-bit alive counter in byte 6 (bits 48-51) and in byte 7
a CRC-8 (SAE J1850: polynomial 0x1D, init 0xFF, final xor 0xFF) over bytes
0-6 followed by the low byte of the frame id, so a frame copied to another id
fails too. A receiver rejects, and counts by reason:

=============  ============================================================
unknown_id     an id the DBC does not define (foreign traffic)
bad_length     a data length other than the DBC's
bad_crc        the CRC does not match (corruption)
stale_counter  the counter did not advance by 1..MAX_COUNTER_JUMP since
               the last accepted frame of that id (a repeat, a replay or
               a frame from the past)
=============  ============================================================

What this protects against and what it does not is in docs/can.md
(the CAN protocol): it detects corruption, repetition and loss; it does
not authenticate anyone (CAN has no authentication).
"""

from __future__ import annotations

import collections
import functools
from pathlib import Path
from typing import Optional

from cpsmc.common.resources import dbc_path

DBC_PATH = dbc_path()
COUNTER_MODULO = 16
#: Accepted whatever their alive counter: a new session starts the counters
#: afresh (the DBC's comment on Session).
SESSION_MESSAGES = frozenset({"Session", "SessionAck"})


def enum(message: str, signal: str, dbc_path: str | Path = DBC_PATH) -> dict[str, int]:
    """A signal's value table (the DBC's ``VAL_``): name → value. Both nodes
    read their state, reason and source codes from here, never from a copy."""
    return dict(value_tables(str(dbc_path)).get((message, signal), {}))


@functools.lru_cache(maxsize=None)
def value_tables(path: str) -> dict[tuple[str, str], dict[str, int]]:
    """(message, signal) → its value table, as cantools reads the DBC."""
    import cantools

    db = cantools.database.load_file(path)
    return {(m.name, s.name): {str(label): int(value) for value, label in s.choices.items()}
            for m in db.messages for s in m.signals if s.choices}


#: The cart's state (HeartbeatCart, MotorStatus*), why and by whom an EmergencyStop was sent.
CART_STATE = enum("HeartbeatCart", "State")
CONTROLLER_STATE = enum("HeartbeatController", "State")
STOP_REASON = enum("EmergencyStop", "Reason")
STOP_SOURCE = enum("EmergencyStop", "Source")
SESSION_COMMAND = enum("Session", "Command")
SESSION_RESULT = enum("SessionAck", "Result")
MAX_COUNTER_JUMP = 7   # accept up to 6 lost frames between two accepted ones


def _crc8_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


_TABLE = _crc8_table()


def crc8(data: bytes) -> int:
    """CRC-8 SAE J1850 (check value of b"123456789" is 0x4B)."""
    crc = 0xFF
    for byte in data:
        crc = _TABLE[crc ^ byte]
    return crc ^ 0xFF


def frame_crc(frame_id: int, data: bytes) -> int:
    """The CRC byte of a frame: over bytes 0-6 and the id's low byte."""
    return crc8(bytes(data[:7]) + bytes([frame_id & 0xFF]))


class FrameRejected(ValueError):
    """A received frame failed a check; ``reason`` is one of the module's table."""

    def __init__(self, reason: str, frame_id: int):
        super().__init__(f"frame 0x{frame_id:03X} rejected: {reason}")
        self.reason = reason
        self.frame_id = frame_id


class CartProtocol:
    """Encoder and checker of the cart's frames for one node.

    ``encode(name, **signals)`` fills the counter and CRC and returns a
    :class:`can.Message`; ``decode(msg)`` checks a received frame and returns
    (message name, signals) or raises :class:`FrameRejected` (counted in
    :attr:`rejected`)."""

    def __init__(self, dbc_path: str | Path = DBC_PATH):
        import can
        import cantools

        self._message = can.Message
        self.db = cantools.database.load_file(str(dbc_path))
        self.dbc_text = Path(dbc_path).read_text()
        self._by_name = {m.name: m for m in self.db.messages}
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._tx_counter: dict[int, int] = collections.defaultdict(int)
        self._rx_counter: dict[int, int] = {}
        self.rejected: collections.Counter = collections.Counter()
        self.accepted = 0
        #: "Message.Signal" → how many values sent were outside the signal's
        #: range (or not a number) and went out at its nearest limit.
        self.saturated: collections.Counter = collections.Counter()
        self._limits = {m.name: {sig.name: (sig.minimum, sig.maximum) for sig in m.signals
                                 if sig.minimum is not None and sig.maximum is not None}
                        for m in self.db.messages}

    def warm_up(self) -> None:
        """Encode and decode every message once, touching no counter: cantools
        builds its codecs on first use, which a 1 kHz loop cannot wait for."""
        for message in self.db.messages:
            zeros = {sig.name: 0 for sig in message.signals}
            message.decode(message.encode(zeros, strict=False), decode_choices=False)

    def cycle_time_s(self, name: str) -> Optional[float]:
        cycle = self._by_name[name].cycle_time
        return cycle / 1000.0 if cycle else None

    def encode(self, name: str, **signals) -> can.Message:
        """The frame of message ``name``. A value beyond its signal's DBC range
        (infinities included) goes out at the nearest limit, as a real sensor
        saturates, and is counted in :attr:`saturated`. Not a number is no
        reading at all: ValueError naming the signal (a cart stops on it, a
        CartFault), never a plausible value on the bus."""
        message = self._by_name[name]
        limits = self._limits[name]
        for key, value in signals.items():
            if key in limits and not limits[key][0] <= value <= limits[key][1]:
                if value != value:
                    raise ValueError(f"{name}.{key}: not a number, no reading to send")
                low, high = limits[key]
                signals[key] = high if value > high else low
                self.saturated[f"{name}.{key}"] += 1
        counter = self._tx_counter[message.frame_id]
        self._tx_counter[message.frame_id] = (counter + 1) % COUNTER_MODULO
        data = bytearray(message.encode({**signals, "Counter": counter, "Crc": 0}, strict=False))
        data[7] = frame_crc(message.frame_id, data)
        return self._message(arbitration_id=message.frame_id, data=bytes(data), is_extended_id=False)

    def check(self, msg: can.Message) -> cantools.database.Message:
        """The DBC message of a frame that passes every check (else FrameRejected)."""
        fid = msg.arbitration_id
        message = self._by_id.get(fid) if not msg.is_extended_id else None
        reason = None
        if message is None:
            reason = "unknown_id"
        elif len(msg.data) != message.length:
            reason = "bad_length"
        elif frame_crc(fid, msg.data) != msg.data[7]:
            reason = "bad_crc"
        elif message.name not in SESSION_MESSAGES:
            counter = msg.data[6] & 0x0F
            last = self._rx_counter.get(fid)
            if last is not None and not 1 <= (counter - last) % COUNTER_MODULO <= MAX_COUNTER_JUMP:
                reason = "stale_counter"
            else:
                self._rx_counter[fid] = counter
        if reason is not None:
            self.rejected[reason] += 1
            raise FrameRejected(reason, fid)
        self.accepted += 1
        return message

    def resync(self) -> None:
        """A new session: the next frame of every id sets its expected counter."""
        self._rx_counter.clear()

    def decode(self, msg: can.Message) -> tuple[str, dict]:
        message = self.check(msg)
        return message.name, message.decode(msg.data, decode_choices=False)
