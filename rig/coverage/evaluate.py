"""Independent evaluator: the coverage design section 3 gives for one pose per camera.

Written apart from the solvers on purpose (no table, no point classes, no pre-filters, its own
occlusion test): a plan's claimed coverage is checked against this.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from drivers.errors import FormatError
from rig.coverage.instance import CoverageInstance

__all__ = ["evaluate", "evaluate_plan", "vision_graph_components"]


def _sees(inst_cam, pan_deg: float, tilt_deg: float, X: np.ndarray) -> np.ndarray:
    a, b = np.deg2rad(tilt_deg), np.deg2rad(pan_deg)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), np.sin(a)], [0.0, -np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0.0, -np.sin(b)], [0.0, 1.0, 0.0], [np.sin(b), 0.0, np.cos(b)]])
    R = Ry @ Rx @ inst_cam.R0
    D = X - inst_cam.position
    xc = R[0, 0] * D[:, 0] + R[0, 1] * D[:, 1] + R[0, 2] * D[:, 2]
    yc = R[1, 0] * D[:, 0] + R[1, 1] * D[:, 1] + R[1, 2] * D[:, 2]
    zc = R[2, 0] * D[:, 0] + R[2, 1] * D[:, 1] + R[2, 2] * D[:, 2]
    th, tv = np.tan(inst_cam.hfov_rad / 2), np.tan(inst_cam.vfov_rad / 2)
    return (zc > 0) & (zc <= inst_cam.range_m) & (np.abs(xc) <= th * zc) & (np.abs(yc) <= tv * zc)


def _blocked(c: np.ndarray, X: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(P,) the open segment c -> X passes through the open box (lo, hi)."""
    t0 = np.zeros(X.shape[0])
    t1 = np.ones(X.shape[0])
    for k in range(3):
        d = X[:, k] - c[k]
        par = d == 0
        inside = lo[k] < c[k] < hi[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (lo[k] - c[k]) / d
            tb = (hi[k] - c[k]) / d
        enter = np.where(par, -np.inf if inside else np.inf, np.minimum(ta, tb))
        leave = np.where(par, np.inf if inside else -np.inf, np.maximum(ta, tb))
        t0 = np.maximum(t0, enter)
        t1 = np.minimum(t1, leave)
    return t0 < t1


def _good_angle(Da: np.ndarray, Db: np.ndarray, min_angle_deg: float) -> np.ndarray:
    """(P,) the rays Da, Db (P, 3) differ by a .. 180 - a degrees: |cos theta| <= cos a.

    The arithmetic is the one :mod:`rig.coverage.angles` documents (component sums in x, y, z
    order, no arccos), so that a ray pair exactly at the limit is decided alike.
    """
    cos_a = np.cos(np.deg2rad(min_angle_deg))
    ax, ay, az = Da[:, 0], Da[:, 1], Da[:, 2]
    bx, by, bz = Db[:, 0], Db[:, 1], Db[:, 2]
    dot = ax * bx + ay * by + az * bz
    na = np.sqrt(ax * ax + ay * ay + az * az)
    nb = np.sqrt(bx * bx + by * by + bz * bz)
    return np.abs(dot) <= cos_a * (na * nb)


def evaluate(inst: CoverageInstance, poses: Mapping[str, tuple[float, float]]) -> dict:
    """Coverage of ``poses`` (camera -> (pan_deg, tilt_deg)); every camera needs a pose.

    With ``inst.min_ray_angle_deg`` = a, a point also needs two of the cameras that see it
    whose rays to it (from the camera centres) differ by a .. 180 - a degrees.

    Returns ``{"coverage", "covered", "total", "covered_weight", "total_weight", "seen_by",
    "covered_points"}``, ``seen_by`` (P,) the number of cameras that see each point (0 for
    excluded points), ``covered_points`` (P,) bool, the point counts as covered.
    """
    X = inst.grid()
    w = np.ones(X.shape[0]) if inst.weights is None else np.asarray(inst.weights, float)
    counts = np.zeros(X.shape[0], dtype=np.int64)
    valid = np.ones(X.shape[0], dtype=bool)
    for lo, hi in inst.obstacles:
        valid &= ~np.all((lo < X) & (hi > X), axis=1)
    masks = []
    for name, cam in inst.cameras.items():
        if name not in poses:
            raise FormatError(f"no pose for camera {name!r}")
        pan, tilt = poses[name]
        sees = _sees(cam, pan, tilt, X)
        for lo, hi in inst.obstacles:
            sees &= ~_blocked(cam.position, X, lo, hi)
        counts += sees & valid
        masks.append(sees & valid)
    covered = valid & (counts >= inst.min_cameras)
    angle = getattr(inst, "min_ray_angle_deg", None)
    if angle is not None:
        cams = list(inst.cameras.values())
        pair_seen = np.zeros(X.shape[0], dtype=bool)
        for a in range(len(cams)):
            for b in range(a + 1, len(cams)):
                both = np.flatnonzero(masks[a] & masks[b] & ~pair_seen)
                ok = _good_angle(X[both] - cams[a].position, X[both] - cams[b].position, angle)
                pair_seen[both[ok]] = True
        covered &= pair_seen
    tw = float(w[valid].sum())
    cw = float(w[covered].sum())
    return {"coverage": cw / tw if tw > 0 else 0.0, "covered": int(covered.sum()),
            "total": int(valid.sum()), "covered_weight": cw, "total_weight": tw,
            "seen_by": np.where(valid, counts, 0), "covered_points": covered}


def vision_graph_components(inst: CoverageInstance, poses: Mapping[str, tuple[float, float]],
                            min_overlap: int) -> int:
    """Connected components of the graph "cameras n, m see >= min_overlap points in common"."""
    X = inst.grid()
    valid = np.ones(X.shape[0], dtype=bool)
    for lo, hi in inst.obstacles:
        valid &= ~np.all((lo < X) & (hi > X), axis=1)
    names = list(inst.cameras)
    masks = []
    for name in names:
        cam = inst.cameras[name]
        sees = _sees(cam, *poses[name], X) & valid
        for lo, hi in inst.obstacles:
            sees &= ~_blocked(cam.position, X, lo, hi)
        masks.append(sees)
    parent = list(range(len(names)))

    def find(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            if int((masks[a] & masks[b]).sum()) >= min_overlap:
                parent[find(a)] = find(b)
    return len({find(a) for a in range(len(names))})


def evaluate_plan(inst: CoverageInstance, plan: Mapping) -> dict:
    """:func:`evaluate` on a plan document's ``poses``."""
    poses = {n: (float(p["pan_deg"]), float(p["tilt_deg"])) for n, p in plan["poses"].items()}
    return evaluate(inst, poses)
