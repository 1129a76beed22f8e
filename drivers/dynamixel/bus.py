"""A Dynamixel Protocol 2.0 bus over ``dynamixel_sdk``: registers by name in SI units.

Every SDK call returns a result tuple; :class:`DxlBus` turns each into a value or an exception
naming the servo, the register and the SDK's own error text:

* no status packet (``COMM_RX_TIMEOUT``) -> retried, then :class:`DeviceTimeout`;
* a corrupt status packet (``COMM_RX_CORRUPT``, CRC) or a servo reporting a CRC error -> retried,
  then :class:`DeviceCommError`;
* the port vanishing (pyserial raises) -> reopened for up to ``reopen_s`` seconds, then
  :class:`DeviceCommError`;
* the status packet's alert bit -> register 70 is read and :class:`HardwareFault` raised with the
  decoded bits (``servo 2: overload``);
* data limit / access errors from the servo -> :class:`LimitError` / :class:`DeviceCommError`.

One control cycle is :meth:`sync_write` (all goals, one packet) plus :meth:`sync_read` (one
instruction, one status per servo).
"""

from __future__ import annotations

import contextlib
import logging
import termios
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import dynamixel_sdk as sdk
import serial

from drivers.dynamixel import sdk_fixes
from drivers.dynamixel.control_table import STANDARD, ControlTable, Register, table_for
from drivers.dynamixel.hardware_error import (
    ALERT_BIT,
    decode_hardware_error,
    status_error_text,
)
from drivers.dynamixel.stats import BusStats, instrument
from drivers.errors import (
    DeviceCommError,
    DeviceNotFound,
    DeviceTimeout,
    HardwareFault,
    LimitError,
)

__all__ = ["BusStats", "DxlBus", "ServoInfo"]

log = logging.getLogger(__name__)

# what a vanished port raises: pyserial's own errors, OS errors, and termios.error from
# pyserial's unwrapped tcflush in reset_input_buffer
_PORT_ERRORS = (serial.SerialException, OSError, termios.error)
SCAN_BAUDS = (57600, 1000000, 115200, 2000000, 3000000, 4000000, 9600)
_RETRY = (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT, sdk.COMM_PORT_BUSY, sdk.COMM_RX_FAIL)
_ERR_DATA_LIMIT, _ERR_ACCESS, _ERR_CRC = 6, 7, 3


@dataclass(frozen=True)
class ServoInfo:
    """A servo found by a scan."""

    id: int
    model: int
    model_name: str
    firmware: int | None


class DxlBus:
    """One serial bus of X-series servos. Use as a context manager or call :meth:`close`."""

    def __init__(self, port: sdk.PortHandler, *, url: str, baud: int = 57600,
                 retries: int = 3, reopen_s: float = 2.0,
                 packet_handler: sdk.Protocol2PacketHandler | None = None) -> None:
        self.port = port
        self.ph = packet_handler or sdk_fixes.PacketHandler()
        self.url = url
        self.baud = int(baud)
        self.retries = int(retries)
        self.reopen_s = float(reopen_s)
        self.stats = BusStats()
        self._tables: dict[int, ControlTable] = {}
        # one transaction at a time on the half-duplex line, whichever thread asks
        self._lock = threading.RLock()
        instrument(self.port, self.stats)

    # -- port ------------------------------------------------------------------------------
    def open(self) -> DxlBus:
        try:
            ok = self.port.openPort() and self.port.setBaudRate(self.baud)
        except _PORT_ERRORS as exc:
            raise DeviceNotFound(f"cannot open the port: {exc}", device=self.url) from None
        if not ok:
            raise DeviceNotFound(f"cannot open the port at {self.baud} bps", device=self.url)
        return self

    def close(self) -> None:
        try:
            if self.port.is_open:
                self.port.closePort()
        except _PORT_ERRORS:
            pass

    def __enter__(self) -> DxlBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_baud(self, baud: int) -> None:
        if not self.port.setBaudRate(int(baud)):
            raise DeviceCommError(f"baud rate {baud} not supported", device=self.url)
        self.baud = int(baud)

    def _reopen(self, exc: BaseException) -> None:
        """The port vanished (USB unplugged): wait up to ``reopen_s`` for it to come back."""
        sdk_fixes.release(self.port)
        self.close()
        deadline = time.monotonic() + self.reopen_s
        while True:
            try:
                if self.port.openPort() and self.port.setBaudRate(self.baud):
                    self.stats.reopens += 1
                    log.warning("%s: port came back after: %s", self.url, exc)
                    return
            except _PORT_ERRORS:
                pass
            if time.monotonic() > deadline:
                raise DeviceCommError(f"port vanished and did not come back within "
                                      f"{self.reopen_s:g} s ({exc})", device=self.url) from None
            time.sleep(0.05)

    # -- one transaction with retries ------------------------------------------------------
    def _txrx(self, sid: int | str, register: str | None,
              fn: Callable[[], tuple[Any, int, int]], *, check_alert: bool = True) -> Any:
        """Run ``fn`` (-> value, comm result, status error) with bounded retries.

        ``sid`` is the servo id, or a label (``"1,2,3"``) for a group transaction whose
        per-servo status the caller checks.
        """
        with self._lock:
            return self._txrx_locked(sid, register, fn, check_alert)

    def _txrx_locked(self, sid: int | str, register: str | None,
                     fn: Callable[[], tuple[Any, int, int]], check_alert: bool) -> Any:
        device = f"servo {sid}" if isinstance(sid, int) else f"servos {sid}"
        comm, error, text = sdk.COMM_TX_FAIL, 0, ""
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
            try:
                value, comm, error = fn()
            except _PORT_ERRORS as exc:
                self._reopen(exc)
                comm, text = sdk.COMM_TX_FAIL, str(exc)
                continue
            if comm == sdk.COMM_PORT_BUSY:
                sdk_fixes.release(self.port)
            if comm in _RETRY or comm == sdk.COMM_TX_FAIL:
                text = self.ph.getTxRxResult(comm)
                if comm in (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT):
                    self._settle()
                continue
            if comm != sdk.COMM_SUCCESS:
                raise DeviceCommError(self.ph.getTxRxResult(comm), device=device,
                                      register=register)
            if error & 0x7F == _ERR_CRC:
                comm, text = sdk.COMM_RX_CORRUPT, self.ph.getRxPacketError(error)
                continue
            if isinstance(sid, int):
                self.stats.rx_packets += 1
                self._check_status(sid, register, error, check_alert)
            return value
        where = dict(device=device, register=register)
        if comm == sdk.COMM_RX_TIMEOUT:
            raise DeviceTimeout(f"no reply after {self.retries + 1} tries ({text})", **where)
        raise DeviceCommError(f"failed after {self.retries + 1} tries ({text})", **where)

    def _check_status(self, sid: int, register: str | None, error: int,
                      check_alert: bool) -> None:
        number = error & 0x7F
        if error & ALERT_BIT and check_alert:
            self.raise_hardware_error(sid)
        if number == _ERR_DATA_LIMIT:
            raise LimitError(f"servo {sid} refused the value of {register}: "
                             f"{self.ph.getRxPacketError(number)}", device=f"servo {sid}",
                             register=register)
        if number == _ERR_ACCESS:
            raise DeviceCommError(f"{self.ph.getRxPacketError(number)} (EEPROM registers are "
                                  "writable only with torque off)", device=f"servo {sid}",
                                  register=register)
        if number:
            raise DeviceCommError(f"servo reported {status_error_text(number)} "
                                  f"({self.ph.getRxPacketError(number)})",
                                  device=f"servo {sid}", register=register)

    def _latency_ms(self) -> float:
        return float(getattr(self.port, "latency_ms", 16.0))

    def _settle(self) -> None:
        # a vanished port is handled by the next attempt
        with contextlib.suppress(*_PORT_ERRORS):
            sdk_fixes.settle(self.port, self._latency_ms())

    # -- servos and registers --------------------------------------------------------------
    def table(self, sid: int) -> ControlTable:
        """The control table of servo ``sid`` (pinged once, then cached)."""
        if sid not in self._tables:
            self.ping(sid)
        return self._tables[sid]

    def register(self, sid: int, name: str) -> Register:
        try:
            return self.table(sid)[name]
        except KeyError as exc:
            raise LimitError(str(exc.args[0]), device=f"servo {sid}") from None

    def ping(self, sid: int) -> ServoInfo:
        """Ping one servo; its model decides the control table used for it."""
        model = self._txrx(sid, None, lambda: self.ph.ping(self.port, sid), check_alert=False)
        try:
            firmware = self._txrx(sid, "firmware_version", lambda: self._read_bytes(sid, 6, 1),
                                  check_alert=False)[0]
        except DeviceTimeout:       # status return level 0: only pings are answered
            firmware = None
        table = table_for(model)
        if table is None:
            log.warning("servo %d: unknown model %d, using the %s table", sid, model,
                        STANDARD.model_name)
        self._tables[sid] = table or STANDARD
        return ServoInfo(sid, model, table.model_name if table else f"model {model}", firmware)

    def broadcast_ping(self) -> list[ServoInfo]:
        """All servos answering a broadcast ping at the current baud rate."""
        with self._lock:
            try:
                found, comm = self.ph.broadcastPing(self.port)
            except _PORT_ERRORS as exc:
                self._reopen(exc)
                found, comm = self.ph.broadcastPing(self.port)
        out = []
        for sid in sorted(found):
            model, firmware = found[sid]
            table = table_for(model)
            self._tables[sid] = table or STANDARD
            self.stats.rx_packets += 1
            out.append(ServoInfo(sid, model, table.model_name if table else f"model {model}",
                                 firmware))
        if comm not in (sdk.COMM_SUCCESS, sdk.COMM_RX_TIMEOUT) and not out:
            log.info("%s: broadcast ping: %s", self.url, self.ph.getTxRxResult(comm))
        return out

    def scan(self, bauds: Sequence[int] | None = None,
             ids: Iterable[int] | None = None) -> dict[int, list[ServoInfo]]:
        """Servos per baud rate: broadcast ping, then (if nothing answered) ping ``ids``."""
        result: dict[int, list[ServoInfo]] = {}
        for baud in bauds or (self.baud,):
            self.set_baud(baud)
            found = self.broadcast_ping()
            if not found and ids is not None:
                for sid in ids:
                    try:
                        found.append(self.ping(sid))
                    except (DeviceTimeout, DeviceCommError):
                        continue
            if found:
                result[baud] = found
        return result

    def _read_bytes(self, sid: int, address: int, size: int) -> tuple[list[int], int, int]:
        data, comm, error = self.ph.readTxRx(self.port, sid, address, size)
        if comm == sdk.COMM_SUCCESS and len(data) != size and not error & 0x7F:
            comm = sdk.COMM_RX_CORRUPT      # a stale reply to another request (fix 7)
        return data, comm, error

    def read_raw(self, sid: int, name: str, *, check_alert: bool = True) -> int:
        reg = self.register(sid, name)
        data = self._txrx(sid, name, lambda: self._read_bytes(sid, reg.address, reg.size),
                          check_alert=check_alert)
        return reg.decode(data)

    def read(self, sid: int, name: str, *, check_alert: bool = True) -> float | int:
        """Register ``name`` of servo ``sid`` in SI units (rad, rad/s, V, s, ...)."""
        return self.register(sid, name).to_si(self.read_raw(sid, name, check_alert=check_alert))

    def write_raw(self, sid: int, name: str, raw: int, *, check_alert: bool = True) -> None:
        reg = self.register(sid, name)
        if reg.access != "RW":
            raise LimitError(f"{name} is read-only", device=f"servo {sid}", register=name)
        if reg.lo is not None and not reg.lo <= raw <= reg.hi:
            raise LimitError(f"{name} = {raw} outside {reg.lo}..{reg.hi}",
                             device=f"servo {sid}", register=name)
        data = list(reg.encode(raw))
        self._txrx(sid, name, lambda: (None, *self.ph.writeTxRx(
            self.port, sid, reg.address, reg.size, data)), check_alert=check_alert)

    def write(self, sid: int, name: str, value: float, *, check_alert: bool = True) -> None:
        """Write register ``name`` from SI units; checked against the e-manual range first."""
        self.write_raw(sid, name, self.register(sid, name).from_si(value),
                       check_alert=check_alert)

    def hardware_error(self, sid: int) -> tuple[str, ...]:
        """The decoded Hardware Error Status (register 70) of servo ``sid``."""
        return decode_hardware_error(self.read_raw(sid, "hardware_error_status",
                                                   check_alert=False))

    def raise_hardware_error(self, sid: int) -> None:
        faults = self.hardware_error(sid)
        if faults:
            raise HardwareFault(", ".join(faults) + " (the servo switched torque off; fix the "
                                "cause, then reboot it)", device=f"servo {sid}", faults=faults)

    def reboot(self, sid: int, wait_s: float = 0.5) -> None:
        """Reboot servo ``sid`` (clears its hardware error; torque comes back off)."""
        self._txrx(sid, None, lambda: (None, *self.ph.reboot(self.port, sid)),
                   check_alert=False)
        deadline = time.monotonic() + wait_s
        while True:  # the servo answers again once booted
            try:
                self.ping(sid)
                return
            except DeviceTimeout:
                if time.monotonic() > deadline:
                    raise

    def recover(self, sid: int, torque: bool = True) -> None:
        """Recovery, only when asked: reboot, then re-enable torque."""
        self.reboot(sid)
        if torque:
            self.write_raw(sid, "torque_enable", 1)

    # -- one control cycle -----------------------------------------------------------------
    def sync_write(self, name: str, values: Mapping[int, float], *, raw: bool = False) -> None:
        """One Sync Write packet setting register ``name`` on every servo in ``values``."""
        if not values:
            return
        sids = list(values)
        reg = self.register(sids[0], name)
        group = sdk.GroupSyncWrite(self.port, self.ph, reg.address, reg.size)
        for sid in sids:
            r = self.register(sid, name)
            v = int(values[sid]) if raw else r.from_si(values[sid])
            if r.lo is not None and not r.lo <= v <= r.hi:
                raise LimitError(f"{name} = {v} outside {r.lo}..{r.hi}",
                                 device=f"servo {sid}", register=name)
            group.addParam(sid, list(r.encode(v)))

        def tx():
            comm = group.txPacket()
            sdk_fixes.release(self.port)
            return None, comm, 0
        self._txrx(",".join(map(str, sids)), name, tx)

    def sync_read_raw(self, sids: Sequence[int], names: Sequence[str], *,
                      check_alert: bool = True) -> dict[int, dict[str, int]]:
        """One Sync Read of the span covering ``names`` (raw values); status errors kept."""
        regs = [self.register(sids[0], n) for n in names]
        start = min(r.address for r in regs)
        length = max(r.address + r.size for r in regs) - start
        ids = list(sids)

        def txrx():
            comm = self.ph.syncReadTx(self.port, start, length, ids, len(ids), False)
            if comm != sdk.COMM_SUCCESS:
                sdk_fixes.release(self.port)
                return None, comm, 0
            self.port.setPacketTimeoutMillis(sdk_fixes.sync_read_timeout_ms(
                self.port, len(ids), length, self._latency_ms()))
            out, errors = {}, {}
            for sid in ids:
                data, comm, error = self.ph.readRx(self.port, sid, length)
                if comm == sdk.COMM_SUCCESS and len(data) != length and not error & 0x7F:
                    comm = sdk.COMM_RX_CORRUPT          # fix 7: not the reply asked for
                if comm != sdk.COMM_SUCCESS:
                    return None, comm, 0
                out[sid], errors[sid] = data, error
            return (out, errors), comm, 0

        data, errors = self._txrx(",".join(map(str, ids)), ",".join(names), txrx)
        self.stats.rx_packets += len(ids)
        result = {}
        for sid in ids:
            self._check_status(sid, ",".join(names), errors[sid], check_alert)
            block = data[sid]
            result[sid] = {r.name: r.decode(block[r.address - start: r.address - start + r.size])
                           for r in regs}
        return result

    def sync_read(self, sids: Sequence[int], names: Sequence[str], *,
                  check_alert: bool = True) -> dict[int, dict[str, float | int]]:
        """Like :meth:`sync_read_raw`, in SI units."""
        raw = self.sync_read_raw(sids, names, check_alert=check_alert)
        return {sid: {n: self.register(sid, n).to_si(v) for n, v in vals.items()}
                for sid, vals in raw.items()}

    def torque_off_all(self, sids: Iterable[int]) -> list[str]:
        """Best effort (used on abort): torque off every servo, alert bits ignored.

        Returns the problems met instead of raising, so the abort path always completes.
        """
        problems = []
        for sid in sids:
            try:
                self.write_raw(sid, "torque_enable", 0, check_alert=False)
            except Exception as exc:
                problems.append(f"servo {sid}: {exc}")
        return problems
