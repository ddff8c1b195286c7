"""E2E protection as evsil does it (``dbc/src/e2e.rs``), for building frames in tests.

AUTOSAR E2E Profile 1 style: byte 0 is the CRC, bits 8..11 the alive counter.
The CRC is CRC-8-SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over the
16-bit data ID (the CAN ID, high byte first) followed by every payload byte
except the CRC byte. The counter runs 0, 1, ..., 14, 0, ...; 15 is never sent.

Frames built here are byte-exact with the Rust sender (checked against its
hand vectors in ``tests/python/test_harness_e2e.py``). "Wrong" variants are
made on purpose: a CRC that is guaranteed wrong, a repeated counter, a jump.
"""

from __future__ import annotations

import dataclasses
import enum

import can

#: Counter values wrap after 14.
COUNTER_MODULO = 15
#: Largest accepted counter step of evsil's receivers (one lost frame tolerated).
MAX_DELTA_COUNTER = 2


def _table() -> list[int]:
    t = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        t.append(c)
    return t


_T = _table()


def crc8_j1850(data: bytes | bytearray, init: int = 0xFF) -> int:
    """CRC-8-SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF). ``crc8_j1850(b"123456789") == 0x4B``."""
    c = init
    for b in data:
        c = _T[c ^ b]
    return c ^ 0xFF


def crc(can_id: int, data: bytes | bytearray, crc_byte: int = 0) -> int:
    """The E2E CRC of a payload: over the 16-bit data ID (high byte first), then every byte but ``crc_byte``."""
    body = bytes(data[:crc_byte]) + bytes(data[crc_byte + 1 :])
    return crc8_j1850(bytes([(can_id >> 8) & 0xFF, can_id & 0xFF]) + body)


_crc = crc


def counter_of(data: bytes | bytearray) -> int:
    """The alive counter (bits 8..11)."""
    return data[1] & 0x0F if len(data) > 1 else -1


def crc_ok(can_id: int, data: bytes | bytearray) -> bool:
    """True when byte 0 is the right CRC for the rest of the frame (length not checked)."""
    return len(data) >= 2 and crc(can_id, data) == data[0]


def protect(can_id: int, data: bytes | bytearray, counter: int) -> bytes:
    """The payload with ``counter`` in bits 8..11 and the matching CRC in byte 0."""
    d = bytearray(data)
    d[1] = (d[1] & 0xF0) | (counter & 0x0F)
    d[0] = crc(can_id, d)
    return bytes(d)


def with_wrong_crc(can_id: int, data: bytes | bytearray) -> bytes:
    """The payload with a CRC that is certainly wrong (the right one, inverted)."""
    d = bytearray(data)
    d[0] = crc(can_id, d) ^ 0xFF
    return bytes(d)


def next_counter(counter: int, step: int = 1) -> int:
    return (counter + step) % COUNTER_MODULO


def is_protected(msg) -> bool:
    """True for a cantools message with ``<Name>_CRC`` and ``<Name>_Counter`` signals."""
    names = {s.name for s in msg.signals}
    return f"{msg.name}_CRC" in names and f"{msg.name}_Counter" in names


class Status(enum.Enum):
    """What evsil's ``E2eReceiver`` concludes about one frame's protection (``FrameVerdict``; a wrong
    length, evsil's MALFORMED, is CRC_ERROR here)."""

    OK = "OK"
    REPEATED = "REPEATED"
    WRONG_SEQUENCE = "WRONG_SEQUENCE"
    CRC_ERROR = "CRC_ERROR"


@dataclasses.dataclass
class Checker:
    """A Python model of ``evsil_dbc::e2e::E2eReceiver``'s frame verdicts.

    Feed it the frames of one message in bus order (from a log) to predict what
    the receiver counted. ``reset()`` is what the receiver does after a timeout
    (in both nodes: the next frame with a valid CRC re-synchronises).
    """

    can_id: int
    dlc: int
    max_delta: int = MAX_DELTA_COUNTER
    last: int | None = None
    counts: dict = dataclasses.field(default_factory=lambda: {s: 0 for s in Status})

    def check(self, data: bytes) -> Status:
        s = self._classify(bytes(data))
        self.counts[s] += 1
        return s

    def _classify(self, data: bytes) -> Status:
        if len(data) != self.dlc or not crc_ok(self.can_id, data):
            return Status.CRC_ERROR
        c = counter_of(data)
        if c >= COUNTER_MODULO:
            return Status.WRONG_SEQUENCE
        if self.last is None:
            self.last = c
            return Status.OK
        delta = (c + COUNTER_MODULO - self.last) % COUNTER_MODULO
        if delta == 0:
            return Status.REPEATED
        self.last = c
        return Status.OK if delta <= self.max_delta else Status.WRONG_SEQUENCE

    def reset(self) -> None:
        self.last = None


class E2eSender:
    """Builds E2E-protected frames of one message with cantools, counter advancing per frame.

    >>> tx = E2eSender(db, "VCU_MotorCmd", counter=5)
    >>> msg = tx.frame(MotorMode="DRIVE", MotorTorqueReq=12.3)      # counter 5, correct CRC
    >>> bad = tx.frame(MotorTorqueReq=250.0, crc="wrong")           # counter 6, CRC wrong
    >>> rep = tx.frame(MotorTorqueReq=250.0, counter=6)              # a repeated counter

    Signals not given keep their last value (initially 0 or the first choice).
    ``strict=False`` lets a test encode values outside the DBC's range.
    """

    def __init__(self, db, message: str, counter: int = 0, strict: bool = True):
        self.msg = db.get_message_by_name(message)
        if not is_protected(self.msg):
            raise ValueError(f"{message} is not E2E protected in the DBC (no {message}_CRC/_Counter signals)")
        self.counter = counter % COUNTER_MODULO
        self.strict = strict
        self.values = {s.name: 0 for s in self.msg.signals}

    def payload(self, *, counter: int | None = None, crc: str = "ok", **signals) -> bytes:
        """Encoded bytes. ``crc``: "ok" (correct), "wrong" (certainly wrong) or "zero"."""
        self.values.update(signals)
        c = self.counter if counter is None else counter
        if counter is None:
            self.counter = next_counter(self.counter)
        vals = dict(self.values)
        vals[f"{self.msg.name}_Counter"] = c & 0x0F if c < 15 else 14
        vals[f"{self.msg.name}_CRC"] = 0
        raw = bytearray(self.msg.encode(vals, strict=self.strict))
        raw[1] = (raw[1] & 0xF0) | (c & 0x0F)  # counter 15 too, on purpose
        if crc == "ok":
            return protect(self.msg.frame_id, raw, c)
        if crc == "wrong":
            raw[0] = _crc(self.msg.frame_id, raw) ^ 0xFF
            return bytes(raw)
        if crc == "zero":
            raw[0] = 0
            return bytes(raw)
        raise ValueError(f"crc={crc!r}: use 'ok', 'wrong' or 'zero'")

    def frame(self, **kw) -> can.Message:
        """A python-can message (standard ID) of :meth:`payload`."""
        return can.Message(arbitration_id=self.msg.frame_id, is_extended_id=False, data=self.payload(**kw))
