"""Sparse bundle adjustment over camera poses and 3-D points (paper eq. 18).

Observations are undistorted, *normalised* image coordinates (``K^-1 x``, paper eq. 6), so the
intrinsics (and the distortion) are removed once, up front; each residual is multiplied by the
camera's focal length so that it is in pixels and a robust loss can use a pixel scale.

Cameras are ``rvec`` (Rodrigues, OpenCV's ``R_cam_world``) and ``t_cam_world``. The Jacobian is
analytic and sparse (each residual touches six camera and three point parameters) and is handed
to :func:`scipy.optimize.least_squares` as a ``scipy.sparse`` matrix with the trust-region
reflective method and LSMR, which is what makes hundreds of cameras and 10^5 points tractable.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from drivers.errors import SolverError

__all__ = ["BundleResult", "bundle_adjust", "project_normalised", "residuals_px",
           "jacobian", "rodrigues_batch"]


def rodrigues_batch(rvecs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrices (C, 3, 3) and their derivatives dR/drvec (C, 3, 3, 3) (k first)."""
    C = len(rvecs)
    R = np.empty((C, 3, 3))
    dR = np.empty((C, 3, 3, 3))
    for c in range(C):
        Rc, jac = cv2.Rodrigues(np.asarray(rvecs[c], float).reshape(3, 1))
        R[c] = Rc
        dR[c] = jac.reshape(3, 3, 3)  # jac[k] is dR/drvec_k, row-major
    return R, dR


def project_normalised(rvecs: np.ndarray, tvecs: np.ndarray, points: np.ndarray,
                       cam: np.ndarray, pt: np.ndarray) -> np.ndarray:
    """Normalised projections (M, 2) of ``points[pt]`` in cameras ``cam``."""
    R, _ = rodrigues_batch(rvecs)
    Xc = np.einsum("mij,mj->mi", R[cam], points[pt]) + tvecs[cam]
    return Xc[:, :2] / Xc[:, 2:3]


def residuals_px(rvecs, tvecs, points, cam, pt, xy_n, focal_px) -> np.ndarray:
    """Per-observation reprojection residual (M, 2) in pixels (normalised error x focal)."""
    return (project_normalised(rvecs, tvecs, points, cam, pt) - xy_n) * focal_px[cam, None]


class _Layout:
    """Parameter vector = [6 per free camera (rvec, t), 3 per point]."""

    def __init__(self, n_cams: int, n_points: int, fixed: np.ndarray):
        self.n_cams, self.n_points = n_cams, n_points
        self.free = np.ones(n_cams, bool)
        self.free[fixed] = False
        self.cam_slot = np.full(n_cams, -1)
        self.cam_slot[self.free] = np.arange(int(self.free.sum()))
        self.n_cam_params = 6 * int(self.free.sum())
        self.size = self.n_cam_params + 3 * n_points

    def pack(self, rvecs, tvecs, points) -> np.ndarray:
        cams = np.hstack([rvecs, tvecs])[self.free].ravel()
        return np.concatenate([cams, points.ravel()])

    def unpack(self, x, rvecs0, tvecs0):
        rvecs, tvecs = rvecs0.copy(), tvecs0.copy()
        cams = x[:self.n_cam_params].reshape(-1, 6)
        rvecs[self.free], tvecs[self.free] = cams[:, :3], cams[:, 3:]
        return rvecs, tvecs, x[self.n_cam_params:].reshape(-1, 3)


def jacobian(rvecs, tvecs, points, cam, pt, focal_px, layout: _Layout) -> sp.csr_matrix:
    """Analytic sparse Jacobian (2M, n_params) of :func:`residuals_px`."""
    R, dR = rodrigues_batch(rvecs)
    Rm, X = R[cam], points[pt]
    Xc = np.einsum("mij,mj->mi", Rm, X) + tvecs[cam]
    z = Xc[:, 2]
    f = focal_px[cam]
    # d(residual)/d(Xc): (M, 2, 3)
    dp = np.zeros((len(cam), 2, 3))
    dp[:, 0, 0] = f / z
    dp[:, 1, 1] = f / z
    dp[:, 0, 2] = -f * Xc[:, 0] / z**2
    dp[:, 1, 2] = -f * Xc[:, 1] / z**2
    dXc_dw = np.einsum("mkij,mj->mik", dR[cam], X)  # (M, 3, 3): column k = dR/dw_k @ X
    J_w = dp @ dXc_dw
    J_t = dp
    J_X = dp @ Rm
    M = len(cam)
    rows2 = np.arange(2 * M).reshape(M, 2)
    data, rows, cols = [], [], []
    slot = layout.cam_slot[cam]
    free = slot >= 0
    if free.any():
        c0 = 6 * slot[free]
        cam_cols = c0[:, None] + np.arange(6)[None, :]  # (Mf, 6)
        Jc = np.concatenate([J_w[free], J_t[free]], axis=2)  # (Mf, 2, 6)
        data.append(Jc.ravel())
        rows.append(np.repeat(rows2[free], 6, axis=1).ravel())
        cols.append(np.tile(cam_cols, (1, 2)).reshape(-1, 2, 6).ravel())
    p_cols = layout.n_cam_params + 3 * pt[:, None] + np.arange(3)[None, :]
    data.append(J_X.ravel())
    rows.append(np.repeat(rows2, 3, axis=1).ravel())
    cols.append(np.tile(p_cols, (1, 2)).reshape(-1, 2, 3).ravel())
    return sp.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(2 * M, layout.size))


@dataclass
class BundleResult:
    rvecs: np.ndarray        # (C, 3)
    tvecs: np.ndarray        # (C, 3)
    points: np.ndarray       # (P, 3)
    inliers: np.ndarray      # (M,) bool: observations kept after outlier rejection
    residual_px: np.ndarray  # (M,) reprojection error norm of every observation
    rms_px: float            # over the inliers
    iterations: int


def bundle_adjust(
    rvecs: np.ndarray, tvecs: np.ndarray, points: np.ndarray,
    cam: np.ndarray, pt: np.ndarray, xy_n: np.ndarray, focal_px: np.ndarray, *,
    fixed_cameras: tuple[int, ...] = (0,), loss: str = "huber", loss_scale_px: float = 1.0,
    outlier_px: float | None = 3.0, rounds: int = 2, max_nfev: int = 60,
) -> BundleResult:
    """Minimise the robust reprojection error over all free camera poses and all points.

    Parameters
    ----------
    rvecs, tvecs : (C, 3) initial camera poses (world-to-camera).
    points : (P, 3) initial points.
    cam, pt : (M,) camera and point index of each observation.
    xy_n : (M, 2) undistorted normalised observations.
    focal_px : (C,) a focal length per camera, to express residuals in pixels.
    fixed_cameras : cameras held fixed (the gauge's rotation and translation).
    loss, loss_scale_px : :func:`scipy.optimize.least_squares` robust loss and its scale.
    outlier_px : after each round observations with a larger error are dropped (None: keep).
    rounds : solve / reject rounds.
    """
    rvecs = np.asarray(rvecs, float).reshape(-1, 3)
    tvecs = np.asarray(tvecs, float).reshape(-1, 3)
    points = np.asarray(points, float).reshape(-1, 3)
    cam, pt = np.asarray(cam, int), np.asarray(pt, int)
    focal_px = np.asarray(focal_px, float)
    layout = _Layout(len(rvecs), len(points), np.asarray(fixed_cameras, int))
    keep = np.ones(len(cam), bool)
    x = layout.pack(rvecs, tvecs, points)
    nfev = 0
    for _ in range(max(1, rounds)):
        c, p, o = cam[keep], pt[keep], xy_n[keep]

        def fun(x, c=c, p=p, o=o):
            r, t, X = layout.unpack(x, rvecs, tvecs)
            return residuals_px(r, t, X, c, p, o, focal_px).ravel()

        def jac(x, c=c, p=p):
            r, t, X = layout.unpack(x, rvecs, tvecs)
            return jacobian(r, t, X, c, p, focal_px, layout)

        try:
            sol = least_squares(fun, x, jac=jac, method="trf", loss=loss,
                                f_scale=loss_scale_px, x_scale="jac", tr_solver="lsmr",
                                max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise SolverError(f"bundle adjustment failed: {exc}") from exc
        if not np.all(np.isfinite(sol.x)):
            raise SolverError("bundle adjustment diverged (non-finite parameters)")
        x, nfev = sol.x, nfev + sol.nfev
        r, t, X = layout.unpack(x, rvecs, tvecs)
        err = np.linalg.norm(residuals_px(r, t, X, cam, pt, xy_n, focal_px), axis=1)
        if outlier_px is None:
            break
        new_keep = err < outlier_px
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    r, t, X = layout.unpack(x, rvecs, tvecs)
    err = np.linalg.norm(residuals_px(r, t, X, cam, pt, xy_n, focal_px), axis=1)
    inl = keep if outlier_px is None else err < outlier_px
    rms = float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else float("nan")
    return BundleResult(r, t, X, inl, err, rms, nfev)
