"""Synthetic rigs for the extrinsics tests: 3-D points projected with cv2.projectPoints."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibrate.tracks import Tracks, normalise

W, H = 640, 480
K0 = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
DIST0 = np.array([-0.1, 0.02, 0.0, 0.0])


def look_at(centre: np.ndarray, target: np.ndarray, up=(0, 0, 1)) -> tuple[np.ndarray,
                                                                        np.ndarray]:
    """World-to-camera R, t of a camera at ``centre`` looking at ``target`` (image y down)."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ centre


@dataclass
class SynthRig:
    names: list[str]
    R: np.ndarray   # (C, 3, 3)
    t: np.ndarray   # (C, 3)
    points: np.ndarray  # (P, 3)
    tracks: Tracks
    K: np.ndarray
    dist: np.ndarray


def arc_rig(n_cams: int = 6, step_deg: float = 12.0, radius: float = 4.0, n_points: int = 3000,
            noise_px: float = 0.3, seed: int = 0, ring: bool = False,
            max_view_deg: float = 28.0) -> SynthRig:
    """Cameras on an arc (or a full ring) looking outward at a textured wall of points.

    ``max_view_deg`` limits, per point, the angle from a camera's axis so that only
    neighbouring cameras share points, like the bench's rendered arc.
    """
    rng = np.random.default_rng(seed)
    if ring:
        step_deg = 360.0 / n_cams
    ang = np.radians(step_deg) * (np.arange(n_cams) - (0 if ring else (n_cams - 1) / 2))
    wall_r = radius * 3
    Rs, ts = [], []
    for a in ang:
        c = np.array([radius * np.cos(a), radius * np.sin(a), 1.5])
        tgt = np.array([wall_r * np.cos(a), wall_r * np.sin(a), 1.5 + 0.3 * np.sin(3 * a)])
        R, t = look_at(c, tgt)
        Rs.append(R)
        ts.append(t)
    if ring:
        pa = rng.uniform(-np.pi, np.pi, n_points)
    else:
        span = np.radians(step_deg) * (n_cams - 1) / 2 + np.radians(30)
        pa = rng.uniform(-span, span, n_points)
    pr = wall_r + rng.uniform(-2.0, 2.0, n_points)
    pts = np.stack([pr * np.cos(pa), pr * np.sin(pa), rng.uniform(-1.0, 4.0, n_points)], 1)
    cams, trk, xy = [], [], []
    for c, (R, t) in enumerate(zip(Rs, ts)):
        Xc = pts @ R.T + t
        ang_off = np.degrees(np.arccos(Xc[:, 2] / np.linalg.norm(Xc, axis=1)))
        uv, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, K0, DIST0)
        uv = uv.reshape(-1, 2) + rng.normal(0, noise_px, (n_points, 2))
        vis = ((Xc[:, 2] > 0.1) & (ang_off < max_view_deg) & (uv[:, 0] >= 0) & (uv[:, 0] < W)
               & (uv[:, 1] >= 0) & (uv[:, 1] < H))
        idx = np.flatnonzero(vis)
        cams.append(np.full(len(idx), c))
        trk.append(idx)
        xy.append(uv[idx])
    cam = np.concatenate(cams)
    track = np.concatenate(trk)
    xy_px = np.concatenate(xy)
    xy_n = normalise(xy_px, K0, DIST0)
    names = [f"cam{i}" for i in range(n_cams)]
    tr = Tracks(names, cam, track, xy_px, xy_n, np.full(n_cams, 500.0), n_points)
    return SynthRig(names, np.array(Rs), np.array(ts), pts, tr, K0, DIST0)
