"""The simulated bus served on a pseudo-terminal, so the real SDK opens it like /dev/ttyUSB0.

``open_url("dxlsim://?ids=1,2,3,4&model=xl430")`` (registry kind ``simulators``) returns a
:class:`PtyServer`; ``.path`` is the device to open, :meth:`serve_forever` answers until
:meth:`close`. Replies are paced like a real line: the instruction's own transmission time,
then each servo's return delay, then 10 bits per byte at the baud rate the client set on the pty.
The servos only answer at their own baud rate (scan tests try several).

With a ``vanish`` fault the pty is torn down (the client's reads fail as on a USB unplug) and a
new one appears after the given time; ``.path`` is then a symlink that moves to the new pty, as
a udev ``/dev/serial/by-id`` link does.
"""

from __future__ import annotations

import contextlib
import os
import select
import tempfile
import termios
import threading
import time
import tty

from drivers.registry import DeviceUrl
from mocks.dxlsim.port import bus_from_url
from mocks.dxlsim.simbus import SimBus
from mocks.dxlsim.timing import sleep_until

__all__ = ["PtyServer", "open_url"]

_SPEEDS = {getattr(termios, f"B{b}"): b for b in (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
    1152000, 2000000, 2500000, 3000000, 3500000, 4000000) if hasattr(termios, f"B{b}")}


class PtyServer:
    """Serves ``sim`` on a pty. ``stable_path``: publish a symlink that survives re-creation."""

    def __init__(self, sim: SimBus, *, stable_path: bool = False) -> None:
        self.sim = sim
        self._closing = threading.Event()
        self._dir = tempfile.mkdtemp(prefix="dxlsim-") if stable_path else None
        self._master = self._slave = -1
        self.slave_path = ""
        self._line_free_at = 0.0
        self._open()
        self.path = os.path.join(self._dir, "ttyDXL0") if self._dir else self.slave_path
        if self._dir:
            self._link()

    def _open(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.slave_path = os.ttyname(self._slave)

    def _link(self) -> None:
        tmp = self.path + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(self.slave_path, tmp)
        os.replace(tmp, self.path)

    def _teardown(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1
        if self._dir:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

    def client_baud(self) -> int | None:
        """The baud rate the client set on the pty (termios is shared by master and slave)."""
        try:
            speed = termios.tcgetattr(self._slave)[5]
        except (termios.error, OSError):
            return None
        return _SPEEDS.get(speed)

    def serve_forever(self) -> None:
        """Answer instruction packets until :meth:`close`."""
        while not self._closing.is_set():
            if self.sim.vanished:
                if self._master >= 0:
                    self._teardown()
                time.sleep(0.01)
                continue
            if self._master < 0:
                self._open()
                if self._dir:
                    self._link()
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(self._master, 4096)
            except OSError:
                if self._closing.is_set():
                    return
                time.sleep(0.01)
                continue
            t_rx = time.monotonic()
            baud = self.client_baud() or 1000000
            byte_s = self.sim.byte_time_s(baud)
            replies = self.sim.handle(data, self.client_baud())
            # the bytes were on the line one after the other, after whatever was there before
            t = max(t_rx, self._line_free_at) + len(data) * byte_s
            for gap, pkt in replies:
                t += gap + len(pkt) * byte_s
                sleep_until(t)
                try:
                    os.write(self._master, pkt)
                except OSError:
                    break
            self._line_free_at = t

    def close(self) -> None:
        self._closing.set()
        self._teardown()
        if self._dir:
            with contextlib.suppress(OSError):
                os.rmdir(self._dir)

    def __enter__(self) -> PtyServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_url(url: DeviceUrl) -> PtyServer:
    """A pty server for the simulated bus a ``dxlsim://`` URL names."""
    return PtyServer(bus_from_url(url), stable_path="vanish" in url.query)
