"""OpenCV's camera model, forward and exact inverse, in vectorised numpy.

Forward (``distort``, ``project_points``) follows ``cv2.projectPoints`` term by term for 4, 5, 8
or 12 distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4]]]); the tilted
model (14 coefficients) is refused. The inverse (``undistort_pixels``) starts from
``cv2.undistortPoints`` (converged criteria) and finishes with Newton steps on the forward model,
so a re-distorted ray lands on its pixel to ~1e-9 px; pixels whose ray does not re-project within
``tol_px`` or lie beyond the fold of the distortion (Jacobian determinant <= 0) are flagged
invalid: a real lens sees nothing there either.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["check_dist", "distort", "pixel_grid", "project_points", "undistort_pixels"]


def check_dist(dist: np.ndarray | list | None) -> np.ndarray:
    """Distortion as a float array of 12 (zero-padded); ``dist`` has 0, 4, 5, 8 or 12 entries."""
    d = np.zeros(12) if dist is None else np.asarray(dist, dtype=float).ravel()
    if d.size not in (0, 4, 5, 8, 12):
        raise ValueError(f"dist must have 4, 5, 8 or 12 coefficients, got {d.size}")
    out = np.zeros(12)
    out[: d.size] = d
    return out


def distort(xy: np.ndarray, dist: np.ndarray | list | None) -> np.ndarray:
    """Apply OpenCV's distortion to normalised image coordinates.

    Parameters
    ----------
    xy : (N, 2) ideal normalised coordinates ``(X/Z, Y/Z)``.
    dist : OpenCV distortion coefficients (4, 5, 8 or 12).

    Returns
    -------
    (N, 2) distorted normalised coordinates (multiply by K to get pixels).
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = check_dist(dist)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    return np.stack([xd, yd], axis=-1)


def project_points(
    X: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray, dist: np.ndarray | list | None,
) -> np.ndarray:
    """Project world points to pixels exactly like ``cv2.projectPoints`` (float64).

    Parameters
    ----------
    X : (N, 3) world points.
    R, t : (3, 3), (3,) world-to-camera, ``x_cam = R @ X + t``.
    K : (3, 3) camera matrix; only fx, fy, cx, cy are used (``cv2.projectPoints`` ignores the
        skew ``K[0, 1]``, so do we).
    dist : OpenCV distortion coefficients.

    Returns
    -------
    (N, 2) pixels (OpenCV convention: the top-left pixel's centre is (0, 0)). Points behind the
    camera are projected anyway (as OpenCV does); check ``(R @ X.T).T[:, 2] + t[2] > 0``.
    """
    Xc = np.asarray(X, float) @ np.asarray(R, float).T + np.asarray(t, float).reshape(3)
    xy = Xc[:, :2] / Xc[:, 2:3]
    return normalised_to_pixels(distort(xy, dist), K)


def normalised_to_pixels(xyd: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) distorted normalised coordinates to pixels through fx, fy, cx, cy (no skew)."""
    K = np.asarray(K, float)
    u = K[0, 0] * xyd[..., 0] + K[0, 2]
    v = K[1, 1] * xyd[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def pixel_grid(image_size: tuple[int, int], supersample: int = 1) -> np.ndarray:
    """Sample positions in pixels, (h*s, w*s, 2): s x s samples spread evenly inside each pixel.

    Pixel ``(u, v)`` covers ``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]`` (OpenCV convention), so
    its samples sit at ``u - 0.5 + (k + 0.5) / s`` for ``k = 0..s-1``.
    """
    w, h = int(image_size[0]), int(image_size[1])
    s = int(supersample)
    us = (np.arange(w * s) + 0.5) / s - 0.5
    vs = (np.arange(h * s) + 0.5) / s - 0.5
    uu, vv = np.meshgrid(us, vs)
    return np.stack([uu, vv], axis=-1)


def undistort_pixels(
    uv: np.ndarray, K: np.ndarray, dist: np.ndarray | list | None, *, tol_px: float = 1e-6,
    newton_steps: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact inverse of the forward model: pixels to ideal normalised coordinates.

    Parameters
    ----------
    uv : (N, 2) pixels.
    K, dist : the camera.
    tol_px : a ray is valid when re-distorting it lands within this of its pixel.

    Returns
    -------
    xy : (N, 2) ideal normalised coordinates (ray ``(x, y, 1)`` in the camera frame).
    valid : (N,) bool.
    """
    K = np.asarray(K, float)
    d = check_dist(dist)
    uv = np.asarray(uv, float).reshape(-1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    dist_cv = d if np.any(d[8:]) else d[:8]
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist_cv, criteria=crit).reshape(-1, 2)
    xy = np.where(np.isfinite(xy), xy, 0.0)
    # Target in distorted normalised coordinates (skew ignored, as OpenCV does).
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2]) / K[0, 0]
    target = np.stack([xd, yd], axis=-1)
    h = 1e-7
    det = np.ones(len(uv))
    for _ in range(newton_steps):
        f = distort(xy, d) - target
        jx = (distort(xy + [h, 0], d) - distort(xy - [h, 0], d)) / (2 * h)  # d f / d x, (N, 2)
        jy = (distort(xy + [0, h], d) - distort(xy - [0, h], d)) / (2 * h)
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        safe = np.where(np.abs(det) > 1e-12, det, 1e-12)
        dx = (jy[:, 1] * f[:, 0] - jy[:, 0] * f[:, 1]) / safe
        dy = (-jx[:, 1] * f[:, 0] + jx[:, 0] * f[:, 1]) / safe
        xy = xy - np.stack([dx, dy], axis=-1)
    err_px = np.linalg.norm(normalised_to_pixels(distort(xy, d), K) - uv, axis=1)
    valid = (err_px < tol_px) & (det > 0) & np.all(np.isfinite(xy), axis=1)
    return xy, valid
