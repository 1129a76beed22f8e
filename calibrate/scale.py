"""Metric scale for relative extrinsics (paper §3: a known pattern seen by two cameras).

The scene route recovers the rig up to a similarity. A board (or the LCD pattern) of known size
seen at once by two or more calibrated cameras fixes the scale: its corners are triangulated
in the relative frame and their distances compared with the known ones. A known distance
between two camera centres (a measured baseline) does the same.
"""

from __future__ import annotations

import numpy as np

from calibrate.extrinsics_file import CameraPose, Extrinsics
from calibrate.intrinsics_file import Intrinsics
from calibrate.multiview import triangulate
from calibrate.tracks import normalise
from drivers.errors import CalibrationError

__all__ = ["apply_scale", "scale_from_baseline", "scale_from_pattern"]


def apply_scale(ext: Extrinsics, s: float) -> Extrinsics:
    """The extrinsics with the world scaled by ``s`` (centres and ``t`` times ``s``), metric."""
    cams = {n: CameraPose(p.R_cam_world.copy(), s * p.t_cam_world) for n, p in ext.cameras.items()}
    extra = dict(ext.extra)
    extra["scale_factor"] = float(s)
    return Extrinsics(cams, "metric", ext.rms_px, extra)


def scale_from_baseline(ext: Extrinsics, cam_a: str, cam_b: str, distance_m: float) -> float:
    """The factor making the distance between the centres of ``cam_a`` and ``cam_b``
    ``distance_m``."""
    for c in (cam_a, cam_b):
        if c not in ext.cameras:
            raise CalibrationError(f"camera {c} is not in the extrinsics")
    d = np.linalg.norm(ext.cameras[cam_a].centre_world - ext.cameras[cam_b].centre_world)
    if not d > 1e-12:
        raise CalibrationError(f"cameras {cam_a} and {cam_b} are at the same place")
    return float(distance_m / d)


def scale_from_pattern(ext: Extrinsics, intrinsics: dict[str, Intrinsics],
                       sightings: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[float, dict]:
    """Scale factor from one moment's sightings of a known-size pattern.

    Parameters
    ----------
    ext : relative extrinsics.
    intrinsics : per camera.
    sightings : camera -> (object_xyz (N, 3) pattern points in metres, image_xy (N, 2) px);
        points are matched across cameras by their object coordinates.

    Returns the factor (median over point pairs of known / triangulated distance) and a report
    with its spread.
    """
    cams = [c for c in sightings if c in ext.cameras]
    if len(cams) < 2:
        raise CalibrationError(f"the pattern was seen by {len(cams)} posed camera(s); need 2")
    keyed: dict[tuple, dict[str, np.ndarray]] = {}
    obj: dict[tuple, np.ndarray] = {}
    for c in cams:
        o, xy = sightings[c]
        xn = normalise(np.asarray(xy, float), intrinsics[c].K, intrinsics[c].dist)
        for p, x in zip(np.asarray(o, float), xn):
            k = tuple(np.round(p, 6))
            keyed.setdefault(k, {})[c] = x
            obj[k] = p
    pts, truth = [], []
    for k, seen in keyed.items():
        if len(seen) < 2:
            continue
        Rs = np.array([ext.cameras[c].R_cam_world for c in seen])
        ts = np.array([ext.cameras[c].t_cam_world for c in seen])
        pts.append(triangulate(Rs, ts, np.array(list(seen.values()))))
        truth.append(obj[k])
    if len(pts) < 2:
        raise CalibrationError("fewer than two pattern points were seen by two cameras")
    P, Q = np.array(pts), np.array(truth)
    i, j = np.triu_indices(len(P), 1)
    d_est = np.linalg.norm(P[i] - P[j], axis=1)
    d_true = np.linalg.norm(Q[i] - Q[j], axis=1)
    far = d_true > 0.5 * d_true.max()  # long distances: least sensitive to pixel noise
    ratio = d_true[far] / np.maximum(d_est[far], 1e-12)
    s = float(np.median(ratio))
    return s, {"points": len(P), "spread_pct": float(100 * np.std(ratio) / s)}
