"""Protocol 2.0 framing written from the ROBOTIS e-manual, independent of ``dynamixel_sdk``.

Packet: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS... | CRC_L CRC_H`` where LEN counts
INST + params + CRC *after* byte stuffing (an ``FD`` inserted after every ``FF FF FD`` in
INST..params) and the CRC-16 (polynomial 0x8005, init 0, no reflection) covers header to the
last parameter as transmitted. A status packet has INST ``0x55`` followed by the error byte.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["HEADER", "STATUS", "Instruction", "Parser", "crc16", "status_packet", "stuff",
           "unstuff"]

HEADER = bytes((0xFF, 0xFF, 0xFD, 0x00))
STATUS = 0x55
BROADCAST = 0xFE


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes | bytearray) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0), the e-manual's ``update_crc``."""
    crc = 0
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after each ``FF FF FD`` in ``body`` (instruction/error + parameters)."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the ``FD`` that follows each ``FF FF FD`` (inverse of :func:`stuff`)."""
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        if (b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF
                and i + 1 < len(body) and body[i + 1] == 0xFD):
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def packet(sid: int, body: bytes) -> bytes:
    """A full packet from ID and the unstuffed body (instruction/0x55+error, params)."""
    stuffed = stuff(body)
    length = len(stuffed) + 2
    head = HEADER + bytes((sid, length & 0xFF, length >> 8))
    crc = crc16(head + stuffed)
    return head + stuffed + bytes((crc & 0xFF, crc >> 8))


def status_packet(sid: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55)."""
    return packet(sid, bytes((STATUS, error & 0xFF)) + bytes(params))


@dataclass(frozen=True)
class Instruction:
    """A received instruction packet (parameters unstuffed)."""

    id: int
    instruction: int
    params: bytes
    raw_length: int   # bytes on the wire


class Parser:
    """Incremental parser: feed bytes, get complete instruction packets with a valid CRC.

    Packets with a bad CRC are dropped silently (a servo cannot know whom to answer); bytes
    before a header are skipped. ``crc_errors`` counts the dropped packets.
    """

    def __init__(self, max_length: int = 1024) -> None:
        self.buf = bytearray()
        self.max_length = max_length
        self.crc_errors = 0

    def feed(self, data: bytes) -> list[Instruction]:
        self.buf += data
        out: list[Instruction] = []
        while True:
            start = self.buf.find(HEADER[:3])
            if start < 0:
                # keep a possible partial header at the end
                keep = 2 if self.buf.endswith(b"\xff\xff") else 1 if self.buf.endswith(
                    b"\xff") else 0
                del self.buf[: len(self.buf) - keep]
                return out
            del self.buf[:start]
            if len(self.buf) < 7:
                return out
            if self.buf[3] != 0x00:   # FF FF FD FD is stuffing, not a header
                del self.buf[:3]
                continue
            length = self.buf[5] | (self.buf[6] << 8)
            if length < 3 or length > self.max_length:
                del self.buf[:3]
                continue
            total = 7 + length
            if len(self.buf) < total:
                return out
            frame = bytes(self.buf[:total])
            if crc16(frame[:-2]) != (frame[-2] | (frame[-1] << 8)):
                self.crc_errors += 1
                del self.buf[:3]
                continue
            del self.buf[:total]
            body = unstuff(frame[7:-2])
            out.append(Instruction(frame[4], body[0], body[1:], total))
