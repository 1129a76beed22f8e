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


# -- rendered scenes (mocks.world's ray caster) ----------------------------------------------
def _box(centre, size, seed: int, texel_m: float, name: str) -> list:
    """Five textured faces (no bottom) of an axis-aligned box."""
    from mocks.world.render import Mip, Rect
    from mocks.world.textures import feature_texture

    cx, cy, cz = centre
    sx, sy, sz = size
    lo = np.array([cx - sx / 2, cy - sy / 2, cz - sz / 2])
    faces = [  # origin, axis_u, axis_v, (size_u, size_v)
        (lo + np.array([0, 0, sz]), (1, 0, 0), (0, 1, 0), (sx, sy)),
        (lo, (1, 0, 0), (0, 0, 1), (sx, sz)),
        (lo + np.array([0, sy, 0]), (1, 0, 0), (0, 0, 1), (sx, sz)),
        (lo, (0, 1, 0), (0, 0, 1), (sy, sz)),
        (lo + np.array([sx, 0, 0]), (0, 1, 0), (0, 0, 1), (sy, sz)),
    ]
    out = []
    for k, (o, u, v, (a, b)) in enumerate(faces):
        tex = feature_texture((max(8, round(a / texel_m)), max(8, round(b / texel_m))),
                              seed * 10 + k, colour=False)
        out.append(Rect(origin=o, axis_u=u, axis_v=v, size_m=(a, b), texture=Mip(tex),
                        texel_m=texel_m, name=f"{name}{k}"))
    return out


def scene_prims(seed: int = 0, *, panels: int = 16, radius_m: float = 7.0,
                texel_m: float = 0.008) -> list:
    """A textured room: floor, a ring of wall panels, three static boxes near the centre."""
    from mocks.world.render import Mip, Rect
    from mocks.world.textures import feature_texture

    prims = [Rect(origin=(-8, -8, 0), axis_u=(1, 0, 0), axis_v=(0, 1, 0), size_m=(16, 16),
                  texture=Mip(feature_texture((800, 800), seed + 1, colour=False)),
                  texel_m=0.02, name="floor")]
    width = 2 * radius_m * np.tan(np.pi / panels) * 1.02
    for k in range(panels):
        a = 2 * np.pi * k / panels
        n = np.array([np.cos(a), np.sin(a), 0.0])
        tang = np.array([-np.sin(a), np.cos(a), 0.0])
        o = radius_m * np.cos(np.pi / panels) * n - tang * width / 2
        tex = feature_texture((round(width / texel_m), round(3.5 / texel_m)), seed + 100 + k,
                              colour=False)
        prims.append(Rect(origin=o, axis_u=tang, axis_v=(0, 0, 1), size_m=(width, 3.5),
                          texture=Mip(tex), texel_m=texel_m, name=f"wall{k}"))
    for k, (c, s) in enumerate([((0.6, 0.4, 0.4), (0.8, 0.8, 0.8)),
                                ((-0.8, -0.5, 0.3), (0.6, 1.0, 0.6)),
                                ((-0.2, 1.2, 0.5), (0.7, 0.5, 1.0))]):
        prims += _box(c, s, seed + 200 + k, 0.005, f"box{k}")
    return prims


def rig_poses(n_cams: int, step_deg: float, *, ring: bool = False, radius_m: float = 4.0,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Cameras on an arc (``step_deg`` apart) or a full ring, looking at the room's centre."""
    rng = np.random.default_rng(seed)
    if ring:
        step_deg = 360.0 / n_cams
    ang = np.radians(step_deg) * (np.arange(n_cams) - (0 if ring else (n_cams - 1) / 2))
    Rs, ts = [], []
    for a in ang:
        c = np.array([radius_m * np.cos(a), radius_m * np.sin(a), 1.6 + rng.uniform(-0.1, 0.1)])
        tgt = np.array([0.0, 0.0, 0.5]) + rng.uniform(-0.3, 0.3, 3)
        R, t = look_at(c, tgt)
        Rs.append(R)
        ts.append(t)
    return np.array(Rs), np.array(ts)


def render_rig(R: np.ndarray, t: np.ndarray, K: np.ndarray, dist: np.ndarray,
               size: tuple[int, int], *, frames: int = 3, seed: int = 0,
               noise_std: float = 1.0, moving_box: bool = True) -> list[list[np.ndarray]]:
    """Grey frames per camera; a textured box moves between frames (the scene is static)."""
    from mocks.world.render import Sensor, render_primitives

    static = scene_prims(seed)
    out = []
    for c in range(len(R)):
        cam_frames = []
        for f in range(frames):
            prims = list(static)
            if moving_box:
                a = 0.7 * f
                prims += _box((1.5 * np.cos(a), 1.5 * np.sin(a), 0.35), (0.5, 0.5, 0.7),
                              seed + 900, 0.005, "mover")
            sensor = Sensor(noise_std=noise_std, rng=np.random.default_rng(seed + 1000 * c + f))
            cam_frames.append(render_primitives(prims, R[c], t[c], K, dist, size, supersample=2,
                                                background=60.0, channels=1, sensor=sensor))
        out.append(cam_frames)
    return out
