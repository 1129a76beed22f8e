"""Synthetic coverage instances: the paper's Table 2 room, an office, a hall, furnished rooms.

Used by the benchmark, the tests and the demo; every scene is a fixed function of its seed.
"""

from __future__ import annotations

import numpy as np

from rig.coverage.instance import CoverageCamera, CoverageInstance

__all__ = ["furnished_room", "hall", "look_rotation", "office", "table2"]

# design section 3, SLAT convention: at yaw = tilt = 0 the camera looks along +x, image x -> -y.
_R0_SLAT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def look_rotation(yaw_rad: float, down_rad: float) -> np.ndarray:
    """(3, 3) world-to-camera rotation of a camera with heading ``yaw`` tilted ``down``."""
    cz, sz = np.cos(yaw_rad), np.sin(yaw_rad)
    cy, sy = np.cos(down_rad), np.sin(down_rad)
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    return (Rz @ Ry @ _R0_SLAT).T


def _camera(pos, yaw_deg, down_deg, hfov_deg, vfov_deg, range_m, pans, tilts) -> CoverageCamera:
    pans = np.asarray(pans, float)
    tilts = np.asarray(tilts, float)
    return CoverageCamera(
        position=np.asarray(pos, float), R0=look_rotation(np.deg2rad(yaw_deg),
                                                          np.deg2rad(down_deg)),
        hfov_rad=np.deg2rad(hfov_deg), vfov_rad=np.deg2rad(vfov_deg), range_m=float(range_m),
        pan_rad=np.deg2rad(pans), tilt_rad=np.deg2rad(tilts), pan_deg=pans, tilt_deg=tilts)


def table2(spacing: float, samples: int, M: int = 1) -> CoverageInstance:
    """The paper's Table 2 setting: 3 cameras, a 4 x 4 x 2 room, pan/tilt in +-45 deg.

    The paper does not list its camera positions or fields of view; these are ours (three
    cameras high on three walls, badly aimed at the start), so the percentages differ.
    """
    s = np.linspace(-45.0, 45.0, samples)
    cams = {
        "cam0": _camera([0.0, 0.0, 2.0], 20.0, 10.0, 60, 45, 3.5, s, s),
        "cam1": _camera([4.0, 2.0, 2.0], 180.0, 40.0, 60, 45, 3.5, s, s),
        "cam2": _camera([2.0, 4.0, 1.5], -60.0, 0.0, 60, 45, 3.5, s, s),
    }
    return CoverageInstance(np.zeros(3), np.array([4.0, 4.0, 2.0]), spacing, M, cams)


def _wall_cameras(rng, n, lo, hi, z, hfov, vfov, rng_m, pans, tilts, prefix="cam"):
    """n cameras spread along the walls of the box lo..hi, roughly facing the room."""
    cams = {}
    W, D = hi[0] - lo[0], hi[1] - lo[1]
    perim = 2 * (W + D)
    for i in range(n):
        s = (i + rng.uniform(0.2, 0.8)) * perim / n
        if s < W:
            p, yaw = [lo[0] + s, lo[1]], 90.0
        elif s < W + D:
            p, yaw = [hi[0], lo[1] + s - W], 180.0
        elif s < 2 * W + D:
            p, yaw = [hi[0] - (s - W - D), hi[1]], -90.0
        else:
            p, yaw = [lo[0], hi[1] - (s - 2 * W - D)], 0.0
        yaw += rng.uniform(-50, 50)
        down = rng.uniform(0, 45)
        cams[f"{prefix}{i}"] = _camera([p[0], p[1], z], yaw, down, hfov, vfov, rng_m, pans, tilts)
    return cams


def office(seed: int = 0, M: int = 1, spacing: float = 0.25,
           range_m: float = 6.0) -> CoverageInstance:
    """12 wall cameras in a 10 x 8 x 3 m office, 0.25 m grid (17,589 points), 9 x 9 poses."""
    rng = np.random.default_rng(seed)
    lo, hi = np.zeros(3), np.array([10.0, 8.0, 3.0])
    s = np.linspace(-40.0, 40.0, 9)
    cams = _wall_cameras(rng, 12, lo, hi, 2.8, 60, 45, range_m, s, s)
    return CoverageInstance(lo, hi, spacing, M, cams)


def hall(seed: int = 0, M: int = 1, range_m: float = 6.0) -> CoverageInstance:
    """40 cameras (30 on the walls, 10 on pillars) in a 23 x 20 x 4 m hall, 0.25 m grid
    (128,061 points), 11 x 11 poses."""
    rng = np.random.default_rng(seed)
    lo, hi = np.zeros(3), np.array([23.0, 20.0, 4.0])
    s = np.linspace(-50.0, 50.0, 11)
    cams = _wall_cameras(rng, 30, lo, hi, 3.8, 60, 45, range_m, s, s)
    for i in range(10):
        x, y = 4.0 + 15.0 * (i % 5) / 4.0, 6.0 + 8.0 * (i // 5)
        cams[f"pil{i}"] = _camera([x, y, 3.5], rng.uniform(-180, 180), rng.uniform(10, 40),
                                  60, 45, range_m, s, s)
    return CoverageInstance(lo, hi, 0.25, M, cams)


def furnished_room(n_boxes: int, seed: int = 0, n_cameras: int = 8,
                   spacing: float = 0.25) -> CoverageInstance:
    """A 10 x 8 x 3 m room with ``n_boxes`` desks, cabinets and shelves (axis-aligned boxes)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.zeros(3), np.array([10.0, 8.0, 3.0])
    s = np.linspace(-40.0, 40.0, 7)
    cams = _wall_cameras(rng, n_cameras, lo, hi, 2.8, 60, 45, 7.0, s, s)
    boxes = []
    for _ in range(n_boxes):
        kind = rng.integers(3)
        size = [(rng.uniform(0.8, 1.6), rng.uniform(0.6, 0.9), 0.75),     # desk
                (rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.8), 1.3),      # cabinet
                (rng.uniform(0.3, 0.5), rng.uniform(1.0, 2.0), 2.0)][kind]  # shelf
        if rng.random() < 0.5:
            size = (size[1], size[0], size[2])
        x = rng.uniform(0.3, 10.0 - 0.3 - size[0])
        y = rng.uniform(0.3, 8.0 - 0.3 - size[1])
        boxes.append((np.array([x, y, 0.0]), np.array([x + size[0], y + size[1], size[2]])))
    return CoverageInstance(lo, hi, spacing, 1, cams, obstacles=boxes)
