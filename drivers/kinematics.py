"""The kinematics of a pan-tilt head: where its camera is for given joint angles (pure math).

Frames (design section 3: ``T_a_b`` maps frame-b coordinates to frame a):

- ``world``: z up, floor at z = 0.
- ``base``: the head's fixed mount (``T_world_base``).
- ``pan`` link: the base rotated by ``pan_rad`` about the pan axis (a line in the base frame);
  at pan = 0 it coincides with the base.
- ``tilt`` link: the pan link rotated by ``tilt_rad`` about the tilt axis (a line in the pan-link
  frame, so the pan carries it); at tilt = 0 it coincides with the pan link.
- ``cam``: OpenCV camera frame (x right, y down, z forward), fixed on the tilt link
  (``T_tilt_cam``).

So ``T_world_cam = T_world_base @ Rot(pan axis, pan) @ Rot(tilt axis, tilt) @ T_tilt_cam``,
where ``Rot(axis through p along u, a)`` is ``[[R, p - R p], [0, 1]]``, R the right-handed
rotation by ``a`` about ``u``. Real heads are not ideal: the axes need not meet, need not be
perpendicular, and the camera sits off both; every one of these is a field here.

The joint angles are the head's, after the servo mapping of ``drivers.head_config``
(``joint_rad = direction * servo_rad + offset``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["R0_SLAT", "HeadKinematics", "axis_angle", "rt_from_T", "to_T"]

#: Columns (0,-1,0), (0,0,-1), (1,0,0): camera looking along +x, image x along -y, image y down.
R0_SLAT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) right-handed rotation by ``angle_rad`` about ``axis`` (normalised here)."""
    u = np.asarray(axis, float).reshape(3)
    u = u / np.linalg.norm(u)
    k = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    a = float(angle_rad)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


def to_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous transform from (3, 3) R and (3,) t."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, float).reshape(3)
    return T


def rt_from_T(T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV world-to-camera ``(R_cam_world (3, 3), t_cam_world (3,))`` from a camera pose."""
    R = T_world_cam[:3, :3].T
    return R, -R @ T_world_cam[:3, 3]


def _rot_about_line(direction: np.ndarray, point: np.ndarray, angle_rad: float) -> np.ndarray:
    R = axis_angle(direction, angle_rad)
    p = np.asarray(point, float)
    return to_T(R, p - R @ p)


@dataclass(frozen=True)
class HeadKinematics:
    """Geometry of one pan-tilt head carrying one camera.

    Attributes
    ----------
    T_world_base : (4, 4) mount pose of the head's base in the world.
    pan_axis : (3,) direction of the pan axis in the base frame (unit).
    pan_point : (3,) a point on the pan axis, base frame (m).
    tilt_axis : (3,) direction of the tilt axis in the pan-link frame (unit).
    tilt_point : (3,) a point on the tilt axis, pan-link frame (m).
    T_tilt_cam : (4, 4) the camera (OpenCV frame) on the tilt link.
    """

    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    pan_axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    pan_point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tilt_axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    tilt_point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    T_tilt_cam: np.ndarray = field(default_factory=lambda: to_T(R0_SLAT, np.zeros(3)))

    def __post_init__(self) -> None:
        for name, shape in (("T_world_base", (4, 4)), ("pan_axis", (3,)), ("pan_point", (3,)),
                            ("tilt_axis", (3,)), ("tilt_point", (3,)), ("T_tilt_cam", (4, 4))):
            v = np.array(getattr(self, name), dtype=float)
            if v.shape != shape or not np.all(np.isfinite(v)):
                raise ValueError(f"HeadKinematics.{name}: expected finite {shape}, got {v.shape}")
            if name.endswith("axis"):
                n = np.linalg.norm(v)
                if n < 1e-12:
                    raise ValueError(f"HeadKinematics.{name}: zero-length axis")
                v = v / n
            if name.startswith("T_"):
                R = v[:3, :3]
                if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
                    raise ValueError(f"HeadKinematics.{name}: not a rigid transform")
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    # -- constructors ------------------------------------------------------------------------
    @classmethod
    def ideal(cls, position_m: np.ndarray | tuple = (0.0, 0.0, 0.0), yaw_rad: float = 0.0,
              pitch_rad: float = 0.0, camera_offset_m: np.ndarray | tuple = (0.0, 0.0, 0.0),
              ) -> HeadKinematics:
        """An ideal head: vertical pan axis through the base origin, horizontal tilt axis (base
        +y) through it too, camera optical centre at ``camera_offset_m`` (tilt-link frame).

        At pan = tilt = 0 the camera looks along the base's +x with image x along -y and image y
        down (SLAT's ``R0``); positive tilt looks down, positive pan turns left (about +z).
        With ``pitch_rad = 0`` and no offset, the pose is exactly SLAT's convention
        ``R_wc = Rz(yaw + pan) @ Ry(tilt) @ R0`` at centre ``position_m``.

        Parameters
        ----------
        position_m : (3,) base origin in the world.
        yaw_rad : base rotation about world z.
        pitch_rad : base rotation about its own y (a head mounted looking down by that much).
        camera_offset_m : (3,) optical centre in the tilt-link frame.
        """
        R = axis_angle((0, 0, 1), yaw_rad) @ axis_angle((0, 1, 0), pitch_rad)
        return cls(T_world_base=to_T(R, position_m),
                   T_tilt_cam=to_T(R0_SLAT, camera_offset_m))

    # -- the model ---------------------------------------------------------------------------
    def T_world_cam(self, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(4, 4) camera pose in the world (maps camera coordinates to world)."""
        return (self.T_world_base
                @ _rot_about_line(self.pan_axis, self.pan_point, pan_rad)
                @ _rot_about_line(self.tilt_axis, self.tilt_point, tilt_rad)
                @ self.T_tilt_cam)

    def rt_cam_world(self, pan_rad: float, tilt_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV world-to-camera ``(R_cam_world (3, 3), t_cam_world (3,))``,
        ``x_cam = R @ X_world + t``."""
        return rt_from_T(self.T_world_cam(pan_rad, tilt_rad))

    def R_cam_world(self, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(3, 3) world-to-camera rotation."""
        return self.rt_cam_world(pan_rad, tilt_rad)[0]

    def t_cam_world(self, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(3,) world-to-camera translation."""
        return self.rt_cam_world(pan_rad, tilt_rad)[1]

    def camera_centre(self, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(3,) optical centre in the world."""
        return self.T_world_cam(pan_rad, tilt_rad)[:3, 3].copy()

    # -- files -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain lists, the fields by name (truth.json, scene files)."""
        return {k: np.asarray(getattr(self, k)).tolist() for k in
                ("T_world_base", "pan_axis", "pan_point", "tilt_axis", "tilt_point",
                 "T_tilt_cam")}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HeadKinematics:
        """Inverse of :meth:`to_dict` (missing fields take the ideal defaults)."""
        known = {"T_world_base", "pan_axis", "pan_point", "tilt_axis", "tilt_point", "T_tilt_cam"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"HeadKinematics: unknown field(s) {', '.join(sorted(unknown))}")
        return cls(**{k: np.asarray(v, float) for k, v in d.items()})
