"""One simulated X-series servo: its control table memory and its motion.

Motion follows the e-manual's velocity-based profile: from the position at the moment a goal is
written, accelerate at Profile Acceleration (108) up to Profile Velocity (112), cruise, decelerate
(trapezoid; a triangle when the move is too short). Profile velocity 0 means "as fast as the
motor goes" (the model's no-load speed), acceleration 0 a step in velocity (we use 50x the
no-load speed per second). Present values are computed from the profile at read time.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from drivers.dynamixel.control_table import (
    ACC_UNIT_RAD_S2,
    CENTER_TICK,
    RPM_UNIT_RAD_S,
    TICK_RAD,
    ControlTable,
    Register,
)

__all__ = ["ACCESS_ERROR", "DATA_LIMIT_ERROR", "DATA_RANGE_ERROR", "SimServo"]

ACCESS_ERROR, DATA_LIMIT_ERROR, DATA_RANGE_ERROR = 7, 6, 4
MEMORY_SIZE = 662            # the X series table ends at indirect data 661
FIRMWARE = 52
_SHUTDOWN_MASK = 0x3D        # the hardware error bits that exist


class SimServo:
    """Servo ``sid`` of model ``table``; ``clock()`` gives the (possibly scaled) time in s."""

    def __init__(self, sid: int, table: ControlTable, clock: Callable[[], float]) -> None:
        self.table = table
        self.clock = clock
        self.mem = bytearray(MEMORY_SIZE)
        self.booted_at = clock()
        self.moves = 0
        self._reset_memory(sid, keep_eeprom=False)
        self._start_profile(self._raw("goal_position"), self.clock())

    # -- memory ----------------------------------------------------------------------------
    def _reset_memory(self, sid: int, keep_eeprom: bool) -> None:
        for r in self.table.registers:
            if keep_eeprom and r.eeprom:
                continue
            if r.default is not None:
                self._put(r, r.default)
        self._put(self.table["model_number"], self.table.model_number)
        self._put(self.table["firmware_version"], FIRMWARE)
        self._put(self.table["id"], sid)
        position = getattr(self, "_p_end", float(CENTER_TICK))
        self._put(self.table["goal_position"], round(position))
        self._put(self.table["present_position"], round(position))

    def _put(self, reg: Register, raw: int) -> None:
        self.mem[reg.address: reg.address + reg.size] = reg.encode(raw)

    def _raw(self, name: str) -> int:
        r = self.table[name]
        return r.decode(self.mem[r.address: r.address + r.size])

    @property
    def id(self) -> int:
        return self.mem[7]

    @property
    def torque(self) -> bool:
        return bool(self.mem[64])

    @property
    def return_delay_s(self) -> float:
        return self.mem[9] * 2e-6

    @property
    def status_return_level(self) -> int:
        return self.mem[68]

    @property
    def hardware_error(self) -> int:
        return self.mem[70]

    # -- profile ---------------------------------------------------------------------------
    def _limits(self) -> tuple[float, float]:
        """Profile velocity (ticks/s) and acceleration (ticks/s^2) in effect."""
        vmax = self.table.no_load_speed_rad_s / TICK_RAD
        v = self._raw("profile_velocity") * RPM_UNIT_RAD_S / TICK_RAD
        a = self._raw("profile_acceleration") * ACC_UNIT_RAD_S2 / TICK_RAD
        v = min(v, vmax) if v > 0 else vmax
        a = a if a > 0 else 50.0 * vmax
        return v, a

    def _start_profile(self, goal: float, now: float) -> None:
        p0 = self._state(now)[0] if hasattr(self, "_t0") else float(goal)
        v, a = self._limits()
        d = abs(goal - p0)
        if d < v * v / a:                       # triangle: never reaches v
            ta = math.sqrt(d / a)
            v = a * ta
            tc = 0.0
        else:
            ta = v / a
            tc = (d - v * ta) / v
        self._t0, self._p0, self._p_end = now, p0, float(goal)
        self._dir = 1.0 if goal >= p0 else -1.0
        self._v, self._a, self._ta, self._tc = v, a, ta, tc
        self._p_end = float(goal)

    def _stop(self, now: float) -> None:
        """Torque off / shutdown: the servo stays where it is."""
        p = self._state(now)[0]
        self._t0, self._p0, self._p_end, self._ta, self._tc, self._v = now, p, p, 0.0, 0.0, 0.0

    def _state(self, now: float) -> tuple[float, float, float, bool]:
        """(position ticks, velocity ticks/s, acceleration ticks/s^2, profile ongoing)."""
        t = max(0.0, now - self._t0)
        ta, tc, v, a, s = self._ta, self._tc, self._v, self._a, self._dir
        if t < ta:
            return self._p0 + s * 0.5 * a * t * t, s * a * t, s * a, True
        if t < ta + tc:
            return self._p0 + s * (0.5 * a * ta * ta + v * (t - ta)), s * v, 0.0, True
        if t < 2 * ta + tc:
            td = 2 * ta + tc - t
            return self._p_end - s * 0.5 * a * td * td, s * a * td, -s * a, True
        return self._p_end, 0.0, 0.0, False

    def duration_s(self) -> float:
        """Duration of the current profile (simulated seconds)."""
        return 2 * self._ta + self._tc

    def present_position_rad(self) -> float:
        """Present position as servo_rad = (ticks - 2048) * 2 pi / 4096, at the current time."""
        return (self._state(self.clock())[0] - CENTER_TICK) * TICK_RAD

    def update(self, now: float | None = None) -> None:
        """Refresh the present-value registers from the motion at ``now``."""
        now = self.clock() if now is None else now
        p, v, a, ongoing = self._state(now)
        t = self.table
        self._put(t["present_position"], round(p))
        self._put(t["position_trajectory"], round(p))
        self._put(t["present_velocity"], round(v * TICK_RAD / RPM_UNIT_RAD_S))
        self._put(t["velocity_trajectory"], round(v * TICK_RAD / RPM_UNIT_RAD_S))
        threshold = self._raw("moving_threshold") * RPM_UNIT_RAD_S / TICK_RAD
        moving = ongoing or abs(v) > threshold
        self.mem[122] = int(moving)
        in_position = abs(self._p_end - p) < 1.0 and not ongoing
        self.mem[123] = (int(in_position) | (int(ongoing) << 1)
                         | ((3 if self._tc > 0 else 2) << 4 if ongoing else 0))
        # effort: friction while moving plus inertia while accelerating (fraction of max)
        effort = 0.0
        if self.torque:
            vmax = self.table.no_load_speed_rad_s / TICK_RAD
            effort = 0.02 + 0.25 * abs(v) / vmax + 0.1 * min(1.0, abs(a) / (20 * vmax))
            effort = math.copysign(effort, a if a else (v if v else 1.0))
        if "present_load" in t:
            self._put(t["present_load"], round(effort * 1000))
        else:
            self._put(t["present_current"], round(effort * 1.5 / 2.69e-3))
        self._put(t["present_pwm"], round(effort * 885))
        volts = self.table.nominal_voltage_v - 0.3 * abs(effort)
        self._put(t["present_input_voltage"], round(volts * 10))
        on_s = max(0.0, now - self.booted_at)
        self._put(t["present_temperature"], round(29 + 6 * (1 - math.exp(-on_s / 900))))
        self._put(t["realtime_tick"], int(now * 1000) % 32768)

    # -- access ----------------------------------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error, data) of a Read instruction."""
        if address + length > MEMORY_SIZE or length == 0:
            return ACCESS_ERROR, b""
        if address < 148 and address + length > 120:     # present values: from the motion
            self.update()
        return 0, bytes(self.mem[address: address + length])

    def check_write(self, address: int, data: bytes) -> int:
        """The error a Write of ``data`` at ``address`` would get (0 = accepted)."""
        end = address + len(data)
        if end > MEMORY_SIZE or not data:
            return ACCESS_ERROR
        new = bytearray(self.mem)
        new[address:end] = data
        for r in self.table.registers:
            if r.address + r.size <= address or r.address >= end:
                continue
            if r.access != "RW":
                return ACCESS_ERROR
            if r.eeprom and self.torque:
                return ACCESS_ERROR
            value = r.decode(new[r.address: r.address + r.size])
            if r.name == "goal_position":
                lo, hi = (self.table["min_position_limit"].decode(new[52:56]),
                          self.table["max_position_limit"].decode(new[48:52]))
                if not lo <= value <= hi:
                    return DATA_LIMIT_ERROR
            elif (r.name == "profile_velocity"
                  and value > self.table["velocity_limit"].decode(new[44:48])):
                return DATA_LIMIT_ERROR
            if r.lo is not None and not r.lo <= value <= r.hi:
                return DATA_RANGE_ERROR
        return 0

    def write(self, address: int, data: bytes) -> int:
        """Apply a Write; returns the status error (nothing is changed on error)."""
        error = self.check_write(address, data)
        if error:
            return error
        now = self.clock()
        was_torque = self.torque
        end = address + len(data)
        self.mem[address:end] = data
        if self.hardware_error & self.mem[63]:
            self.mem[64] = 0  # torque cannot come back before a reboot
        if address <= 64 < end:
            if self.torque and not was_torque:
                # torque on: hold the present position, goal := present (e-manual behaviour)
                p = round(self._state(now)[0])
                self._put(self.table["goal_position"], p)
                self._start_profile(p, now)
            elif was_torque and not self.torque:
                self._stop(now)
        if address < 120 and end > 116 and self.torque:
            self.moves += 1
            self._start_profile(self._raw("goal_position"), now)
        return 0

    def set_hardware_error(self, bits: int) -> None:
        """Raise hardware error ``bits``; shutdown bits switch torque off (register 63)."""
        self.mem[70] |= bits & _SHUTDOWN_MASK
        if self.mem[70] & self.mem[63] and self.torque:
            self.mem[64] = 0
            self._stop(self.clock())

    def reboot(self) -> None:
        """Reboot: RAM back to defaults (torque off, hardware error cleared), EEPROM kept."""
        now = self.clock()
        self._stop(now)
        self._reset_memory(self.id, keep_eeprom=True)
        self._start_profile(self._p_end, now)
        self.booted_at = now

    def factory_reset(self, option: int) -> None:
        sid, baud = self.id, self.mem[8]
        self._stop(self.clock())
        self._reset_memory(1 if option == 0xFF else sid, keep_eeprom=False)
        if option == 0x02:
            self.mem[8] = baud
