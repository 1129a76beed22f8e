"""The board route: a chessboard, ChArUco board or the LCD pattern seen by several cameras.

1. Per view (camera, frame): the board's pose by PnP with the camera's intrinsics.
2. Pose-graph start: the reference camera is the world; cameras and board poses are added
   breadth-first through frames that two cameras saw at once (rotations averaged by the
   chordal mean over every connecting frame, translations by the median).
3. Joint bundle adjustment over camera and board poses with the board corners' reprojection
   error (full OpenCV distortion), :func:`scipy.optimize.least_squares` with a Jacobian
   sparsity pattern and a robust loss.
4. The board's known size makes the result metric.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from calibrate.extrinsics_file import CameraPose, Extrinsics
from calibrate.intrinsics_file import Intrinsics
from drivers.errors import CalibrationError

__all__ = ["BoardView", "board_extrinsics", "detect_views", "stereo_chessboard_baseline"]


@dataclass
class BoardView:
    """One camera's sight of the board in one frame (``frame``: a shared frame index)."""

    camera: str
    frame: int
    object_xyz: np.ndarray  # (N, 3) on the board, metres (or board units)
    image_xy: np.ndarray    # (N, 2) px


def detect_views(frames: dict[str, list[np.ndarray]], detect: Callable) -> list[BoardView]:
    """Run ``detect(image, name) -> View | None`` (:func:`calibrate.views.detector_for`) on
    every frame; frame ``i`` of every camera is taken at the same moment."""
    out = []
    for cam, imgs in frames.items():
        for i, img in enumerate(imgs):
            v = detect(img, f"{cam}#{i}")
            if v is not None and len(v.object_xyz) >= 6:
                out.append(BoardView(cam, i, np.asarray(v.object_xyz, float),
                                     np.asarray(v.image_xy, float)))
    return out


def _T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.ravel(t)
    return T


def _mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    U, _, Vt = np.linalg.svd(sum(T[:3, :3] for T in Ts))
    R = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return _T(R, np.median([T[:3, 3] for T in Ts], axis=0))


def _pnp(v: BoardView, intr: Intrinsics) -> np.ndarray | None:
    ok, rvec, tvec = cv2.solvePnP(v.object_xyz, v.image_xy, intr.K, intr.dist,
                                  flags=cv2.SOLVEPNP_IPPE if np.allclose(v.object_xyz[:, 2], 0)
                                  else cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(v.object_xyz, v.image_xy, intr.K, intr.dist, rvec, tvec)
    return _T(cv2.Rodrigues(rvec)[0], tvec)


def board_extrinsics(
    views: list[BoardView], intrinsics: dict[str, Intrinsics], *, reference: str | None = None,
    metric: bool = True, loss: str = "huber", loss_scale_px: float = 2.0,
) -> tuple[Extrinsics, dict]:
    """Camera poses from board views; the reference camera (default: the first by name) is
    the world frame. Returns the extrinsics and a report (rms, per-camera views, unlinked)."""
    cams = sorted({v.camera for v in views})
    if len(cams) < 2:
        raise CalibrationError(f"the board was seen by {len(cams)} camera(s); need 2 or more")
    missing = [c for c in cams if c not in intrinsics]
    if missing:
        raise CalibrationError(f"no intrinsics for camera(s) {', '.join(missing)}")
    ref = reference or cams[0]
    if ref not in cams:
        raise CalibrationError(f"reference camera {ref} never saw the board")
    T_cb: dict[tuple[str, int], np.ndarray] = {}
    for v in views:
        T = _pnp(v, intrinsics[v.camera])
        if T is not None:
            T_cb[(v.camera, v.frame)] = T
    # Breadth-first pose graph: T_world_cam for cameras, T_world_board for frames.
    T_wc = {ref: np.eye(4)}
    T_wb: dict[int, np.ndarray] = {}
    while True:
        for (c, f), T in T_cb.items():
            if c in T_wc and f not in T_wb:
                T_wb[f] = T_wc[c] @ T
        cands: dict[str, list[np.ndarray]] = {}
        for (c, f), T in T_cb.items():
            if c not in T_wc and f in T_wb:
                cands.setdefault(c, []).append(T_wb[f] @ np.linalg.inv(T))
        if not cands:
            break
        c = max(cands, key=lambda k: len(cands[k]))
        T_wc[c] = _mean_pose(cands[c])
    unlinked = {c: "shares no frame with the linked cameras" for c in cams if c not in T_wc}
    used = [v for v in views if v.camera in T_wc and v.frame in T_wb
            and (v.camera, v.frame) in T_cb]
    free_cams = [c for c in sorted(T_wc) if c != ref]
    frames = sorted(T_wb)
    ci = {c: i for i, c in enumerate(free_cams)}
    fi = {f: i for i, f in enumerate(frames)}
    nc = 6 * len(free_cams)

    def rt(T_cw: np.ndarray) -> np.ndarray:
        return np.concatenate([cv2.Rodrigues(T_cw[:3, :3])[0].ravel(), T_cw[:3, 3]])

    x0 = np.concatenate([rt(np.linalg.inv(T_wc[c])) for c in free_cams]
                        + [rt(T_wb[f]) for f in frames])
    counts = [len(v.object_xyz) for v in used]
    rows0 = np.concatenate([[0], np.cumsum(counts)]) * 2
    pattern = sp.lil_matrix((int(rows0[-1]), len(x0)), dtype=int)
    for k, v in enumerate(used):
        r = slice(rows0[k], rows0[k + 1])
        if v.camera != ref:
            pattern[r, 6 * ci[v.camera]:6 * ci[v.camera] + 6] = 1
        pattern[r, nc + 6 * fi[v.frame]:nc + 6 * fi[v.frame] + 6] = 1

    def fun(x: np.ndarray) -> np.ndarray:
        out = []
        for v in used:
            if v.camera == ref:
                R_cw, t_cw = np.eye(3), np.zeros(3)
            else:
                p = x[6 * ci[v.camera]:6 * ci[v.camera] + 6]
                R_cw, t_cw = cv2.Rodrigues(p[:3])[0], p[3:]
            b = x[nc + 6 * fi[v.frame]:nc + 6 * fi[v.frame] + 6]
            R_wb = cv2.Rodrigues(b[:3])[0]
            R = R_cw @ R_wb
            t = R_cw @ b[3:] + t_cw
            intr = intrinsics[v.camera]
            proj, _ = cv2.projectPoints(v.object_xyz, cv2.Rodrigues(R)[0], t, intr.K, intr.dist)
            out.append((proj.reshape(-1, 2) - v.image_xy).ravel())
        return np.concatenate(out)

    sol = least_squares(fun, x0, jac_sparsity=pattern.tocsr(), method="trf", loss=loss,
                        f_scale=loss_scale_px, x_scale="jac", xtol=1e-12, ftol=1e-12,
                        max_nfev=200)
    err = np.linalg.norm(sol.fun.reshape(-1, 2), axis=1)
    rms = float(np.sqrt(np.mean(err**2)))
    poses = {ref: CameraPose(np.eye(3), np.zeros(3))}
    for c in free_cams:
        p = sol.x[6 * ci[c]:6 * ci[c] + 6]
        poses[c] = CameraPose(cv2.Rodrigues(p[:3])[0], p[3:].copy())
    per_cam = {}
    for k, v in enumerate(used):
        e = err[rows0[k] // 2:rows0[k + 1] // 2]
        per_cam.setdefault(v.camera, []).append(e)
    report = {"rms_px": rms, "views": len(used), "frames": len(frames), "reference": ref,
              "unlinked": unlinked,
              "per_camera_rms_px": {c: float(np.sqrt(np.mean(np.concatenate(e) ** 2)))
                                    for c, e in per_cam.items()}}
    ext = Extrinsics(poses, "metric" if metric else "relative", rms,
                     {"method": "board", "unlinked": unlinked, "reference": ref})
    return ext, report


def stereo_chessboard_baseline(folder: str | Path, cols: int = 9, rows: int = 6
                               ) -> tuple[np.ndarray, dict]:
    """The OpenCV stereo sample: intrinsics per camera (cv2.calibrateCamera, k1 k2 p1 p2), then
    the board route; returns the right camera's ``t`` in squares (OpenCV's stereo ``T``)."""
    from calibrate.boards import detect_chessboard
    from calibrate.targets import ChessboardTarget

    target = ChessboardTarget(cols, rows, 1.0)
    folder = Path(folder)
    frames: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    for lf in sorted(folder.glob("left*.jpg")):
        rf = folder / lf.name.replace("left", "right")
        if rf.exists():
            frames["left"].append(cv2.imread(str(lf), cv2.IMREAD_GRAYSCALE))
            frames["right"].append(cv2.imread(str(rf), cv2.IMREAD_GRAYSCALE))
    views = []
    for cam, imgs in frames.items():
        for i, img in enumerate(imgs):
            r = detect_chessboard(img, target)
            if r is not None:
                views.append(BoardView(cam, i, r[0], r[1]))
    intr = {}
    for cam in frames:
        vs = [v for v in views if v.camera == cam]
        h, w = frames[cam][0].shape
        _, K, dist, _, _ = cv2.calibrateCamera(
            [v.object_xyz.astype(np.float32) for v in vs],
            [v.image_xy.astype(np.float32) for v in vs], (w, h), None, None,
            flags=cv2.CALIB_FIX_K3)
        intr[cam] = Intrinsics(cam, (w, h), K, dist.ravel()[:4])
    ext, report = board_extrinsics(views, intr, reference="left", loss="linear")
    return ext.cameras["right"].t_cam_world, report
