"""How wrong a camera model is where it matters: in pixels, across the whole image.

For pixels on a grid over the image, the true model's ray is projected through the estimated
model; the distance to the pixel is the model error. A small rotation of the camera frame is
fitted first (mrcal's "projection difference" idea): the extrinsics of any real use absorb it,
so a model that only differs by such a rotation is as good as the true one.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

__all__ = ["ModelError", "model_error", "unproject"]


@dataclass
class ModelError:
    """``mean_px``, ``max_px``, the (rows, cols) error map ``error_px`` at pixels ``grid_xy``
    (rows, cols, 2), and the fitted rotation ``rvec`` (3,) in radians."""

    mean_px: float
    max_px: float
    error_px: np.ndarray
    grid_xy: np.ndarray
    rvec: np.ndarray


def unproject(xy: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Unit rays (N, 3) of pixels (N, 2) under an OpenCV model (iterative, to 1e-10 px)."""
    pts = np.asarray(xy, np.float64).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    n = cv2.undistortPoints(pts, K, np.asarray(dist, np.float64), R=None, P=None,
                            criteria=crit).reshape(-1, 2)
    rays = np.column_stack([n, np.ones(len(n))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def model_error(K_true: np.ndarray, dist_true: np.ndarray, K_est: np.ndarray,
                dist_est: np.ndarray, image_size: tuple[int, int], *,
                grid: tuple[int, int] = (32, 24), fit_rotation: bool = True) -> ModelError:
    """The model error of ``(K_est, dist_est)`` against the true model (see module docstring).

    ``grid`` (cols, rows) pixels span the image from pixel centre 0 to ``w - 1`` / ``h - 1``.
    """
    w, h = image_size
    gx, gy = np.meshgrid(np.linspace(0, w - 1, grid[0]), np.linspace(0, h - 1, grid[1]))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    rays = unproject(xy, K_true, dist_true)
    # Keep only pixels the true model really maps back to (its unprojection converged).
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K_true,
                                np.asarray(dist_true, np.float64))
    valid = np.linalg.norm(back.reshape(-1, 2) - xy, axis=1) < 1e-6
    d_est = np.asarray(dist_est, np.float64)

    def resid(rvec: np.ndarray) -> np.ndarray:
        p, _ = cv2.projectPoints(rays[valid], rvec, np.zeros(3), K_est, d_est)
        return (p.reshape(-1, 2) - xy[valid]).ravel()

    rvec = np.zeros(3)
    if fit_rotation:
        rvec = least_squares(resid, rvec, x_scale=1e-3, xtol=1e-14, ftol=1e-14).x
    p, _ = cv2.projectPoints(rays, rvec, np.zeros(3), K_est, d_est)
    err = np.linalg.norm(p.reshape(-1, 2) - xy, axis=1)
    err[~valid] = np.nan
    err_map = err.reshape(grid[1], grid[0])
    return ModelError(float(np.nanmean(err)), float(np.nanmax(err)), err_map,
                      xy.reshape(grid[1], grid[0], 2), rvec)
