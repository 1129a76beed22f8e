"""The paper's gauge and error metrics against ground truth.

The estimate lives in the gauge frame: the first camera to observe the object at the origin
with yaw 0 (section 3). :func:`truth_in_gauge` moves ground truth into that frame, which is
the frame the covariances are expressed in, so the 95 % test is meaningful there;
:func:`align_rigid` is the best rigid 2-D fit of estimated to true camera positions, reported
alongside as a gauge-free error.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from track.rop import wrap

__all__ = ["align_rigid", "errors", "truth_in_gauge"]

CHI2_2DOF_95 = 5.991464547107979


def truth_in_gauge(truth: dict, gauge: str) -> dict[str, np.ndarray]:
    """Camera name -> true (x, y, yaw) in the frame where ``gauge`` is at (0, 0, 0)."""
    g = truth["cameras"][gauge]
    c, s = np.cos(g["yaw"]), np.sin(g["yaw"])
    R = np.array([[c, s], [-s, c]])                  # world -> gauge rotation
    out = {}
    for n, p in truth["cameras"].items():
        xy = R @ (np.array([p["x"], p["y"]]) - [g["x"], g["y"]])
        out[n] = np.array([xy[0], xy[1], wrap(p["yaw"] - g["yaw"])])
    return out


def trajectory_in_gauge(truth: dict, gauge: str) -> np.ndarray:
    g = truth["cameras"][gauge]
    c, s = np.cos(g["yaw"]), np.sin(g["yaw"])
    R = np.array([[c, s], [-s, c]])
    return (np.asarray(truth["trajectory"]) - [g["x"], g["y"]]) @ R.T


def align_rigid(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (2, 2), t (2,) minimising |R est + t - ref| (Kabsch/Umeyama without scale)."""
    me, mr = est.mean(0), ref.mean(0)
    U, _, Vt = np.linalg.svd((est - me).T @ (ref - mr))
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, mr - R @ me


def errors(poses: dict[str, tuple[np.ndarray, np.ndarray]], gauge: str, truth: dict
           ) -> dict[str, Any]:
    """Position / yaw errors of every posed camera but the gauge, and 95 %-region coverage."""
    ref = truth_in_gauge(truth, gauge)
    names = [n for n in poses if n != gauge]
    if not names:
        return {"cameras": 0, "rms_m": 0.0, "rms_yaw_deg": 0.0, "inside95": 1.0,
                "rms_aligned_m": 0.0, "per_camera": {}}
    e = np.array([poses[n][0][:2] - ref[n][:2] for n in names])
    eyaw = np.array([wrap(poses[n][0][2] - ref[n][2]) for n in names])
    d2 = np.array([ei @ np.linalg.solve(poses[n][1][:2, :2] + 1e-12 * np.eye(2), ei)
                   for ei, n in zip(e, names)])
    est = np.array([poses[n][0][:2] for n in [*names, gauge]])
    tru = np.array([ref[n][:2] for n in [*names, gauge]])
    R, t = align_rigid(est, tru)
    ea = est @ R.T + t - tru
    return {
        "cameras": len(names),
        "rms_m": float(np.sqrt(np.mean(np.sum(e ** 2, 1)))),
        "rms_yaw_deg": float(np.rad2deg(np.sqrt(np.mean(eyaw ** 2)))),
        "inside95": float(np.mean(d2 <= CHI2_2DOF_95)),
        "rms_aligned_m": float(np.sqrt(np.mean(np.sum(ea ** 2, 1)))),
        "per_camera": {n: {"err_m": float(np.linalg.norm(e[i])), "d2": float(d2[i])}
                       for i, n in enumerate(names)},
    }
