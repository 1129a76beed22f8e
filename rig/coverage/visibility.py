"""The visibility table g^n(alpha, beta, p) of Hörster & Lienhart eq. 34, vectorised.

Geometry (design section 3, paper eqs. 19-30): with ``X_c = Ry(beta) @ Rx(alpha) @ R0 @ (X - c)``
a camera sees X when ``0 < z_c <= range``, ``|x_c| <= tan(hfov/2) z_c`` and
``|y_c| <= tan(vfov/2) z_c`` (and, beyond the paper, when no obstacle box blocks the line of
sight).

The table is stored compactly for the solvers: points that the same set of (camera, pose) pairs
sees are merged into one *class* whose weight is the sum of its points' weights (exact for every
objective here: coverage depends on a point only through that set; sets are compared by two
independent 64-bit random signatures, a false merge needs both to collide, p < 1e-28), and the
class that no pose sees is dropped (it only counts in the total).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from rig.coverage.angles import covered_rule, pair_counts, rays_meet_angle
from rig.coverage.instance import CoverageInstance
from rig.coverage.occlusion import inside_any, line_of_sight

__all__ = [
    "TICKS_PER_TURN", "VisibilityTable", "build_table", "fov_from_intrinsics",
    "in_view", "pose_rotation", "range_from_resolution", "rot_x", "rot_y", "sample_angles",
]

TICKS_PER_TURN = 4096           # Dynamixel X series: 4096 ticks per turn
TICK_DEG = 360.0 / TICKS_PER_TURN


def rot_x(alpha_rad: float) -> np.ndarray:
    """The paper's tilt rotation Rx(alpha), eq. 23 (3, 3)."""
    ca, sa = np.cos(alpha_rad), np.sin(alpha_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, ca, sa], [0.0, -sa, ca]])


def rot_y(beta_rad: float) -> np.ndarray:
    """The paper's pan rotation Ry(beta), eq. 24 (3, 3)."""
    cb, sb = np.cos(beta_rad), np.sin(beta_rad)
    return np.array([[cb, 0.0, -sb], [0.0, 1.0, 0.0], [sb, 0.0, cb]])


def pose_rotation(R0: np.ndarray, pan_rad: float, tilt_rad: float) -> np.ndarray:
    """(3, 3) world-to-camera rotation ``Ry(pan) @ Rx(tilt) @ R0`` of design section 3."""
    return rot_y(pan_rad) @ rot_x(tilt_rad) @ R0


def in_view(D: np.ndarray, R: np.ndarray, tan_h: float, tan_v: float,
            range_m: float) -> np.ndarray:
    """(P,) bool: offsets ``D = X - c`` (P, 3) inside the pyramid of rotation R (3, 3)."""
    cols = _Offsets(D)
    mask = np.zeros(D.shape[0], dtype=bool)
    mask[visible_indices(cols, R, tan_h, tan_v, range_m)] = True
    return mask


class _Offsets:
    """Offsets X - c split into contiguous columns, with their lengths."""

    def __init__(self, D: np.ndarray) -> None:
        self.x = np.ascontiguousarray(D[:, 0])
        self.y = np.ascontiguousarray(D[:, 1])
        self.z = np.ascontiguousarray(D[:, 2])
        self.norm = np.sqrt(self.x * self.x + self.y * self.y + self.z * self.z)


def visible_indices(D: _Offsets, R: np.ndarray, tan_h: float, tan_v: float,
                    range_m: float) -> np.ndarray:
    """Indices of the offsets inside the pyramid of rotation R (3, 3).

    Inside the pyramid ``|X_c|^2 <= z_c^2 (1 + tan_h^2 + tan_v^2)``, so depth is computed first
    and x_c, y_c only where ``z_c`` passes that cone test (with a margin: it only skips work);
    every value is computed elementwise exactly as in the full test.
    """
    z = R[2, 0] * D.x + R[2, 1] * D.y + R[2, 2] * D.z
    cos_cone = (1.0 - 1e-6) / np.sqrt(1.0 + tan_h * tan_h + tan_v * tan_v)
    idx = np.flatnonzero((z > 0) & (z <= range_m) & (z >= cos_cone * D.norm - 1e-9))
    dx, dy, dz, zs = D.x[idx], D.y[idx], D.z[idx], z[idx]
    x = R[0, 0] * dx + R[0, 1] * dy + R[0, 2] * dz
    y = R[1, 0] * dx + R[1, 1] * dy + R[1, 2] * dz
    return idx[(np.abs(x) <= tan_h * zs) & (np.abs(y) <= tan_v * zs)]


def fov_from_intrinsics(K: np.ndarray, image_size: tuple[int, int]) -> tuple[float, float]:
    """(hfov_rad, vfov_rad) of the largest centred pyramid inside the image.

    The pyramid of design section 3 is symmetric about the optical axis; with the principal
    point off centre the half-angle is the smaller of the two sides, measured to the outer edges
    of the border pixels (pixel centres at 0 .. w-1, so edges at -0.5 and w - 0.5). Lens
    distortion is ignored (it bends the border by a few pixels at most for the lenses we use).
    """
    K = np.asarray(K, dtype=float)
    w, h = image_size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    half_h = min(np.arctan((cx + 0.5) / fx), np.arctan((w - 0.5 - cx) / fx))
    half_v = min(np.arctan((cy + 0.5) / fy), np.arctan((h - 0.5 - cy) / fy))
    if half_h <= 0 or half_v <= 0:
        raise ValueError(f"principal point ({cx:g}, {cy:g}) lies outside the {w}x{h} image")
    return 2.0 * float(half_h), 2.0 * float(half_v)


def range_from_resolution(K: np.ndarray, px_per_cm2: float) -> float:
    """Metres at which one pixel covers 1/f_s cm^2 of a surface parallel to the image plane.

    At depth z a pixel spans z/fx by z/fy metres, i.e. 1e4 z^2 / (fx fy) cm^2; requiring at most
    1/f_s cm^2 (the paper's sampling frequency f_s, pixels per cm^2) gives
    ``z <= sqrt(fx fy / (1e4 f_s))``.
    """
    K = np.asarray(K, dtype=float)
    if not px_per_cm2 > 0:
        raise ValueError(f"sampling frequency must be positive, got {px_per_cm2}")
    return float(np.sqrt(K[0, 0] * K[1, 1] / (1e4 * px_per_cm2)))


def sample_angles(lo_deg: float, hi_deg: float, n: int) -> np.ndarray:
    """(n',) degrees: n evenly spaced angles in [lo, hi], snapped to servo ticks, deduplicated.

    A servo cannot hold an angle between two ticks, so samples finer than 360/4096 deg collapse
    onto the same tick; snapping inward keeps every sample within the joint limits.
    """
    if n < 1 or hi_deg < lo_deg:
        raise ValueError(f"need n >= 1 and hi >= lo, got n={n}, [{lo_deg}, {hi_deg}]")
    raw = np.array([(lo_deg + hi_deg) / 2.0]) if n == 1 else np.linspace(lo_deg, hi_deg, n)
    ticks = np.round(raw / TICK_DEG)
    ticks = np.clip(ticks, np.ceil(lo_deg / TICK_DEG - 1e-9), np.floor(hi_deg / TICK_DEG + 1e-9))
    return np.unique(ticks) * TICK_DEG


@dataclass
class VisibilityTable:
    """Which pose of which camera sees which point class (the solvers' view of an instance).

    Attributes
    ----------
    names : camera names, in instance order.
    pan_deg, tilt_deg : per camera, (K_n,) angles of its poses (instance values, exactly).
    offsets : (N + 1,) camera n owns rows offsets[n]:offsets[n+1] of ``A``.
    A : (K, J) CSR, float64 ones: row = (camera, pose), column = point class it sees.
    weights : (J,) class weights; counts : (J,) points per class.
    point_class : (P,) class of each point, -1 if no pose sees it or it is inside an obstacle.
    point_weights : (P,) weights; excluded : (P,) bool, inside an obstacle (not in the total).
    total_weight, total_count : of the points that count.
    min_cameras : M.
    min_ray_angle_deg : the optional angle constraint (:mod:`rig.coverage.angles`), else None.
    pairs : (E, 2) camera index pairs (a < b), with the angle only.
    good : (J, E) CSR 0/1, the pair's rays at the class meet the angle; with the angle only.
    """

    names: list[str]
    pan_deg: list[np.ndarray]
    tilt_deg: list[np.ndarray]
    offsets: np.ndarray
    A: sp.csr_matrix
    weights: np.ndarray
    counts: np.ndarray
    point_class: np.ndarray
    point_weights: np.ndarray
    excluded: np.ndarray
    total_weight: float
    total_count: int
    min_cameras: int
    min_ray_angle_deg: float | None = None
    pairs: np.ndarray | None = None
    good: sp.csr_matrix | None = None

    @property
    def n_cameras(self) -> int:
        return len(self.names)

    def n_poses(self, n: int) -> int:
        return int(self.offsets[n + 1] - self.offsets[n])

    def block(self, n: int) -> sp.csr_matrix:
        """(K_n, J) rows of camera n."""
        return self.A[self.offsets[n]:self.offsets[n + 1]]

    def counts_of(self, choice: np.ndarray) -> np.ndarray:
        """(J,) how many cameras see each class when camera n takes pose ``choice[n]``."""
        rows = self.offsets[:-1] + np.asarray(choice)
        return np.asarray(self.A[rows].sum(axis=0)).ravel()

    def sees(self, choice: np.ndarray) -> np.ndarray:
        """(N, J) bool: camera n at pose ``choice[n]`` sees the class."""
        rows = self.A[self.offsets[:-1] + np.asarray(choice)]
        return rows.toarray() > 0

    def covered_mask(self, choice: np.ndarray) -> np.ndarray:
        """(J,) bool: the class counts as covered (M-fold, and the angle when set)."""
        cnt = self.counts_of(choice)
        if self.good is None:
            return cnt >= self.min_cameras
        return covered_rule(cnt, pair_counts(self, self.sees(choice)), self.min_cameras)

    def value(self, choice: np.ndarray) -> float:
        """Covered weight of a choice (one local pose index per camera)."""
        return float(self.weights[self.covered_mask(choice)].sum())

    def covered_count(self, choice: np.ndarray) -> int:
        return int(self.counts[self.covered_mask(choice)].sum())


def _poses(pan_deg: np.ndarray, tilt_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pans = pan_deg[np.sort(np.unique(pan_deg, return_index=True)[1])]
    tilts = tilt_deg[np.sort(np.unique(tilt_deg, return_index=True)[1])]
    P, T = np.meshgrid(pans, tilts, indexing="ij")
    return P.ravel(), T.ravel()


def build_table(instance: CoverageInstance,
                progress: Callable[[int, int], None] | None = None) -> VisibilityTable:
    """Evaluate every pose of every camera on every point (design section 3, with occlusion).

    ``progress(done, total)`` is called after each camera.
    """
    pts = np.asarray(instance.grid(), dtype=float)
    P = pts.shape[0]
    w = (np.ones(P) if instance.weights is None
         else np.asarray(instance.weights, dtype=float))
    excluded = inside_any(pts, instance.obstacles)
    keep = np.flatnonzero(~excluded)
    kp = pts[keep]
    names = list(instance.cameras)
    rows: list[np.ndarray] = []
    pan_deg: list[np.ndarray] = []
    tilt_deg: list[np.ndarray] = []
    # Two independent 64-bit sums of random words over the poses that see a point: points with
    # equal signatures are merged (a collision needs 128 random bits to agree: p < 1e-28).
    rng = np.random.default_rng(12345)
    h1 = np.zeros(kp.shape[0], dtype=np.uint64)
    h2 = np.zeros(kp.shape[0], dtype=np.uint64)
    for i, name in enumerate(names):
        cam = instance.cameras[name]
        pd, td = _poses(np.asarray(cam.pan_deg, float), np.asarray(cam.tilt_deg, float))
        pan_deg.append(pd)
        tilt_deg.append(td)
        tan_h, tan_v = np.tan(cam.hfov_rad / 2), np.tan(cam.vfov_rad / 2)
        D_all = kp - cam.position
        # The pyramid reaches at most range * sqrt(1 + tan_h^2 + tan_v^2) from its apex: a
        # generous superset filter (it never changes the result, only skips work).
        reach2 = cam.range_m ** 2 * (1 + tan_h ** 2 + tan_v ** 2) * (1 + 1e-6) + 1e-9
        cand = np.flatnonzero(np.einsum("ij,ij->i", D_all, D_all) <= reach2)
        if instance.obstacles and cand.size:
            cand = cand[line_of_sight(cam.position, kp[cand], instance.obstacles)]
        D = _Offsets(D_all[cand])
        r1 = rng.integers(0, 2 ** 63, size=pd.size, dtype=np.uint64) * np.uint64(2) + 1
        r2 = rng.integers(0, 2 ** 63, size=pd.size, dtype=np.uint64) * np.uint64(2) + 1
        for k in range(pd.size):
            R = pose_rotation(cam.R0, np.deg2rad(pd[k]), np.deg2rad(td[k]))
            idx = cand[visible_indices(D, R, tan_h, tan_v, cam.range_m)].astype(np.int32)
            rows.append(idx)
            h1[idx] += r1[k]
            h2[idx] += r2[k]
        if progress is not None:
            progress(i + 1, len(names))
    offsets = np.concatenate([[0], np.cumsum([p.size for p in pan_deg])]).astype(np.int64)
    seen = np.zeros(kp.shape[0], dtype=bool)
    for r in rows:
        seen[r] = True
    angle = getattr(instance, "min_ray_angle_deg", None)
    good_pts: list[np.ndarray] = []
    pairs = None
    if angle is not None:
        pairs, good_pts = _good_pairs(instance, names, kp, rows, offsets, angle, rng, h1, h2)
    point_cls_keep, reps = _classes(h1, h2, seen)
    # Keep one entry per class in each row (all members of a class share their rows).
    is_rep = np.zeros(kp.shape[0], dtype=bool)
    is_rep[reps] = True
    cols = []
    for r in rows:
        cols.append(np.sort(point_cls_keep[r[is_rep[r]]]).astype(np.int32))
    indptr = np.concatenate([[0], np.cumsum([c.size for c in cols])]).astype(np.int64)
    indices = np.concatenate(cols) if cols else np.zeros(0, np.int32)
    J = reps.size
    A = sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(len(rows), J))
    wk = w[keep]
    mask = point_cls_keep >= 0
    weights = np.bincount(point_cls_keep[mask], weights=wk[mask], minlength=J)
    counts = np.bincount(point_cls_keep[mask], minlength=J).astype(np.int64)
    point_class = np.full(P, -1, dtype=np.int64)
    point_class[keep] = point_cls_keep
    good = None
    if pairs is not None:
        # every member of a class has the same good pairs (they are in its signature)
        gi = [point_cls_keep[g[is_rep[g]]] for g in good_pts]
        ge = [np.full(c.size, e, np.int64) for e, c in enumerate(gi)]
        gi_all = np.concatenate(gi) if gi else np.zeros(0, np.int64)
        ge_all = np.concatenate(ge) if ge else np.zeros(0, np.int64)
        good = sp.csr_matrix((np.ones(gi_all.size), (gi_all, ge_all)),
                             shape=(J, pairs.shape[0]))
    return VisibilityTable(
        names=names, pan_deg=pan_deg, tilt_deg=tilt_deg, offsets=offsets, A=A,
        weights=weights, counts=counts, point_class=point_class, point_weights=w,
        excluded=excluded, total_weight=float(wk.sum()), total_count=int(keep.size),
        min_cameras=int(instance.min_cameras),
        min_ray_angle_deg=None if angle is None else float(angle), pairs=pairs, good=good)


def _good_pairs(instance: CoverageInstance, names: list[str], kp: np.ndarray,
                rows: list[np.ndarray], offsets: np.ndarray, angle_deg: float,
                rng: np.random.Generator, h1: np.ndarray, h2: np.ndarray,
                ) -> tuple[np.ndarray, list[np.ndarray]]:
    """(E, 2) camera pairs and, per pair, the points both can see whose rays meet the angle.

    Each good (pair, point) adds the pair's random words to the point's signature (in place),
    so that points with the same poses but different good pairs fall into different classes.
    """
    N = len(names)
    can_see = np.zeros((N, kp.shape[0]), dtype=bool)
    for n in range(N):
        for r in rows[offsets[n]:offsets[n + 1]]:
            can_see[n, r] = True
    pairs = np.array([(a, b) for a in range(N) for b in range(a + 1, N)],
                     dtype=np.int64).reshape(-1, 2)
    good_pts = []
    for a, b in pairs:
        cand = np.flatnonzero(can_see[a] & can_see[b])
        X = kp[cand]
        ok = rays_meet_angle(X - instance.cameras[names[a]].position,
                             X - instance.cameras[names[b]].position, angle_deg)
        idx = cand[ok]
        h1[idx] += rng.integers(0, 2 ** 63, dtype=np.uint64) * np.uint64(2) + np.uint64(1)
        h2[idx] += rng.integers(0, 2 ** 63, dtype=np.uint64) * np.uint64(2) + np.uint64(1)
        good_pts.append(idx)
    return pairs, good_pts


def _classes(h1: np.ndarray, h2: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group points by signature (h1, h2); points no pose sees get class -1.

    Returns (P,) class per point and (J,) one representative point per class.
    """
    P = h1.size
    cls = np.full(P, -1, dtype=np.int64)
    idx = np.flatnonzero(seen)
    if idx.size == 0:
        return cls, np.zeros(0, np.int64)
    order = np.lexsort((h2[idx], h1[idx]))
    s1, s2 = h1[idx][order], h2[idx][order]
    new = np.ones(idx.size, dtype=bool)
    new[1:] = (s1[1:] != s1[:-1]) | (s2[1:] != s2[:-1])
    cls[idx[order]] = np.cumsum(new) - 1
    return cls, idx[order][new]
