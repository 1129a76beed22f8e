"""A simulated bus: servos sharing one half-duplex line, instruction handling, fault injection.

:meth:`SimBus.handle` takes the bytes a host wrote and returns the status packets the servos
send back, each with the silent gap before it (the servo's return delay), so a port can put them
on the "wire" at the configured baud rate (10 bits per byte). Instructions (e-manual, Protocol
2.0): ping (also broadcast), read, write, reg write, action, factory reset, reboot, sync
read/write, bulk read/write; anything else gets error 2 (instruction error).
"""

from __future__ import annotations

import random
import struct
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

from drivers.dynamixel.control_table import ControlTable
from drivers.dynamixel.hardware_error import encode_hardware_error
from mocks.dxlsim.protocol import BROADCAST, Instruction, Parser, status_packet
from mocks.dxlsim.servo import SimServo

__all__ = ["BAUD_CODES", "Faults", "SimBus", "SimClock"]

BAUD_CODES = {0: 9600, 1: 57600, 2: 115200, 3: 1000000, 4: 2000000, 5: 3000000, 6: 4000000,
              7: 4500000}
CODE_FOR_BAUD = {v: k for k, v in BAUD_CODES.items()}
PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT = 1, 2, 3, 4, 5, 6, 8
SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE = 0x82, 0x83, 0x92, 0x93
INSTRUCTION_ERROR, LENGTH_ERROR = 2, 5
REBOOT_S = 0.15   # silent while booting (real servos: a few hundred ms)


class SimClock:
    """Simulated seconds: real monotonic time times ``speed`` (``speed=10``: 10x faster)."""

    def __init__(self, speed: float = 1.0) -> None:
        self.speed = float(speed)
        self._t0 = time.monotonic()

    def __call__(self) -> float:
        return (time.monotonic() - self._t0) * self.speed


@dataclass
class Faults:
    """Fault injection. ``hwerr``: (servo id, error bits, after N goal moves);
    ``vanish``: (after N instruction packets, for D real seconds; D <= 0: forever)."""

    drop: float = 0.0
    corrupt: float = 0.0
    timing: bool = True
    hwerr: list[tuple[int, int, int]] = field(default_factory=list)
    vanish: tuple[int, float] | None = None
    seed: int = 0
    alert: bool = True        # False: hardware errors only in register 70, no alert bit

    @staticmethod
    def parse_hwerr(text: str) -> list[tuple[int, int, int]]:
        """``"2:overload@3;1:overheating"`` -> [(2, 0x20, 3), (1, 0x04, 0)]."""
        out = []
        for item in filter(None, (s.strip() for s in text.replace(";", " ").split())):
            sid, rest = item.split(":", 1)
            name, _, after = rest.partition("@")
            out.append((int(sid), encode_hardware_error(name.split("+")), int(after or 0)))
        return out

    @staticmethod
    def parse_vanish(text: str) -> tuple[int, float]:
        after, _, duration = text.partition(":")
        return int(after), float(duration or 0.5)


class SimBus:
    """Servos ``ids`` of one model on one line. Thread-safe (one lock per bus)."""

    def __init__(self, name: str, ids: Iterable[int], table: ControlTable, *,
                 baud: int = 57600, speed: float = 1.0, faults: Faults | None = None,
                 return_delay_s: float | None = None) -> None:
        self.name = name
        self.clock = SimClock(speed)
        self.faults = faults or Faults()
        self.rng = random.Random(self.faults.seed)
        self.lock = threading.RLock()
        self.parser = Parser()
        self.servos: list[SimServo] = [SimServo(i, table, self.clock) for i in ids]
        for s in self.servos:
            s.mem[8] = CODE_FOR_BAUD.get(baud, 1)
            if return_delay_s is not None:
                s.mem[9] = round(return_delay_s / 2e-6)
        self.instructions = 0
        self.log: list[tuple[int, int]] = []        # (instruction, id) of every packet handled
        self.registered: dict[int, tuple[int, bytes]] = {}
        self._booting_until: dict[int, float] = {}
        self._vanished_until: float | None = None
        self._hwerr_pending = list(self.faults.hwerr)
        self._apply_hwerr()

    # -- public helpers --------------------------------------------------------------------
    def servo(self, sid: int) -> SimServo:
        for s in self.servos:
            if s.id == sid:
                return s
        raise KeyError(f"no simulated servo {sid} on bus {self.name!r}")

    def writes(self) -> list[tuple[int, int]]:
        """The state-changing instructions received so far (instruction, id)."""
        return [e for e in self.log if e[0] in (WRITE, REG_WRITE, ACTION, SYNC_WRITE,
                                                 BULK_WRITE, REBOOT, FACTORY_RESET)]

    @property
    def vanished(self) -> bool:
        with self.lock:
            if self._vanished_until is None:
                return False
            if time.monotonic() >= self._vanished_until:
                self._vanished_until = None
                return False
            return True

    def vanish(self, duration_s: float) -> None:
        """The port disappears for ``duration_s`` real seconds (<= 0: until :meth:`restore`)."""
        with self.lock:
            self._vanished_until = time.monotonic() + (duration_s if duration_s > 0 else 1e9)
            self.parser = Parser()

    def restore(self) -> None:
        with self.lock:
            self._vanished_until = None

    # -- the wire --------------------------------------------------------------------------
    def handle(self, data: bytes, client_baud: int | None = None) -> list[tuple[float, bytes]]:
        """Bytes from the host -> [(gap before it in s, status packet bytes), ...]."""
        with self.lock:
            replies: list[tuple[float, bytes]] = []
            for inst in self.parser.feed(data):
                self.instructions += 1
                self.log.append((inst.instruction, inst.id))
                replies += self._dispatch(inst, client_baud)
                v = self.faults.vanish
                if v and self.instructions == v[0]:
                    self.vanish(v[1])
                    return []
            return [self._inject(gap, pkt) for gap, pkt in replies
                    if not (self.faults.drop and self.rng.random() < self.faults.drop)]

    def byte_time_s(self, baud: int) -> float:
        return 10.0 / baud if self.faults.timing else 0.0

    def _inject(self, gap: float, pkt: bytes) -> tuple[float, bytes]:
        if self.faults.corrupt and self.rng.random() < self.faults.corrupt:
            b = bytearray(pkt)
            i = self.rng.randrange(7, len(b))
            b[i] ^= 1 << self.rng.randrange(8)
            pkt = bytes(b)
        return gap, pkt

    def _listening(self, client_baud: int | None) -> list[SimServo]:
        now = self.clock()
        out = []
        for s in self.servos:
            if self._booting_until.get(id(s), -1.0) > now:
                continue
            if client_baud is not None and BAUD_CODES.get(s.mem[8]) != client_baud:
                continue   # at the wrong baud rate the servo sees only framing garbage
            out.append(s)
        return out

    def _apply_hwerr(self) -> None:
        for item in list(self._hwerr_pending):
            sid, bits, after = item
            try:
                s = self.servo(sid)
            except KeyError:
                continue
            if s.moves >= after:
                s.set_hardware_error(bits)
                self._hwerr_pending.remove(item)

    # -- instructions ----------------------------------------------------------------------
    def _dispatch(self, inst: Instruction, client_baud: int | None) -> list[tuple[float, bytes]]:
        servos = self._listening(client_baud)
        if inst.instruction == PING:
            targets = sorted(servos, key=lambda s: s.id) if inst.id == BROADCAST else [
                s for s in servos if s.id == inst.id]
            return [(s.return_delay_s, self._status(s, 0, struct.pack(
                "<HB", s.table.model_number, s.mem[6]))) for s in targets]
        if inst.id == BROADCAST:
            return self._broadcast(inst, servos)
        targets = [s for s in servos if s.id == inst.id]
        if not targets:
            return []
        s = targets[0]
        level = s.status_return_level          # before a reboot resets it
        error, params = self._unicast(s, inst)
        out = [(s.return_delay_s, self._status(s, error, params))]
        if inst.instruction == REBOOT and not error:
            s.reboot()
            self._booting_until[id(s)] = self.clock() + REBOOT_S * self.clock.speed
        self._apply_hwerr()
        # Status Return Level: 0 ping only (handled above), 1 ping + read, 2 everything
        if level < 1 or (level < 2 and inst.instruction != READ):
            return []
        return out

    def _status(self, s: SimServo, error: int, params: bytes = b"") -> bytes:
        if s.hardware_error and self.faults.alert:
            error |= 0x80
        return status_packet(s.id, error, params)

    def _unicast(self, s: SimServo, inst: Instruction) -> tuple[int, bytes]:
        p, i = inst.params, inst.instruction
        if i == READ:
            if len(p) != 4:
                return LENGTH_ERROR, b""
            addr, length = struct.unpack("<HH", p)
            error, data = s.read(addr, length)
            return error, data
        if i == WRITE:
            if len(p) < 3:
                return LENGTH_ERROR, b""
            error = s.write(p[0] | p[1] << 8, p[2:])
            self._apply_hwerr()
            return error, b""
        if i == REG_WRITE:
            if len(p) < 3:
                return LENGTH_ERROR, b""
            error = s.check_write(p[0] | p[1] << 8, p[2:])
            if not error:
                self.registered[s.id] = (p[0] | p[1] << 8, p[2:])
                s.mem[69] = 1
            return error, b""
        if i == ACTION:
            self._action([s])
            return 0, b""
        if i == REBOOT:
            return 0, b""
        if i == FACTORY_RESET:
            s.factory_reset(p[0] if p else 0xFF)
            return 0, b""
        return INSTRUCTION_ERROR, b""

    def _action(self, servos: list[SimServo]) -> None:
        for s in servos:
            if s.id in self.registered:
                addr, data = self.registered.pop(s.id)
                s.write(addr, data)
                s.mem[69] = 0
        self._apply_hwerr()

    def _broadcast(self, inst: Instruction, servos: list[SimServo]) -> list[tuple[float, bytes]]:
        p, i = inst.params, inst.instruction
        by_id = {s.id: s for s in servos}
        if i == SYNC_WRITE and len(p) >= 4:
            addr, length = struct.unpack("<HH", p[:4])
            for k in range(4, len(p) - length + 1, length + 1):
                s = by_id.get(p[k])
                if s is not None:
                    s.write(addr, p[k + 1: k + 1 + length])
            self._apply_hwerr()
            return []
        if i == BULK_WRITE:
            k = 0
            while k + 5 <= len(p):
                sid, addr, length = p[k], p[k + 1] | p[k + 2] << 8, p[k + 3] | p[k + 4] << 8
                s = by_id.get(sid)
                if s is not None:
                    s.write(addr, p[k + 5: k + 5 + length])
                k += 5 + length
            self._apply_hwerr()
            return []
        if i == SYNC_READ and len(p) >= 5:
            addr, length = struct.unpack("<HH", p[:4])
            out = []
            for sid in p[4:]:
                s = by_id.get(sid)
                if s is not None:
                    error, data = s.read(addr, length)
                    out.append((s.return_delay_s, self._status(s, error, data)))
            return out
        if i == BULK_READ:
            out = []
            for k in range(0, len(p) - 4, 5):
                sid, addr, length = p[k], p[k + 1] | p[k + 2] << 8, p[k + 3] | p[k + 4] << 8
                s = by_id.get(sid)
                if s is not None:
                    error, data = s.read(addr, length)
                    out.append((s.return_delay_s, self._status(s, error, data)))
            return out
        if i == ACTION:
            self._action(servos)
            return []
        if i == REBOOT:
            for s in servos:
                s.reboot()
            return []
        if i == WRITE and len(p) >= 3:
            for s in servos:
                s.write(p[0] | p[1] << 8, p[2:])
            self._apply_hwerr()
            return []
        return []   # broadcast instructions never get a status (nobody may answer)
