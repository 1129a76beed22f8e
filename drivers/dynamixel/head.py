"""A pan-tilt head: two X-series servos (pan, tilt) on one bus, angles in the joint convention.

Convention (design section 3, drivers/head_config.py): ``servo_rad = (ticks - 2048) * 2 pi /
4096`` and ``joint_rad = direction * servo_rad + offset``. Limits are the configured joint limits
intersected with the servos' own position-limit registers; a target outside them is refused
with :class:`LimitError` before anything is written (never clamped).

:func:`move_heads` moves many heads in one control cycle per bus: one Sync Write of every goal,
then Sync Reads of moving flag + present position until every servo has arrived (moving flag
clear and within the arrival tolerance) or the timeout. On any exception (a fault, Ctrl-C) the
heads configured with ``torque_off_on_abort`` get their torque switched off.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from drivers.dynamixel.bus import DxlBus
from drivers.dynamixel.control_table import CENTER_TICK, TICK_RAD
from drivers.errors import DeviceError, DeviceTimeout, LimitError
from drivers.head_config import HeadConfig, JointConfig

__all__ = ["PanTiltHead", "control_cycle", "move_heads", "open_heads", "servo_rad_to_ticks",
           "ticks_to_servo_rad"]

log = logging.getLogger(__name__)

_POLL_S = 0.002        # pause between arrival polls (lets other processes run)
_RESEND_POLLS = 25     # stopped short of the goal this many polls: the goal packet was lost
_POSITION_MODES = (3, 4, 5)   # position, extended position, current-based position


def ticks_to_servo_rad(ticks: float) -> float:
    return (ticks - CENTER_TICK) * TICK_RAD


def servo_rad_to_ticks(servo_rad: float) -> int:
    return round(servo_rad / TICK_RAD + CENTER_TICK)


@dataclass(frozen=True)
class _Goal:
    head: PanTiltHead
    pan_ticks: int
    tilt_ticks: int


class PanTiltHead:
    """Head ``config`` on ``bus`` (``config.pan_id``/``tilt_id`` are the servo ids)."""

    def __init__(self, bus: DxlBus, config: HeadConfig) -> None:
        self.bus = bus
        self.config = config
        self._servo_limits: dict[int, tuple[int, int]] = {}
        self._prepared = False

    # -- angles ----------------------------------------------------------------------------
    @property
    def ids(self) -> tuple[int, int]:
        return self.config.pan_id, self.config.tilt_id

    @staticmethod
    def joint_from_servo(joint: JointConfig, servo_rad: float) -> float:
        return joint.direction * servo_rad + math.radians(joint.offset_deg)

    @staticmethod
    def servo_from_joint(joint: JointConfig, joint_rad: float) -> float:
        return joint.direction * (joint_rad - math.radians(joint.offset_deg))

    def _joints(self) -> tuple[tuple[str, int, JointConfig], ...]:
        c = self.config
        return (("pan", c.pan_id, c.pan), ("tilt", c.tilt_id, c.tilt))

    def servo_limits_ticks(self, sid: int) -> tuple[int, int]:
        """The servo's Min/Max Position Limit registers (read once)."""
        if sid not in self._servo_limits:
            self._servo_limits[sid] = (self.bus.read_raw(sid, "min_position_limit"),
                                       self.bus.read_raw(sid, "max_position_limit"))
        return self._servo_limits[sid]

    def limits_rad(self) -> dict[str, tuple[float, float]]:
        """Joint limits (rad, joint convention): config limits within the servo's limits."""
        out = {}
        for name, sid, joint in self._joints():
            lo_t, hi_t = self.servo_limits_ticks(sid)
            a = self.joint_from_servo(joint, ticks_to_servo_rad(lo_t))
            b = self.joint_from_servo(joint, ticks_to_servo_rad(hi_t))
            lo, hi = min(a, b), max(a, b)
            if joint.min_deg is not None:
                lo = max(lo, math.radians(joint.min_deg))
            if joint.max_deg is not None:
                hi = min(hi, math.radians(joint.max_deg))
            out[name] = (lo, hi)
        return out

    def goal_ticks(self, pan_rad: float, tilt_rad: float) -> tuple[int, int]:
        """Goal Position ticks for joint angles; :class:`LimitError` outside the limits."""
        limits = self.limits_rad()
        ticks = []
        for (name, sid, joint), target in zip(self._joints(), (pan_rad, tilt_rad)):
            lo, hi = limits[name]
            if not math.isfinite(target) or not lo - 1e-9 <= target <= hi + 1e-9:
                raise LimitError(
                    f"{name} {math.degrees(target):.2f} deg outside the limits "
                    f"{math.degrees(lo):.2f}..{math.degrees(hi):.2f} deg (servo {sid}); "
                    "nothing was written", device=f"head {self.config.name}")
            t = servo_rad_to_ticks(self.servo_from_joint(joint, target))
            lo_t, hi_t = self.servo_limits_ticks(sid)
            ticks.append(min(max(t, lo_t), hi_t))  # only rounding can cross a tick limit
        return ticks[0], ticks[1]

    def _angles_from_ticks(self, pan_ticks: float, tilt_ticks: float) -> tuple[float, float]:
        c = self.config
        return (self.joint_from_servo(c.pan, ticks_to_servo_rad(pan_ticks)),
                self.joint_from_servo(c.tilt, ticks_to_servo_rad(tilt_ticks)))

    def angles(self) -> tuple[float, float]:
        """Measured (pan_rad, tilt_rad) from one Sync Read of both present positions."""
        raw = self.bus.sync_read_raw(list(self.ids), ["present_position"])
        return self._angles_from_ticks(raw[self.config.pan_id]["present_position"],
                                       raw[self.config.tilt_id]["present_position"])

    # -- commands --------------------------------------------------------------------------
    def torque(self, on: bool) -> None:
        """Torque on (after setting the profile) or off, both servos."""
        if on:
            self.prepare()
        else:
            for sid in self.ids:
                self.bus.write_raw(sid, "torque_enable", 0, check_alert=False)
            self._prepared = False

    def prepare(self) -> None:
        """Profile velocity/acceleration from the config (RAM registers), then torque on."""
        if self._prepared:
            return
        c = self.config
        for sid in self.ids:
            mode = self.bus.read_raw(sid, "operating_mode")
            if mode not in _POSITION_MODES:
                raise DeviceError(
                    f"operating mode {mode}, a head needs position control (3; or 4, 5); set "
                    "register 11 with torque off", device=f"servo {sid}",
                    register="operating_mode")
        for sid in self.ids:
            self.bus.write(sid, "profile_velocity", math.radians(c.profile_velocity_deg_s))
            self.bus.write(sid, "profile_acceleration",
                           math.radians(c.profile_acceleration_deg_s2))
            self.bus.write_raw(sid, "torque_enable", 1)
        self._prepared = True

    def move_to(self, pan_rad: float, tilt_rad: float) -> tuple[float, float]:
        """Move to joint angles, wait for arrival, return the measured (pan_rad, tilt_rad)."""
        return move_heads([(self, pan_rad, tilt_rad)])[0]

    def status(self) -> dict[str, object]:
        """Angles, moving flags, temperatures, voltages, hardware errors of both servos."""
        out: dict[str, object] = {"head": self.config.name}
        names = ["torque_enable", "hardware_error_status"]
        flags = self.bus.sync_read_raw(list(self.ids), names, check_alert=False)
        live = self.bus.sync_read(list(self.ids), ["moving", "present_velocity",
                                                   "present_position"], check_alert=False)
        extra = self.bus.sync_read(list(self.ids), ["present_input_voltage",
                                                    "present_temperature"], check_alert=False)
        from drivers.dynamixel.hardware_error import decode_hardware_error
        for name, sid, joint in self._joints():
            ticks = round(live[sid]["present_position"] / TICK_RAD + CENTER_TICK)
            out[name] = {
                "id": sid, "deg": math.degrees(self.joint_from_servo(
                    joint, ticks_to_servo_rad(ticks))), "ticks": ticks,
                "moving": bool(live[sid]["moving"]),
                "velocity_deg_s": math.degrees(live[sid]["present_velocity"]),
                "torque": bool(flags[sid]["torque_enable"]),
                "voltage_v": round(extra[sid]["present_input_voltage"], 2),
                "temperature_c": extra[sid]["present_temperature"],
                "hardware_error": list(decode_hardware_error(
                    flags[sid]["hardware_error_status"])),
            }
        return out


def open_heads(configs: Iterable[HeadConfig]) -> dict[str, PanTiltHead]:
    """Heads by name, opening each distinct bus URL once (heads sharing an adapter share one
    :class:`DxlBus`, so :func:`move_heads` moves them in one cycle). Close with
    ``for b in {h.bus for h in heads.values()}: b.close()``."""
    from drivers.registry import open_device

    buses: dict[str, DxlBus] = {}
    heads = {}
    try:
        for c in configs:
            if c.bus not in buses:
                buses[c.bus] = open_device("buses", c.bus)
            heads[c.name] = PanTiltHead(buses[c.bus], c)
    except BaseException:
        for b in buses.values():
            b.close()
        raise
    return heads


def move_heads(moves: Sequence[tuple[PanTiltHead, float, float]], *,
               timeout_s: float | None = None) -> list[tuple[float, float]]:
    """Move every head at once; returns each head's measured (pan_rad, tilt_rad) on arrival.

    All targets are checked first: one out of its limits refuses the whole move (nothing
    written). Per bus, one Sync Write carries every goal and each poll is one Sync Read.
    """
    try:
        goals = [_Goal(h, *h.goal_ticks(p, t)) for h, p, t in moves]
    except LimitError:
        raise                                   # refused: nothing written, nothing to undo
    except BaseException:
        _abort([h for h, _, _ in moves])        # could not even read the limits
        raise
    by_bus: dict[int, list[_Goal]] = {}
    for g in goals:
        by_bus.setdefault(id(g.head.bus), []).append(g)
    timeout = timeout_s if timeout_s is not None else max(
        (g.head.config.move_timeout_s for g in goals), default=10.0)
    try:
        for g in goals:
            g.head.prepare()
        for group in by_bus.values():
            _send_goals(group)
        measured = _wait(by_bus, timeout)
    except BaseException:
        _abort([g.head for g in goals])
        raise
    return [measured[id(g)] for g in goals]


def _abort(heads: Sequence[PanTiltHead]) -> None:
    """Torque off (best effort) on every head configured for it."""
    for h in heads:
        if h.config.torque_off_on_abort:
            for p in h.bus.torque_off_all(h.ids):
                log.warning("torque off on abort failed: %s", p)
            h._prepared = False


def control_cycle(moves: Sequence[tuple[PanTiltHead, float, float]]) -> list[tuple[float, float]]:
    """One control cycle without waiting: one Sync Write of every goal, one Sync Read of every
    present position (alert bits checked); returns the measured angles (for tracking loops).

    Heads must share one bus and be prepared (:meth:`PanTiltHead.prepare`). This is the
    protocol minimum per cycle: 2 packets out, one status packet per servo back.
    """
    goals = [_Goal(h, *h.goal_ticks(p, t)) for h, p, t in moves]   # may raise LimitError
    if len({id(g.head.bus) for g in goals}) > 1:
        raise ValueError("control_cycle: every head must be on the same bus")
    bus = goals[0].head.bus
    _send_goals(goals)
    ids = [sid for g in goals for sid in g.head.ids]
    raw = bus.sync_read_raw(ids, ["present_position"])
    return [g.head._angles_from_ticks(raw[g.head.config.pan_id]["present_position"],
                                      raw[g.head.config.tilt_id]["present_position"])
            for g in goals]


def _send_goals(group: list[_Goal]) -> None:
    values = {}
    for g in group:
        values[g.head.config.pan_id] = g.pan_ticks
        values[g.head.config.tilt_id] = g.tilt_ticks
    group[0].head.bus.sync_write("goal_position", values, raw=True)


def _wait(by_bus: dict[int, list[_Goal]], timeout_s: float) -> dict[int, tuple[float, float]]:
    deadline = time.monotonic() + timeout_s
    done: dict[int, tuple[float, float]] = {}
    stalled = {k: 0 for k in by_bus}
    resent = {k: 0 for k in by_bus}
    last: dict[int, dict[int, dict[str, int]]] = {}
    while True:
        for key, group in by_bus.items():
            pending = [g for g in group if id(g) not in done]
            if not pending:
                continue
            bus = pending[0].head.bus
            ids = [sid for g in pending for sid in g.head.ids]
            raw = bus.sync_read_raw(ids, ["moving", "present_position"])
            last[key] = raw
            stopped_short: list[_Goal] = []
            for g in pending:
                c = g.head.config
                tol = max(1.0, math.radians(c.arrival_tolerance_deg) / TICK_RAD)
                pan, tilt = raw[c.pan_id], raw[c.tilt_id]
                near = (abs(pan["present_position"] - g.pan_ticks) <= tol
                        and abs(tilt["present_position"] - g.tilt_ticks) <= tol)
                still = not pan["moving"] and not tilt["moving"]
                if near and still:
                    done[id(g)] = g.head._angles_from_ticks(pan["present_position"],
                                                           tilt["present_position"])
                elif still:
                    stopped_short.append(g)
            stalled[key] = stalled[key] + 1 if stopped_short else 0
            if stalled[key] >= _RESEND_POLLS and resent[key] < 3:
                # standing still away from the goal: a fault the status packets did not flag
                # (some firmwares set register 70 without the alert bit) or a lost sync write
                for g in stopped_short:
                    for sid in g.head.ids:
                        bus.raise_hardware_error(sid)
                _send_goals([g for g in group if id(g) not in done])
                stalled[key], resent[key] = 0, resent[key] + 1
        if len(done) == sum(len(g) for g in by_bus.values()):
            return done
        if time.monotonic() > deadline:
            _timeout(by_bus, done, last, timeout_s)
        time.sleep(_POLL_S)


def _timeout(by_bus, done, last, timeout_s) -> None:
    for key, group in by_bus.items():
        for g in group:
            if id(g) in done:
                continue
            for sid in g.head.ids:
                g.head.bus.raise_hardware_error(sid)   # a fault explains it better
            raw = last.get(key, {})
            now = [raw.get(sid, {}).get("present_position") for sid in g.head.ids]
            raise DeviceTimeout(
                f"not at the goal after {timeout_s:g} s (ticks now {now}, goal "
                f"[{g.pan_ticks}, {g.tilt_ticks}])", device=f"head {g.head.config.name}")
