"""Configuration of a pan-tilt head: two joints on one Dynamixel bus (plain data)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class JointConfig:
    """One joint. Angle convention (design section 3): tick 2048 is 0 rad, ticks increase with
    the angle (4096 per turn), then ``joint_rad = direction * servo_rad + offset``.

    ``min_deg``/``max_deg`` are joint limits in the joint's own angle (after offset and
    direction); None means "use the servo's position-limit registers".
    """

    offset_deg: float = 0.0
    direction: int = 1
    min_deg: float | None = None
    max_deg: float | None = None


@dataclass(frozen=True)
class HeadConfig:
    """A pan-tilt head: ``bus`` is the URL of the port its servos hang on."""

    name: str
    bus: str
    pan_id: int
    tilt_id: int
    pan: JointConfig = field(default_factory=JointConfig)
    tilt: JointConfig = field(default_factory=JointConfig)
    profile_velocity_deg_s: float = 90.0
    profile_acceleration_deg_s2: float = 360.0
    arrival_tolerance_deg: float = 0.5
    move_timeout_s: float = 10.0
    torque_off_on_abort: bool = True
