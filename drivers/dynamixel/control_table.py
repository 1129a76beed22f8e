"""Control tables of the supported X-series servos, as data (ROBOTIS e-manual, Protocol 2.0).

A :class:`Register` knows its address, size, access, area (EEPROM registers are writable only
with torque off), signedness and the factor from raw units to SI (``si = raw * scale``).
Position registers additionally carry ``offset`` so that tick 2048 reads as 0 rad
(design section 3: ``servo_rad = (ticks - 2048) * 2 pi / 4096``).

Models: XL430-W250 (1060), XM430-W350 (1020), XM540-W270 (1120).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MODELS", "ControlTable", "Register", "model_by_name", "table_for"]

TICK_RAD = 2.0 * math.pi / 4096.0           # one position pulse (0.088 deg)
RPM_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0  # velocity unit 0.229 rev/min
ACC_UNIT_RAD_S2 = 214.577 * 2.0 * math.pi / 3600.0  # acceleration unit 214.577 rev/min^2
CENTER_TICK = 2048


@dataclass(frozen=True)
class Register:
    """One control-table entry. ``unit`` names the SI unit of ``raw * scale + offset``."""

    name: str
    address: int
    size: int
    access: str = "RW"          # "R" or "RW"
    eeprom: bool = False
    signed: bool = False
    scale: float = 1.0
    offset: float = 0.0
    unit: str = ""
    default: int | None = None
    lo: int | None = None       # writable raw range (e-manual "Range")
    hi: int | None = None

    def to_si(self, raw: int) -> float | int:
        if self.scale == 1.0 and self.offset == 0.0:
            return raw
        return raw * self.scale + self.offset

    def from_si(self, value: float) -> int:
        if self.scale == 1.0 and self.offset == 0.0:
            return round(value)
        return round((value - self.offset) / self.scale)

    def decode(self, data: bytes | bytearray | list[int]) -> int:
        """Little-endian raw value from ``size`` bytes, sign-extended when ``signed``."""
        return int.from_bytes(bytes(data[: self.size]), "little", signed=self.signed)

    def encode(self, raw: int) -> bytes:
        """``size`` little-endian bytes; negative values are two's complement."""
        if self.signed:
            return int(raw).to_bytes(self.size, "little", signed=True)
        return (int(raw) & ((1 << (8 * self.size)) - 1)).to_bytes(self.size, "little")


@dataclass(frozen=True)
class ControlTable:
    """The registers of one model, by name and by address."""

    model_number: int
    model_name: str
    registers: tuple[Register, ...]
    no_load_speed_rad_s: float      # at the recommended voltage (e-manual specifications)
    nominal_voltage_v: float

    def __post_init__(self) -> None:
        # lookups happen several times per control cycle: index once
        object.__setattr__(self, "_by_name", {r.name: r for r in self.registers})
        object.__setattr__(self, "_by_address", {r.address: r for r in self.registers})

    def __getitem__(self, name: str) -> Register:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"{self.model_name} has no register {name!r}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def at(self, address: int) -> Register | None:
        return self._by_address.get(address)

    def names(self) -> list[str]:
        return [r.name for r in self.registers]


def _pos(name: str, address: int, access: str = "RW", eeprom: bool = False,
         default: int | None = None, lo: int | None = 0, hi: int | None = 4095) -> Register:
    return Register(name, address, 4, access, eeprom, True, TICK_RAD, -CENTER_TICK * TICK_RAD,
                    "rad", default, lo, hi)


def _common(*, temp_limit: int, vmax: int, vmin: int, vel_limit: int, current: bool,
            gains: tuple[int, int, int, int, int]) -> list[Register]:
    vi, vp, pd, pi, pp = gains
    regs = [
        Register("model_number", 0, 2, "R", True),
        Register("model_information", 2, 4, "R", True),
        Register("firmware_version", 6, 1, "R", True),
        Register("id", 7, 1, "RW", True, default=1, lo=0, hi=252),
        Register("baud_rate", 8, 1, "RW", True, default=1, lo=0, hi=7),
        Register("return_delay_time", 9, 1, "RW", True, scale=2e-6, unit="s", default=250,
                 lo=0, hi=254),
        Register("drive_mode", 10, 1, "RW", True, default=0, lo=0, hi=5),
        Register("operating_mode", 11, 1, "RW", True, default=3, lo=0, hi=16),
        Register("secondary_id", 12, 1, "RW", True, default=255, lo=0, hi=255),
        Register("protocol_type", 13, 1, "RW", True, default=2, lo=1, hi=2),
        Register("homing_offset", 20, 4, "RW", True, True, TICK_RAD, unit="rad", default=0,
                 lo=-1044479, hi=1044479),
        Register("moving_threshold", 24, 4, "RW", True, scale=RPM_UNIT_RAD_S, unit="rad/s",
                 default=10, lo=0, hi=1023),
        Register("temperature_limit", 31, 1, "RW", True, unit="degC", default=temp_limit,
                 lo=0, hi=100),
        Register("max_voltage_limit", 32, 2, "RW", True, scale=0.1, unit="V", default=vmax,
                 lo=vmin if current else 60, hi=vmax),
        Register("min_voltage_limit", 34, 2, "RW", True, scale=0.1, unit="V", default=vmin,
                 lo=vmin if current else 60, hi=vmax),
        Register("pwm_limit", 36, 2, "RW", True, scale=0.113e-2, unit="1", default=885,
                 lo=0, hi=885),
    ]
    if current:
        regs.append(Register("current_limit", 38, 2, "RW", True, scale=2.69e-3, unit="A",
                             default=1193, lo=0, hi=1193))
    regs += [
        Register("velocity_limit", 44, 4, "RW", True, scale=RPM_UNIT_RAD_S, unit="rad/s",
                 default=vel_limit, lo=0, hi=1023),
        _pos("max_position_limit", 48, "RW", True, default=4095),
        _pos("min_position_limit", 52, "RW", True, default=0),
        Register("startup_configuration", 60, 1, "RW", True, default=0, lo=0, hi=3),
        Register("shutdown", 63, 1, "RW", True, default=52, lo=0, hi=255),
        Register("torque_enable", 64, 1, default=0, lo=0, hi=1),
        Register("led", 65, 1, default=0, lo=0, hi=1),
        Register("status_return_level", 68, 1, default=2, lo=0, hi=2),
        Register("registered_instruction", 69, 1, "R", default=0),
        Register("hardware_error_status", 70, 1, "R", default=0),
        Register("velocity_i_gain", 76, 2, default=vi, lo=0, hi=16383),
        Register("velocity_p_gain", 78, 2, default=vp, lo=0, hi=16383),
        Register("position_d_gain", 80, 2, default=pd, lo=0, hi=16383),
        Register("position_i_gain", 82, 2, default=pi, lo=0, hi=16383),
        Register("position_p_gain", 84, 2, default=pp, lo=0, hi=16383),
        Register("feedforward_2nd_gain", 88, 2, default=0, lo=0, hi=16383),
        Register("feedforward_1st_gain", 90, 2, default=0, lo=0, hi=16383),
        Register("bus_watchdog", 98, 1, default=0, lo=0, hi=127),
        Register("goal_pwm", 100, 2, "RW", False, True, 0.113e-2, unit="1", lo=-885, hi=885),
    ]
    if current:
        regs.append(Register("goal_current", 102, 2, "RW", False, True, 2.69e-3, unit="A",
                             lo=-1193, hi=1193))
    regs += [
        Register("goal_velocity", 104, 4, "RW", False, True, RPM_UNIT_RAD_S, unit="rad/s",
                 lo=-vel_limit, hi=vel_limit),
        Register("profile_acceleration", 108, 4, scale=ACC_UNIT_RAD_S2, unit="rad/s^2",
                 default=0, lo=0, hi=32767),
        Register("profile_velocity", 112, 4, scale=RPM_UNIT_RAD_S, unit="rad/s", default=0,
                 lo=0, hi=32767),
        _pos("goal_position", 116),
        Register("realtime_tick", 120, 2, "R", scale=1e-3, unit="s"),
        Register("moving", 122, 1, "R", default=0),
        Register("moving_status", 123, 1, "R", default=0),
        Register("present_pwm", 124, 2, "R", False, True, 0.113e-2, unit="1"),
        (Register("present_current", 126, 2, "R", False, True, 2.69e-3, unit="A") if current
         else Register("present_load", 126, 2, "R", False, True, 0.1e-2, unit="1")),
        Register("present_velocity", 128, 4, "R", False, True, RPM_UNIT_RAD_S, unit="rad/s"),
        _pos("present_position", 132, "R", lo=None, hi=None),
        Register("velocity_trajectory", 136, 4, "R", False, True, RPM_UNIT_RAD_S,
                 unit="rad/s"),
        _pos("position_trajectory", 140, "R", lo=None, hi=None),
        Register("present_input_voltage", 144, 2, "R", scale=0.1, unit="V"),
        Register("present_temperature", 146, 1, "R", unit="degC"),
        Register("backup_ready", 147, 1, "R"),
    ]
    return regs


def _xm(number: int, name: str, vel_limit: int, current_limit: int, speed_rpm: float,
        gains: tuple[int, int, int, int, int]) -> ControlTable:
    regs = _common(temp_limit=80, vmax=160, vmin=95, vel_limit=vel_limit, current=True,
                   gains=gains)
    regs = [Register(r.name, r.address, r.size, r.access, r.eeprom, r.signed, r.scale,
                     r.offset, r.unit, current_limit, 0, current_limit)
            if r.name == "current_limit" else r for r in regs]
    return ControlTable(number, name, tuple(regs), speed_rpm * 2 * math.pi / 60, 12.0)


XL430_W250 = ControlTable(
    1060, "XL430-W250",
    tuple(_common(temp_limit=72, vmax=140, vmin=60, vel_limit=265, current=False,
                  gains=(1000, 100, 4000, 0, 640))),
    57.0 * 2 * math.pi / 60, 11.1)
XM430_W350 = _xm(1020, "XM430-W350", 200, 1193, 46.0, (1920, 100, 0, 0, 800))
XM540_W270 = _xm(1120, "XM540-W270", 128, 2047, 30.0, (1920, 100, 0, 0, 800))

MODELS: dict[int, ControlTable] = {t.model_number: t for t in (XL430_W250, XM430_W350,
                                                             XM540_W270)}

# Short names accepted on the command line and in URLs (``model=xl430``).
_ALIASES = {"xl430": 1060, "xl430-w250": 1060, "xm430": 1020, "xm430-w350": 1020,
            "xm540": 1120, "xm540-w270": 1120}


def table_for(model_number: int) -> ControlTable | None:
    """The control table of ``model_number``, or None for a model we do not know."""
    return MODELS.get(model_number)


def model_by_name(name: str) -> ControlTable:
    """``xl430`` / ``XM430-W350`` / ``1020`` -> table; KeyError naming the known ones."""
    key = name.strip().lower()
    if key.isdigit() and int(key) in MODELS:
        return MODELS[int(key)]
    if key in _ALIASES:
        return MODELS[_ALIASES[key]]
    raise KeyError(f"unknown servo model {name!r}; known: {', '.join(sorted(_ALIASES))}")


# Every X-series table shares the registers the driver uses per cycle.
STANDARD = XL430_W250
