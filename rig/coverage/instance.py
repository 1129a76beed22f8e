"""The coverage instance and plan files of design section 4."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.files import read_json, write_json
from drivers.validate import (
    Where,
    integer,
    mapping,
    matrix,
    number,
    require,
    rotation,
    sequence,
    vector,
)

__all__ = ["CoverageCamera", "CoverageInstance", "instance_doc", "read_instance",
           "write_instance", "write_plan"]


@dataclass
class CoverageCamera:
    position: np.ndarray        # (3,) camera centre, world, metres
    R0: np.ndarray              # (3, 3) initial world-to-camera rotation
    hfov_rad: float
    vfov_rad: float
    range_m: float
    pan_rad: np.ndarray         # (P,) candidate pans
    tilt_rad: np.ndarray        # (Q,) candidate tilts
    pan_deg: np.ndarray | None = None   # (P,) the same, exactly as in the file
    tilt_deg: np.ndarray | None = None  # (Q,)
    initial_pan_deg: float = 0.0        # the pose "initial_coverage" is measured at
    initial_tilt_deg: float = 0.0

    def __post_init__(self) -> None:
        # Degrees are what plans carry; keep the file's values so that a plan's angles map
        # back to bit-identical radians (a rounding flip would move points across fov edges).
        if self.pan_deg is None:
            self.pan_deg = np.rad2deg(self.pan_rad)
        if self.tilt_deg is None:
            self.tilt_deg = np.rad2deg(self.tilt_rad)


@dataclass
class CoverageInstance:
    room_min: np.ndarray        # (3,)
    room_max: np.ndarray        # (3,)
    grid_spacing: float
    min_cameras: int
    cameras: dict[str, CoverageCamera]
    points: np.ndarray | None = None   # (N, 3) replaces the grid
    weights: np.ndarray | None = None  # (N,)
    obstacles: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    min_overlap: int = 0        # > 0: keep the vision graph connected (points in common)
    # M >= 2 only: a covered point needs two of its cameras whose rays to it differ by
    # a .. 180 - a degrees (rig.coverage.angles); None: no such constraint
    min_ray_angle_deg: float | None = None

    def grid(self) -> np.ndarray:
        """(N, 3) the points to cover: given points, or the room grid (design section 4)."""
        if self.points is not None:
            return self.points
        axes = [np.arange(self.room_min[k], self.room_max[k] + 1e-9, self.grid_spacing)
                for k in range(3)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return g


def parse_instance(doc: Any, at: Where) -> CoverageInstance:
    d = mapping(doc, at)
    if d.get("format") != "rig-coverage-instance":
        raise (at / "format").expected("'rig-coverage-instance'", d.get("format"))
    integer(require(d, "version", at), at / "version", min=1, max=1)
    room = mapping(require(d, "room", at), at / "room")
    lo = vector(require(room, "min", at / "room"), at / "room" / "min", 3)
    hi = vector(require(room, "max", at / "room"), at / "room" / "max", 3)
    if np.any(hi < lo):
        raise (at / "room" / "max").error(f"expected max >= min on every axis, got min "
                                          f"{lo.tolist()} and max {hi.tolist()}")
    spacing = number(require(d, "grid_spacing", at), at / "grid_spacing", positive=True)
    M = integer(require(d, "min_cameras", at), at / "min_cameras", min=1)
    cams = {}
    for name, c in mapping(require(d, "cameras", at), at / "cameras").items():
        ca = at / "cameras" / name
        pans = vector(require(c, "pan_deg", ca), ca / "pan_deg", min_len=1)
        tilts = vector(require(c, "tilt_deg", ca), ca / "tilt_deg", min_len=1)
        cams[name] = CoverageCamera(
            position=vector(require(c, "position", ca), ca / "position", 3),
            R0=rotation(require(c, "R0", ca), ca / "R0", tol=1e-5),
            hfov_rad=np.deg2rad(number(require(c, "hfov_deg", ca), ca / "hfov_deg",
                                       positive=True, max=179.9)),
            vfov_rad=np.deg2rad(number(require(c, "vfov_deg", ca), ca / "vfov_deg",
                                       positive=True, max=179.9)),
            range_m=number(require(c, "range", ca), ca / "range", positive=True),
            pan_rad=np.deg2rad(pans), tilt_rad=np.deg2rad(tilts), pan_deg=pans,
            tilt_deg=tilts,
            initial_pan_deg=number(c.get("initial_pan_deg", 0.0), ca / "initial_pan_deg"),
            initial_tilt_deg=number(c.get("initial_tilt_deg", 0.0), ca / "initial_tilt_deg"))
    if not cams:
        raise (at / "cameras").error("expected at least one camera")
    points = weights = None
    if "points" in d:
        points = matrix(d["points"], at / "points", (None, 3))
    if "weights" in d:
        weights = vector(d["weights"], at / "weights")
        n = points.shape[0] if points is not None else None
        if n is None:
            raise (at / "weights").error("weights need 'points' beside them")
        if weights.shape[0] != n:
            raise (at / "weights").expected(f"{n} weights (one per point)", d["weights"])
        if np.any(weights < 0):
            raise (at / "weights").error("expected non-negative weights")
    obstacles = []
    for i, ob in enumerate(sequence(d.get("obstacles", []), at / "obstacles")):
        oa = at / "obstacles" / i
        omin = vector(require(ob, "min", oa), oa / "min", 3)
        omax = vector(require(ob, "max", oa), oa / "max", 3)
        if np.any(omax < omin):
            raise (oa / "max").error("expected max >= min on every axis")
        obstacles.append((omin, omax))
    min_overlap = integer(d.get("min_overlap", 0), at / "min_overlap", min=0)
    angle = None
    if d.get("min_ray_angle_deg") is not None:
        aa = at / "min_ray_angle_deg"
        angle = number(d["min_ray_angle_deg"], aa)
        if not 0.0 < angle < 90.0:
            raise aa.expected("an angle between 0 and 90 degrees (both excluded; omit the "
                              "field for no angle constraint)", d["min_ray_angle_deg"])
        if M < 2:
            raise aa.error(f"a minimum angle between two rays needs min_cameras >= 2, "
                           f"got min_cameras {M}")
    return CoverageInstance(lo, hi, spacing, M, cams, points, weights, obstacles, min_overlap,
                            angle)


def read_instance(path: str | Path) -> CoverageInstance:
    return parse_instance(read_json(path, kind="coverage instance"), Where(str(path)))


def instance_doc(inst: CoverageInstance) -> dict[str, Any]:
    """The JSON document of ``inst`` (design section 4, plus the optional initial pose)."""
    doc: dict[str, Any] = {
        "format": "rig-coverage-instance", "version": 1,
        "room": {"min": inst.room_min, "max": inst.room_max},
        "grid_spacing": inst.grid_spacing, "min_cameras": inst.min_cameras,
        "cameras": {name: {
            "position": c.position, "R0": c.R0, "hfov_deg": float(np.rad2deg(c.hfov_rad)),
            "vfov_deg": float(np.rad2deg(c.vfov_rad)), "range": c.range_m,
            "pan_deg": c.pan_deg, "tilt_deg": c.tilt_deg,
            "initial_pan_deg": c.initial_pan_deg, "initial_tilt_deg": c.initial_tilt_deg}
            for name, c in inst.cameras.items()},
    }
    if inst.points is not None:
        doc["points"] = inst.points
    if inst.weights is not None:
        doc["weights"] = inst.weights
    if inst.obstacles:
        doc["obstacles"] = [{"min": lo, "max": hi} for lo, hi in inst.obstacles]
    if inst.min_overlap:
        doc["min_overlap"] = inst.min_overlap
    if inst.min_ray_angle_deg is not None:
        doc["min_ray_angle_deg"] = inst.min_ray_angle_deg
    return doc


def write_instance(path: str | Path, inst: CoverageInstance) -> None:
    write_json(path, instance_doc(inst))


def write_plan(path: str | Path, plan: dict[str, Any]) -> None:
    write_json(path, plan)
