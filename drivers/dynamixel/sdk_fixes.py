"""Work-arounds for behaviour of ``dynamixel_sdk`` (4.x) that is wrong for this rig.

Each fix has a test in ``tests/test_heads_sdk_fixes.py`` that shows the SDK's own behaviour.

1. **Byte stuffing on transmit.** ``Protocol2PacketHandler.addStuffing`` builds the stuffed
   packet in a *new* list when stuffing changes the length, and ``txPacket`` ignores the return
   value: an instruction whose parameters contain ``FF FF FD`` goes out unstuffed, and a servo
   that follows the e-manual mis-parses it. :class:`PacketHandler` stuffs in place.
2. **Fixed latency constant.** ``port_handler.LATENCY_TIMER = 16`` ms makes every timeout
   ``2 * 16 + 2`` ms plus the bytes, whatever the adapter's real latency timer is (1 ms after
   the usual FTDI fix, none on a pty): a missing servo costs 34 ms per try. :class:`PortHandler`
   uses the measured latency (``latency_ms``).
3. **Wall-clock timeouts.** The SDK times packets with ``time.time()``; a clock step (NTP)
   makes a timeout fire at once or never. We use ``time.monotonic()``.
4. **Busy polling.** The SDK opens the port with ``timeout=0`` and spins on ``read`` while it
   waits for a status packet (a whole core per bus). We read with a short blocking timeout,
   which returns as soon as the requested bytes are there (no added latency).
5. **Unsigned values.** ``read4ByteTxRx`` / ``GroupSyncRead.getData`` return unsigned ints; the
   bus decodes each register by its signedness (``Register.decode``) instead.
6. **A stuck busy flag.** ``is_using`` stays True when an exception (a vanished port) escapes
   mid-packet, after which every call returns ``COMM_PORT_BUSY``; :func:`release` clears it.
"""

from __future__ import annotations

import time

import dynamixel_sdk as sdk
from dynamixel_sdk.protocol2_packet_handler import (
    PKT_INSTRUCTION,
    PKT_LENGTH_H,
    PKT_LENGTH_L,
    Protocol2PacketHandler,
)

__all__ = ["PacketHandler", "PortHandler", "release", "stuff"]

# Blocking read slice: long enough not to spin, short against any packet timeout.
_READ_SLICE_S = 0.002


def stuff(packet: list[int]) -> list[int]:
    """Byte-stuff a Protocol 2.0 packet (header .. CRC placeholder) and fix its length field.

    After every ``FF FF FD`` inside instruction + parameters an extra ``FD`` is inserted
    (e-manual, Protocol 2.0 "Byte Stuffing"); the header itself is not stuffed.
    """
    length_in = packet[PKT_LENGTH_L] | (packet[PKT_LENGTH_H] << 8)
    body = packet[PKT_INSTRUCTION: PKT_INSTRUCTION + length_in - 2]
    out: list[int] = []
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    length_out = len(out) + 2
    crc = packet[PKT_INSTRUCTION + length_in - 2: PKT_INSTRUCTION + length_in]
    new = packet[:PKT_INSTRUCTION] + out + crc
    new[PKT_LENGTH_L] = length_out & 0xFF
    new[PKT_LENGTH_H] = (length_out >> 8) & 0xFF
    return new


class PacketHandler(Protocol2PacketHandler):
    """Protocol 2.0 packet handler with byte stuffing that reaches the wire (fix 1)."""

    def addStuffing(self, packet):  # noqa: N802 - SDK name
        packet[:] = stuff(packet)
        return packet


class PortHandler(sdk.PortHandler):
    """A serial port with the real latency (fix 2), monotonic time (3), blocking reads (4)."""

    def __init__(self, port_name: str, latency_ms: float = 16.0) -> None:
        super().__init__(port_name)
        self.latency_ms = float(latency_ms)

    def setupPort(self, cflag_baud):  # noqa: N802 - SDK name
        ok = super().setupPort(cflag_baud)
        self.ser.timeout = _READ_SLICE_S
        return ok

    def setPacketTimeout(self, packet_length):  # noqa: N802 - SDK name
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (self.tx_time_per_byte * packet_length
                               + 2.0 * self.latency_ms + 2.0)

    def getCurrentTime(self):  # noqa: N802 - SDK name
        return time.monotonic_ns() / 1e6


def release(port: sdk.PortHandler) -> None:
    """Clear the SDK's busy flag after an exception escaped a transaction (fix 6)."""
    port.is_using = False
