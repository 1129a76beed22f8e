"""Small multi-view geometry helpers shared by the extrinsics modules.

Poses are OpenCV's world-to-camera ``R`` (3, 3), ``t`` (3,): ``x_cam = R @ X + t``.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["align_similarity", "centre", "compose_similarity", "essential_ransac",
           "gauge_errors", "relative_pose", "rotation_angle_deg", "triangulate"]


def essential_ransac(xa: np.ndarray, xb: np.ndarray, thresh_n: float
                     ) -> tuple[np.ndarray, np.ndarray] | None:
    """Essential matrix (3, 3) and inlier mask (N,) from normalised points, or None.

    OpenCV's five-point solver raises on degenerate samples (a polynomial with a vanishing
    leading coefficient); such a pair simply has no verified geometry.
    """
    if len(xa) < 5:
        return None
    try:
        E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.RANSAC, prob=0.9999,
                                       threshold=thresh_n)
    except cv2.error:
        return None
    if E is None or mask is None or E.shape[0] < 3:
        return None
    return E[:3], mask.ravel() > 0


def centre(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Camera centre in the world, ``-R.T @ t``."""
    return -R.T @ t


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle (deg) of a rotation matrix."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def relative_pose(Ra, ta, Rb, tb) -> tuple[np.ndarray, np.ndarray]:
    """``R_b_a``, ``t_b_a`` mapping camera a's coordinates into camera b's."""
    R = Rb @ Ra.T
    return R, tb - R @ ta


def triangulate(Rs: np.ndarray, ts: np.ndarray, xy_n: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of one point from V views.

    Parameters
    ----------
    Rs, ts : (V, 3, 3), (V, 3) the views' poses.
    xy_n : (V, 2) normalised observations.
    """
    P = np.concatenate([Rs, ts[:, :, None]], axis=2)  # (V, 3, 4)
    A = np.concatenate([xy_n[:, 0, None] * P[:, 2] - P[:, 0],
                        xy_n[:, 1, None] * P[:, 2] - P[:, 1]])
    _, _, Vt = np.linalg.svd(A)
    X = Vt[-1]
    return X[:3] / X[3]


def triangulate_many(Rs: np.ndarray, ts: np.ndarray, cam: np.ndarray, pt: np.ndarray,
                     xy_n: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """DLT triangulation of every point seen at least twice, batched by view count.

    Returns the points (n_points, 3) and a mask of those triangulated in front of all views.
    """
    order = np.argsort(pt, kind="stable")
    pt_s, cam_s, xy_s = pt[order], cam[order], xy_n[order]
    starts = np.searchsorted(pt_s, np.arange(n_points))
    counts = np.bincount(pt_s, minlength=n_points)
    X = np.zeros((n_points, 3))
    ok = np.zeros(n_points, bool)
    for v in np.unique(counts[counts >= 2]):
        ids = np.flatnonzero(counts == v)
        idx = starts[ids, None] + np.arange(v)[None, :]  # (n, v)
        c, o = cam_s[idx], xy_s[idx]
        P = np.concatenate([Rs[c], ts[c][..., None]], axis=3)  # (n, v, 3, 4)
        A = np.concatenate([o[..., 0, None] * P[:, :, 2] - P[:, :, 0],
                            o[..., 1, None] * P[:, :, 2] - P[:, :, 1]], axis=1)
        _, _, Vt = np.linalg.svd(A)
        H = Vt[:, -1]
        good = np.abs(H[:, 3]) > 1e-12
        Xi = H[:, :3] / np.where(good, H[:, 3], 1.0)[:, None]
        z = np.einsum("nvij,nj->nvi", Rs[c], Xi)[..., 2] + ts[c][..., 2]
        X[ids] = Xi
        ok[ids] = good & np.all(z > 0, axis=1)
    return X, ok


def align_similarity(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True,
                     scale: float | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """``s, R, t`` minimising ``sum |dst - (s R src + t)|^2`` (Umeyama / Kabsch, closed form).

    With ``scale`` given it is used as is (the paper's eq. 12 centroid-distance ratio).
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    if scale is not None:
        s = float(scale)
    elif with_scale:
        s = float(np.trace(np.diag(S) @ D) / np.mean(np.sum(a**2, axis=1)))
    else:
        s = 1.0
    return s, R, md - s * R @ ms


def compose_similarity(s: float, R: np.ndarray, t: np.ndarray, R_cam: np.ndarray,
                       t_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A camera pose after the world is mapped by ``X' = s R X + t``."""
    R_new = R_cam @ R.T
    return R_new, s * t_cam - R_new @ t


def gauge_errors(R_est: np.ndarray, t_est: np.ndarray, R_true: np.ndarray,
                 t_true: np.ndarray) -> dict:
    """Pose errors after the gauge: rig rotation from the orientations, then scale and shift.

    Parameters are (C, 3, 3) and (C, 3) stacks. The rig rotation is the chordal mean of
    ``R_true_i.T @ R_est_i``; scale and shift are the least squares fit of the rotated
    estimated centres to the true ones. Centre errors are relative to the rig's size (the
    largest distance between true centres).
    """
    M = np.einsum("cji,cjk->ik", R_true, R_est)  # sum of R_true.T @ R_est
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    G = U @ D @ Vt  # R_est ~ R_true @ G, i.e. est world = G.T * true world
    rot = np.array([rotation_angle_deg(Rt.T @ Re @ G.T) for Re, Rt in zip(R_est, R_true)])
    c_est = np.einsum("cji,cj->ci", R_est, -t_est) @ G.T  # rotated into the true world
    c_true = np.einsum("cji,cj->ci", R_true, -t_true)
    a, b = c_est - c_est.mean(0), c_true - c_true.mean(0)
    s = float(np.sum(a * b) / np.sum(a * a))
    err = np.linalg.norm(s * a - b, axis=1)
    size = max(float(np.max(np.linalg.norm(c_true[:, None] - c_true[None], axis=2))), 1e-12)
    return {"rot_deg": rot, "centre_rel": err / size, "scale": s, "rig_size": size}
