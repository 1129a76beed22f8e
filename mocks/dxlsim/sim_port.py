"""An in-process ``dynamixel_sdk.PortHandler`` wired to a :class:`SimBus` (no pty, no thread).

Bytes the SDK writes go straight to the simulated servos; their status packets become readable
byte by byte at the times they would arrive on a real line: after the instruction's own
transmission, the servo's return delay, and 10 bits per byte at the port's baud rate.
"""

from __future__ import annotations

import time
from collections import deque

import serial

from drivers.dynamixel import sdk_fixes
from mocks.dxlsim.simbus import SimBus
from mocks.dxlsim.timing import sleep_until

__all__ = ["SimPortHandler"]


class SimPortHandler(sdk_fixes.PortHandler):
    """A PortHandler whose "serial port" is the simulated bus ``bus``."""

    def __init__(self, bus: SimBus, latency_ms: float = 2.0) -> None:
        super().__init__(f"dxlsim:{bus.name}", latency_ms=latency_ms)
        self.bus = bus
        self._rx: deque[tuple[float, int]] = deque()   # (arrival time, byte)
        self._line_free_at = 0.0

    # -- open/close ------------------------------------------------------------------------
    def setupPort(self, cflag_baud):  # SDK name
        if self.bus.vanished:
            raise serial.SerialException(f"could not open port {self.port_name}: "
                                         "[Errno 2] No such file or directory")
        self.is_open = True
        self._rx.clear()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def closePort(self):
        self.is_open = False
        self._rx.clear()

    def _check(self) -> None:
        if not self.is_open:
            raise serial.SerialException("port not open")
        if self.bus.vanished:
            self.is_open = False
            raise serial.SerialException("device reports readiness to read but returned no "
                                         "data (device disconnected or multiple access on port?)")

    # -- bytes -----------------------------------------------------------------------------
    def clearPort(self):
        self._check()
        now = time.monotonic()
        while self._rx and self._rx[0][0] <= now:
            self._rx.popleft()

    def getBytesAvailable(self):
        self._check()
        now = time.monotonic()
        return sum(1 for t, _ in self._rx if t <= now)

    def writePort(self, packet):
        self._check()
        data = bytes(packet)
        byte_s = self.bus.byte_time_s(self.baudrate)
        now = time.monotonic()
        t = max(now, self._line_free_at) + len(data) * byte_s     # the instruction's own time
        for gap, reply in self.bus.handle(data, self.baudrate):
            t += gap
            for b in reply:
                t += byte_s
                self._rx.append((t, b))
        self._line_free_at = t
        return len(data)

    def readPort(self, length):
        self._check()
        if not self._rx:
            time.sleep(0.0002)   # nothing will arrive: let the SDK's timeout run without spinning
            return b""
        # wait (briefly) for the bytes asked for, as a blocking serial read would
        k = min(length, len(self._rx)) - 1
        sleep_until(min(self._rx[k][0], time.monotonic() + 0.002))
        now = time.monotonic()
        out = bytearray()
        while self._rx and len(out) < length and self._rx[0][0] <= now:
            out.append(self._rx.popleft()[1])
        return bytes(out)
