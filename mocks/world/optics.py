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

__all__ = ["check_dist", "distort", "distort_jacobian", "normalised_to_pixels", "pixel_grid",
           "project_points", "undistort_pixels"]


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


def distort_jacobian(
    xy: np.ndarray, dist: np.ndarray | list | None,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`distort` and its Jacobian, for Newton's method.

    Returns
    -------
    xyd : (N, 2) distorted normalised coordinates.
    (dxd_dx, dxd_dy, dyd_dx, dyd_dy) : four (N,) arrays.
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = check_dist(dist)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    num = 1 + k1 * r2 + k2 * r4 + k3 * r4 * r2
    den = 1 + k4 * r2 + k5 * r4 + k6 * r4 * r2
    radial = num / den
    # d radial / d r2, then the chain rule through d r2 / dx = 2x, d r2 / dy = 2y.
    drad = ((k1 + 2 * k2 * r2 + 3 * k3 * r4) * den - num * (k4 + 2 * k5 * r2 + 3 * k6 * r4)) \
        / (den * den)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    gx = 2 * drad * x
    gy = 2 * drad * y
    sx = 2 * s1 + 4 * s2 * r2
    sy = 2 * s3 + 4 * s4 * r2
    a = radial + x * gx + 2 * p1 * y + 6 * p2 * x + sx * x
    b = x * gy + 2 * p1 * x + 2 * p2 * y + sx * y
    c = y * gx + 2 * p1 * x + 2 * p2 * y + sy * x
    e = radial + y * gy + 6 * p1 * y + 2 * p2 * x + sy * y
    return np.stack([xd, yd], axis=-1), (a, b, c, e)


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
    newton_steps: int = 8,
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
    # In chunks: small temporaries stay in cache and avoid page-fault storms.
    chunk = 1 << 16
    if len(uv) > chunk:
        parts = [_undistort(uv[i:i + chunk], K, d, tol_px, newton_steps)
                 for i in range(0, len(uv), chunk)]
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
    return _undistort(uv, K, d, tol_px, newton_steps)


def _undistort(uv: np.ndarray, K: np.ndarray, d: np.ndarray, tol_px: float,
               newton_steps: int) -> tuple[np.ndarray, np.ndarray]:
    # A few fixed iterations of OpenCV's own inverse get close; Newton on the exact forward
    # model then converges quadratically. Only the not-yet-converged points are iterated.
    crit = (cv2.TERM_CRITERIA_COUNT, 8, 0.0)
    dist_cv = d if np.any(d[8:]) else d[:8]
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist_cv, criteria=crit).reshape(-1, 2)
    xy = np.where(np.isfinite(xy), xy, 0.0)
    # Target in distorted normalised coordinates (skew ignored, as OpenCV does).
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2]) / K[0, 0]
    target = np.stack([xd, yd], axis=-1)
    det = np.ones(len(uv))
    active = np.arange(len(uv))
    stop = 1e-3 * tol_px / max(K[0, 0], K[1, 1])
    for _ in range(newton_steps):
        f, (a, b, c, e) = distort_jacobian(xy[active], d)   # J = [[a, b], [c, e]]
        f -= target[active]
        det_a = a * e - b * c
        det[active] = det_a
        safe = np.where(np.abs(det_a) > 1e-12, det_a, 1e-12)
        xy[active, 0] -= (e * f[:, 0] - b * f[:, 1]) / safe
        xy[active, 1] -= (a * f[:, 1] - c * f[:, 0]) / safe
        active = active[np.abs(f).max(axis=1) > stop]
        if active.size == 0:
            break
    err_px = np.linalg.norm(normalised_to_pixels(distort(xy, d), K) - uv, axis=1)
    valid = (err_px < tol_px) & (det > 0) & np.all(np.isfinite(xy), axis=1)
    return xy, valid
