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
7. **Reply length not checked.** ``readRx`` slices the parameters without comparing the status
   packet's length with the length asked for: a late status packet of an earlier request (same
   id) is taken as the answer, with bytes of its CRC as data. The bus checks the length and
   retries after letting the line settle (:func:`settle`).
8. **Sync read timeout.** ``syncReadTx`` allows ``(11 + L) * N`` byte times: nothing for the
   instruction itself nor for N return delays (N x 0.5 ms by default) - with a realistic
   latency setting 8 servos at 57,600 bps time out every time. The bus sets the timeout from
   :func:`sync_read_timeout_ms`.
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

__all__ = ["PacketHandler", "PortHandler", "release", "settle", "stuff", "sync_read_timeout_ms"]

# Blocking read slice: long enough not to spin, short against any packet timeout.
_READ_SLICE_S = 0.002
RETURN_DELAY_MAX_MS = 0.508      # Return Delay Time register at its maximum (254 * 2 us)
INSTRUCTION_BYTES = 14           # a read instruction on the wire before the reply starts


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

    def addStuffing(self, packet):
        packet[:] = stuff(packet)
        return packet


class PortHandler(sdk.PortHandler):
    """A serial port with the real latency (fix 2), monotonic time (3), blocking reads (4)."""

    def __init__(self, port_name: str, latency_ms: float = 16.0) -> None:
        super().__init__(port_name)
        self.latency_ms = float(latency_ms)

    def setupPort(self, cflag_baud):
        ok = super().setupPort(cflag_baud)
        self.ser.timeout = _READ_SLICE_S
        return ok

    def setPacketTimeout(self, packet_length):
        # The SDK's formula counts only the reply bytes; the instruction's own transmission
        # and the servo's Return Delay Time (up to 0.508 ms) come on top, which its 32 ms of
        # latency allowance used to hide. Sync reads set their own timeout (see the bus).
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (self.tx_time_per_byte * (packet_length + INSTRUCTION_BYTES)
                               + RETURN_DELAY_MAX_MS + 2.0 * self.latency_ms + 2.0)

    def getCurrentTime(self):
        return time.monotonic_ns() / 1e6


def sync_read_timeout_ms(port: sdk.PortHandler, n_servos: int, length: int,
                         latency_ms: float) -> float:
    """Timeout of a Sync Read: instruction + N status packets + N return delays + latency."""
    tx_bytes = 14 + n_servos
    rx_bytes = n_servos * (11 + length)
    return (port.tx_time_per_byte * (tx_bytes + rx_bytes) + n_servos * RETURN_DELAY_MAX_MS
            + 2.0 * latency_ms + 2.0)


def settle(port: sdk.PortHandler, latency_ms: float) -> None:
    """After a timeout or a corrupt packet: wait for stray bytes, then drop them."""
    time.sleep((2.0 * latency_ms + 2.0 + 30 * port.tx_time_per_byte) / 1000.0)
    port.clearPort()


def release(port: sdk.PortHandler) -> None:
    """Clear the SDK's busy flag after an exception escaped a transaction (fix 6)."""
    port.is_using = False
