"""Shared pieces of the simulated-world tests: a tiny scene, dot centroids, test cameras."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

# A small camera with clearly visible distortion (k1, k2, p1, p2, k3).
K_SMALL = np.array([[260.0, 0.0, 161.3], [0.0, 258.0, 119.6], [0.0, 0.0, 1.0]])
DIST_SMALL = np.array([-0.25, 0.08, 0.0012, -0.0008, -0.012])
SIZE_SMALL = (320, 240)

TINY_SCENE = """
[scene]
name = "tiny"
seed = 3

[render]
supersample = 1
blur_px = 0.5
noise_std = 1.0
fps = 10

[room]
min = [0.0, 0.0, 0.0]
max = [4.0, 3.0, 2.5]
texel_m = 0.01

[[boxes]]
name = "table"
min = [1.6, 1.2, 0.0]
max = [2.4, 1.8, 0.7]

[heads.head0]
position = [0.2, 0.2, 2.2]
yaw_deg = 37.0
pitch_deg = 30.0
pan_id = 1
tilt_id = 2
tilt_point = [0.0, 0.0, 0.03]
camera_offset_m = [0.01, -0.01, 0.03]
camera_rpy_deg = [0.5, -0.4, 0.3]
pan_axis = [0.01, -0.005, 1.0]

[heads.head1]
position = [3.8, 0.2, 2.2]
yaw_deg = 143.0
pitch_deg = 30.0
pan_id = 3
tilt_id = 4
pan = {direction = -1, offset_deg = 5.0}

[cameras.cam0]
head = "head0"
image_size = [160, 120]
K = [[130.0, 0.0, 80.5], [0.0, 129.0, 59.7], [0.0, 0.0, 1.0]]
dist = [-0.1, 0.02, 0.0, 0.0, 0.0]

[cameras.cam1]
head = "head1"
image_size = [160, 120]
K = [[135.0, 0.0, 79.2], [0.0, 134.0, 60.4], [0.0, 0.0, 1.0]]
dist = [-0.08, 0.01, 0.0005, -0.0003, 0.0]
colour = false

[screen]
width_px = 640
height_px = 480
pixel_pitch_mm = 0.5
bezel_mm = 10.0

[marker]
kind = "ball"
radius_m = 0.08
height_m = 1.0

[marker.trajectory]
kind = "ellipse"
centre = [2.0, 1.5]
radii = [1.0, 0.6]
period_s = 20.0
"""


def write_tiny_scene(folder: Path, text: str = TINY_SCENE) -> Path:
    p = Path(folder) / "tiny.toml"
    p.write_text(text, encoding="utf-8")
    return p


def blob_centroids(img: np.ndarray, threshold: int = 0) -> np.ndarray:
    """(M, 2) intensity-weighted centroids (pixels, OpenCV convention) of bright blobs."""
    n, labels = cv2.connectedComponents((img > threshold).astype(np.uint8))
    f = img.astype(float)
    vv, uu = np.mgrid[: img.shape[0], : img.shape[1]]
    out = []
    for k in range(1, n):
        m = labels == k
        w = f[m]
        out.append([(uu[m] * w).sum() / w.sum(), (vv[m] * w).sum() / w.sum()])
    return np.array(out).reshape(-1, 2)


def nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each row of ``a`` to its nearest row of ``b``."""
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2).min(axis=1)
