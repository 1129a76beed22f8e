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

__all__ = ["BundleResult", "bundle_adjust", "jacobian", "jacobian_blocks", "project_normalised",
           "residuals_px", "rodrigues_batch"]


def _mv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product ``A[..., i, j] v[..., j]`` (matmul beats einsum here)."""
    return (A @ v[..., None])[..., 0]


def _tm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Batched ``A.T @ B``."""
    return A.transpose(0, 2, 1) @ B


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
    Xc = _mv(R[cam], points[pt]) + tvecs[cam]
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


def jacobian_blocks(rvecs, tvecs, points, cam, pt, focal_px):
    """Per-observation Jacobian blocks of :func:`residuals_px`.

    Returns (M, 2, 6) with respect to the observing camera's (rvec, t) and (M, 2, 3) with
    respect to the point.
    """
    R, dR = rodrigues_batch(rvecs)
    Rm, X = R[cam], points[pt]
    Xc = _mv(Rm, X) + tvecs[cam]
    z = Xc[:, 2]
    f = focal_px[cam]
    dp = np.zeros((len(cam), 2, 3))
    dp[:, 0, 0] = f / z
    dp[:, 1, 1] = f / z
    dp[:, 0, 2] = -f * Xc[:, 0] / z**2
    dp[:, 1, 2] = -f * Xc[:, 1] / z**2
    dXc_dw = _mv(dR[cam], X[:, None, :]).transpose(0, 2, 1)  # column k = dR/drvec_k @ X
    return np.concatenate([dp @ dXc_dw, dp], axis=2), dp @ Rm


def jacobian(rvecs, tvecs, points, cam, pt, focal_px, layout: _Layout) -> sp.csr_matrix:
    """Analytic sparse Jacobian (2M, n_params) of :func:`residuals_px` (free cameras only)."""
    Jc, J_X = jacobian_blocks(rvecs, tvecs, points, cam, pt, focal_px)
    M = len(cam)
    rows2 = np.arange(2 * M).reshape(M, 2)
    data, rows, cols = [], [], []
    slot = layout.cam_slot[cam]
    free = slot >= 0
    if free.any():
        cam_cols = 6 * slot[free][:, None] + np.arange(6)[None, :]  # (Mf, 6)
        data.append(Jc[free].ravel())
        rows.append(np.repeat(rows2[free], 6, axis=1).ravel())
        cols.append(np.tile(cam_cols, (1, 2)).ravel())
    p_cols = layout.n_cam_params + 3 * pt[:, None] + np.arange(3)[None, :]
    data.append(J_X.ravel())
    rows.append(np.repeat(rows2, 3, axis=1).ravel())
    cols.append(np.tile(p_cols, (1, 2)).ravel())
    return sp.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(2 * M, layout.size))


def _summer(index: np.ndarray, n: int) -> sp.csr_matrix:
    """(n, M) indicator: ``_summer(idx, n) @ a`` sums rows of ``a`` by ``idx``."""
    return sp.csr_matrix((np.ones(len(index)), (index, np.arange(len(index)))),
                         shape=(n, len(index)))


@dataclass
class BundleResult:
    rvecs: np.ndarray        # (C, 3)
    tvecs: np.ndarray        # (C, 3)
    points: np.ndarray       # (P, 3)
    inliers: np.ndarray      # (M,) bool: observations kept after outlier rejection
    residual_px: np.ndarray  # (M,) reprojection error norm of every observation
    rms_px: float            # over the inliers
    iterations: int


def _robust_weights(err: np.ndarray, loss: str, scale: float) -> np.ndarray:
    """IRLS weights of scipy's losses applied to an observation's squared error norm."""
    z = (err / scale) ** 2
    if loss == "linear":
        return np.ones_like(z)
    if loss == "huber":
        return np.where(z <= 1, 1.0, 1.0 / np.sqrt(np.maximum(z, 1e-300)))
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1 + z)
    if loss == "cauchy":
        return 1.0 / (1 + z)
    raise ValueError(f"unknown loss {loss!r}")


def _robust_cost(err: np.ndarray, loss: str, scale: float) -> float:
    z = (err / scale) ** 2
    rho = {"linear": lambda z: z,
           "huber": lambda z: np.where(z <= 1, z, 2 * np.sqrt(z) - 1),
           "soft_l1": lambda z: 2 * (np.sqrt(1 + z) - 1),
           "cauchy": np.log1p}[loss](z)
    return float(0.5 * scale**2 * np.sum(rho))


def _schur_lm(rvecs, tvecs, points, cam, pt, xy_n, focal_px, layout: _Layout, loss, scale,
              max_iter: int) -> tuple[np.ndarray, int]:
    """Levenberg-Marquardt on the reduced camera system (Schur complement of the points).

    The robust loss enters by iteratively reweighted least squares. Returns the parameters.
    """
    x = layout.pack(rvecs, tvecs, points)
    Cf, P = int(layout.free.sum()), layout.n_points
    slot = layout.cam_slot[cam]
    free = slot >= 0
    by_cam = _summer(slot[free], Cf)
    by_pt = _summer(pt, P)
    # Observation pairs (m, m') of one point, both in free cameras: the Schur fill-in.
    fo = np.flatnonzero(free)
    order = fo[np.argsort(pt[fo], kind="stable")]
    cnt = np.bincount(pt[order], minlength=P)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    pa, pb = [], []
    for k in np.unique(cnt[cnt > 0]):
        ids = order[start[cnt == k][:, None] + np.arange(k)[None, :]]  # (n, k)
        pa.append(np.repeat(ids, k, axis=1).ravel())
        pb.append(np.tile(ids, (1, k)).ravel())
    pa = np.concatenate(pa) if pa else np.zeros(0, int)
    pb = np.concatenate(pb) if pb else np.zeros(0, int)
    by_pair = _summer(slot[pa] * Cf + slot[pb], Cf * Cf)

    def cost_of(x):
        r, t, X = layout.unpack(x, rvecs, tvecs)
        e = residuals_px(r, t, X, cam, pt, xy_n, focal_px)
        return e, _robust_cost(np.linalg.norm(e, axis=1), loss, scale)

    e, cost = cost_of(x)
    lam, rel, n_iter = 1e-3, 1.0, 0
    eye3, eye6 = np.eye(3), np.eye(6 * Cf)
    for _ in range(max_iter):
        n_iter += 1
        r, t, X = layout.unpack(x, rvecs, tvecs)
        Jc, Jp = jacobian_blocks(r, t, X, cam, pt, focal_px)
        w = _robust_weights(np.linalg.norm(e, axis=1), loss, scale)[:, None, None]
        wJc, wJp = w * Jc, w * Jp
        U = (by_cam @ _tm(wJc[free], Jc[free]).reshape(-1, 36))
        U = U.reshape(Cf, 6, 6)
        V = (by_pt @ _tm(wJp, Jp).reshape(-1, 9)).reshape(P, 3, 3)
        Wm = _tm(wJc, Jp)  # (M, 6, 3)
        gc = by_cam @ _mv(wJc[free].transpose(0, 2, 1), e[free])
        gp = by_pt @ _mv(wJp.transpose(0, 2, 1), e)
        improved = False
        for _ in range(10):
            Vd = V + lam * np.einsum("pii->pi", V)[:, :, None] * eye3 + 1e-12 * eye3
            Vinv = np.linalg.inv(Vd)
            Y = Wm @ Vinv[pt]  # (M, 6, 3)
            if Cf:
                fill = by_pair @ (Y[pa] @ Wm[pb].transpose(0, 2, 1)).reshape(-1, 36)
                S = (-fill.reshape(Cf, Cf, 6, 6)).transpose(0, 2, 1, 3).reshape(6 * Cf, 6 * Cf)
                Ud = U + lam * np.einsum("cii->ci", U)[:, :, None] * np.eye(6)
                for c in range(Cf):
                    S[6 * c:6 * c + 6, 6 * c:6 * c + 6] += Ud[c]
                S += 1e-12 * eye6
                rhs = (-gc + by_cam @ _mv(Y[free], gp[pt[free]])).ravel()
                try:
                    dc = np.linalg.solve(S, rhs).reshape(Cf, 6)
                except np.linalg.LinAlgError:
                    lam *= 10
                    continue
                back = np.zeros((len(cam), 3))
                back[free] = _mv(Wm[free].transpose(0, 2, 1), dc[slot[free]])
                dp = -_mv(Vinv, gp + by_pt @ back)
                step = np.concatenate([dc.ravel(), dp.ravel()])
            else:
                step = -_mv(Vinv, gp).ravel()
            x_new = x + step
            e_new, cost_new = cost_of(x_new)
            if np.isfinite(cost_new) and cost_new < cost:
                rel = (cost - cost_new) / max(cost, 1e-300)
                x, e, cost = x_new, e_new, cost_new
                lam = max(lam / 3, 1e-9)
                improved = True
                break
            lam *= 8
        if not improved or rel < 1e-9:
            break
    return x, n_iter


def bundle_adjust(
    rvecs: np.ndarray, tvecs: np.ndarray, points: np.ndarray,
    cam: np.ndarray, pt: np.ndarray, xy_n: np.ndarray, focal_px: np.ndarray, *,
    fixed_cameras: tuple[int, ...] = (0,), loss: str = "huber", loss_scale_px: float = 1.0,
    outlier_px: float | None = 3.0, rounds: int = 2, max_iter: int = 50,
    solver: str = "schur",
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
    loss, loss_scale_px : robust loss (scipy's names: linear, huber, soft_l1, cauchy), scale.
    outlier_px : after each round observations with a larger error are dropped (None: keep).
    rounds : solve / reject rounds.
    solver : ``"schur"`` (Levenberg-Marquardt on the reduced camera system; the default) or
        ``"scipy"`` (:func:`scipy.optimize.least_squares`, trust-region reflective with LSMR
        on the analytic sparse Jacobian). Both minimise the same robust cost; on narrow
        baselines least_squares' inexact LSMR steps crawl along the rotation-translation
        valley (measured: 100 evaluations still 0.7 deg off where the Schur solver reaches
        the 0.02 deg of the optimum in ~10 iterations), hence the default.
    """
    rvecs = np.asarray(rvecs, float).reshape(-1, 3)
    tvecs = np.asarray(tvecs, float).reshape(-1, 3)
    points = np.asarray(points, float).reshape(-1, 3)
    cam, pt = np.asarray(cam, int), np.asarray(pt, int)
    xy_n = np.asarray(xy_n, float).reshape(-1, 2)
    focal_px = np.asarray(focal_px, float)
    if solver not in ("schur", "scipy"):
        raise ValueError(f"solver must be 'schur' or 'scipy', got {solver!r}")
    layout = _Layout(len(rvecs), len(points), np.asarray(fixed_cameras, int))
    keep = np.ones(len(cam), bool)
    x = layout.pack(rvecs, tvecs, points)
    n_iter = 0
    for _ in range(max(1, rounds)):
        c, p, o = cam[keep], pt[keep], xy_n[keep]
        r0, t0, X0 = layout.unpack(x, rvecs, tvecs)
        try:
            if solver == "schur":
                x, k = _schur_lm(r0, t0, X0, c, p, o, focal_px, layout, loss, loss_scale_px,
                                 max_iter)
            else:
                x, k = _scipy(x, rvecs, tvecs, c, p, o, focal_px, layout, loss,
                              loss_scale_px, max_iter)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise SolverError(f"bundle adjustment failed: {exc}") from exc
        if not np.all(np.isfinite(x)):
            raise SolverError("bundle adjustment diverged (non-finite parameters)")
        n_iter += k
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
    return BundleResult(r, t, X, inl, err, rms, n_iter)


def _scipy(x, rvecs, tvecs, c, p, o, focal_px, layout, loss, scale, max_iter):
    def fun(x):
        r, t, X = layout.unpack(x, rvecs, tvecs)
        return residuals_px(r, t, X, c, p, o, focal_px).ravel()

    def jac(x):
        r, t, X = layout.unpack(x, rvecs, tvecs)
        return jacobian(r, t, X, c, p, focal_px, layout)

    sol = least_squares(fun, x, jac=jac, method="trf", loss=loss, f_scale=scale,
                        x_scale="jac", tr_solver="lsmr", max_nfev=max_iter * 4,
                        xtol=1e-10, ftol=1e-10)
    return sol.x, sol.nfev
