"""The extrinsics file of design section 4: per camera OpenCV world-to-camera ``R``, ``t``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.files import read_json, write_json
from drivers.validate import Where, choice, mapping, require, rotation, vector

__all__ = ["CameraPose", "Extrinsics", "read_extrinsics", "write_extrinsics"]


@dataclass
class CameraPose:
    """``x_cam = R_cam_world @ X_world + t_cam_world``; the centre is ``-R.T @ t``."""

    R_cam_world: np.ndarray  # (3, 3)
    t_cam_world: np.ndarray  # (3,)

    @property
    def centre_world(self) -> np.ndarray:
        return -self.R_cam_world.T @ self.t_cam_world

    @property
    def T_world_cam(self) -> np.ndarray:
        """(4, 4) homogeneous transform mapping camera coordinates to world."""
        T = np.eye(4)
        T[:3, :3] = self.R_cam_world.T
        T[:3, 3] = self.centre_world
        return T


@dataclass
class Extrinsics:
    cameras: dict[str, CameraPose]
    scale: str = "relative"  # "metric" | "relative"
    rms_px: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"cameras": {n: {"R": p.R_cam_world.tolist(), "t": p.t_cam_world.tolist()}
                            for n, p in self.cameras.items()},
                "scale": self.scale, "rms_px": self.rms_px, **self.extra}


def parse_extrinsics(doc: Any, at: Where) -> Extrinsics:
    d = mapping(doc, at)
    cams = mapping(require(d, "cameras", at), at / "cameras")
    poses = {}
    for name, c in cams.items():
        ca = at / "cameras" / name
        R = rotation(require(c, "R", ca), ca / "R", tol=1e-5)
        t = vector(require(c, "t", ca), ca / "t", 3)
        poses[name] = CameraPose(R, t)
    scale = choice(d.get("scale", "relative"), at / "scale", ("metric", "relative"))
    rms = d.get("rms_px")
    extra = {k: v for k, v in d.items() if k not in ("cameras", "scale", "rms_px")}
    return Extrinsics(poses, scale, rms, extra)


def read_extrinsics(path: str | Path) -> Extrinsics:
    return parse_extrinsics(read_json(path, kind="extrinsics file"), Where(str(path)))


def write_extrinsics(path: str | Path, ext: Extrinsics) -> None:
    write_json(path, ext.to_json())
