"""Synthetic ground truth for the intrinsics tests and bench: cameras, plane poses, renderings."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

# The paper's Table 1 camera (640x480, k1 = -0.433, k2 = 0.101).
K_TRUE = np.array([[520.0, 0.0, 322.5], [0.0, 521.5, 238.7], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.433, 0.101, 0.0004, -0.0003, 0.0])
IMAGE_SIZE = (640, 480)


def plane_poses(n: int, plane_size_m: tuple[float, float], K: np.ndarray,
                image_size: tuple[int, int], *, seed: int = 0, depth_m: tuple[float, float]
                = (0.3, 0.55), max_tilt_deg: float = 40.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` plane-to-camera poses (R, t) whose plane centre lands across the image.

    The plane spans ``[0, w] x [0, h]`` on its z = 0 (the renderer's convention); its centre is
    put at a pixel drawn uniformly over the image (so the views cover the corners) at a depth
    drawn from ``depth_m``, tilted up to ``max_tilt_deg`` about a random in-plane axis.
    """
    rng = np.random.default_rng(seed)
    w, h = image_size
    c_plane = np.array([plane_size_m[0] / 2, plane_size_m[1] / 2, 0.0])
    out = []
    for _ in range(n):
        axis = rng.normal(size=2)
        axis = np.append(axis / np.linalg.norm(axis), 0.0)
        tilt = np.deg2rad(rng.uniform(10.0, max_tilt_deg))
        roll = rng.uniform(-np.pi, np.pi) * 0.25
        R = (Rotation.from_rotvec(axis * tilt) * Rotation.from_rotvec([0, 0, roll])).as_matrix()
        u = np.array([rng.uniform(0.15 * w, 0.85 * w), rng.uniform(0.15 * h, 0.85 * h)])
        z = rng.uniform(*depth_m)
        ray = np.linalg.solve(K, np.append(u, 1.0))
        centre_cam = ray / ray[2] * z
        t = centre_cam - R @ c_plane
        out.append((R, t))
    return out


def render(texture: np.ndarray, pitch_m: float, R: np.ndarray, t: np.ndarray,
           K: np.ndarray = K_TRUE, dist: np.ndarray = DIST_TRUE,
           image_size: tuple[int, int] = IMAGE_SIZE, *, noise_std: float = 1.0, seed: int = 0,
           supersample: int = 3, background: float = 40.0) -> np.ndarray:
    """The world engineer's renderer (anti-aliased plane through a distorted camera)."""
    from mocks.world.render import render_plane_view

    return render_plane_view(texture, pitch_m, R, t, K, dist, image_size,
                             supersample=supersample, noise_std=noise_std, seed=seed,
                             background=background)


def warp_view(texture: np.ndarray, H_img_tex: np.ndarray, image_size: tuple[int, int],
              supersample: int = 4) -> np.ndarray:
    """A distortion-free view by supersampled cv2.warpPerspective (texture px -> image px)."""
    s = supersample
    S = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1.0]])
    big = cv2.warpPerspective(texture, S @ H_img_tex, (image_size[0] * s, image_size[1] * s),
                              flags=cv2.INTER_LINEAR, borderValue=40)
    return cv2.resize(big, image_size, interpolation=cv2.INTER_AREA)


def project(obj: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray = K_TRUE,
            dist: np.ndarray = DIST_TRUE) -> np.ndarray:
    """Ground-truth pixels (N, 2) of plane points (N, 3)."""
    p, _ = cv2.projectPoints(np.asarray(obj, np.float64).reshape(-1, 3),
                             cv2.Rodrigues(np.asarray(R, np.float64))[0],
                             np.asarray(t, np.float64), K, dist)
    return p.reshape(-1, 2)


def write_recording(folder, camera: str, images: list[np.ndarray],
                    names: list[str] | None = None) -> None:
    """A recording folder of design section 4 holding ``images`` (PNG) for one camera."""
    import json
    from pathlib import Path

    d = Path(folder)
    (d / camera).mkdir(parents=True, exist_ok=True)
    h, w = images[0].shape[:2]
    (d / "recording.json").write_text(json.dumps({
        "format": "rig-recording", "version": 1,
        "cameras": {camera: {"width": w, "height": h}}, "meta": {}}))
    rows = ["index,timestamp_ns,file"]
    for i, img in enumerate(images):
        name = names[i] if names else f"{i:06d}.png"
        cv2.imwrite(str(d / camera / name), img)
        rows.append(f"{i},{1_000_000_000 + i * 33_333_333},{name}")
    (d / camera / "frames.csv").write_text("\n".join(rows) + "\n")


def plane_homography(K: np.ndarray, R: np.ndarray, t: np.ndarray, pitch_m: float) -> np.ndarray:
    """Pattern pixels -> image pixels of a distortion-free camera (plane point (x+0.5) p)."""
    S = np.array([[pitch_m, 0, 0.5 * pitch_m], [0, pitch_m, 0.5 * pitch_m], [0, 0, 1.0]])
    return K @ np.column_stack([R[:, 0], R[:, 1], t]) @ S


def synthetic_views(n: int, K: np.ndarray = K_TRUE, dist: np.ndarray = DIST_TRUE,
                    image_size: tuple[int, int] = IMAGE_SIZE, *, noise_px: float = 0.05,
                    seed: int = 0, grid: tuple[int, int] = (12, 8), square_m: float = 0.02):
    """Exact planar correspondences (object (N, 3), image (N, 2)) of a grid target, with noise.

    Points outside the image are dropped (partial views), like a real detector would.
    """
    rng = np.random.default_rng(seed + 1000)
    size = ((grid[0] - 1) * square_m, (grid[1] - 1) * square_m)
    g = np.mgrid[0:grid[0], 0:grid[1]].T.reshape(-1, 2) * square_m
    obj = np.column_stack([g, np.zeros(len(g))])
    out = []
    for R, t in plane_poses(n, size, K, image_size, seed=seed, depth_m=(0.25, 0.45)):
        img = project(obj, R, t, K, dist) + rng.normal(0, noise_px, (len(obj), 2))
        w, h = image_size
        inside = (img[:, 0] >= 0) & (img[:, 0] <= w - 1) & (img[:, 1] >= 0) & (img[:, 1] <= h - 1)
        out.append((obj[inside], img[inside]))
    return out
