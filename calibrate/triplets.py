"""Camera triplets: chosen by shared correspondences, reconstructed, checked (paper §2.4.1).

A triplet is the basic building block of the hierarchical registration. It is reconstructed as
a calibrated three-view problem: the essential matrix of its best-matched pair, triangulation,
PnP for the third camera, then a bundle adjustment over the three cameras and every track two
of them see. It is then checked:

- reprojection: the triplet's RMS error must stay below ``max_rms_px``;
- cycle consistency: each pair's own essential-matrix rotation must agree with the rotation the
  triplet implies (``max_cycle_deg``), so one wrong pairwise geometry cannot hide in a triplet
  (the bound is loose because a narrow-baseline essential matrix alone is off by degrees; the
  tight cycle check is between triplets, in :mod:`calibrate.registration`);
- enough three-view points (``min_points``).

A triplet that fails is kept with ``ok=False`` and the reason, so callers can report it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np

from calibrate.bundle import bundle_adjust
from calibrate.multiview import essential_ransac, rotation_angle_deg, triangulate_many
from calibrate.tracks import Tracks

__all__ = ["Triplet", "choose_triplets", "pair_counts", "reconstruct_triplet"]


@dataclass
class Triplet:
    """A reconstruction of a few cameras (a triplet, or a registered group of them).

    ``cams`` are global camera indices; ``R`` (k, 3, 3), ``t`` (k, 3) their poses in this
    reconstruction's own frame; ``track_ids`` (P,) and ``X`` (P, 3) its points.
    """

    cams: list[int]
    R: np.ndarray
    t: np.ndarray
    track_ids: np.ndarray
    X: np.ndarray
    rms_px: float = float("nan")
    ok: bool = True
    reason: str = ""

    def pose(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        i = self.cams.index(cam)
        return self.R[i], self.t[i]


def pair_counts(tracks: Tracks) -> dict[tuple[int, int], int]:
    """Number of tracks each camera pair shares, for pairs sharing any."""
    order = np.lexsort((tracks.cam, tracks.track))
    tr, cm = tracks.track[order], tracks.cam[order]
    counts: dict[tuple[int, int], int] = {}
    starts = np.flatnonzero(np.r_[True, tr[1:] != tr[:-1]])
    ends = np.r_[starts[1:], len(tr)]
    for s, e in zip(starts, ends):
        if e - s < 2:
            continue
        for a, b in itertools.combinations(cm[s:e].tolist(), 2):
            counts[(a, b)] = counts.get((a, b), 0) + 1
    return counts


def choose_triplets(tracks: Tracks, *, min_pair: int = 30, min_triple: int = 20,
                    per_camera: int = 3) -> list[tuple[tuple[int, int, int], int]]:
    """Triplets of cameras sharing at least ``min_triple`` three-view tracks, best first.

    Only triplets whose three pairs each share ``min_pair`` tracks are counted, and each camera
    keeps its ``per_camera`` best triplets (so a dense rig does not yield O(n^3) of them).
    """
    pairs = {p for p, n in pair_counts(tracks).items() if n >= min_pair}
    nbrs: dict[int, set[int]] = {}
    for a, b in pairs:
        nbrs.setdefault(a, set()).add(b)
        nbrs.setdefault(b, set()).add(a)
    cands = set()
    for a, nb in nbrs.items():
        for b, c in itertools.combinations(sorted(nb), 2):
            if (min(b, c), max(b, c)) in pairs:
                cands.add(tuple(sorted((a, b, c))))
    scored = []
    for tri in cands:
        n3 = int(np.sum(tracks.views_of(list(tri)) == 3))
        if n3 >= min_triple:
            scored.append((tri, n3))
    scored.sort(key=lambda s: (-s[1], s[0]))
    kept, uses = [], {}
    rest = []
    for tri, n3 in scored:
        if any(uses.get(c, 0) < per_camera for c in tri):
            kept.append((tri, n3))
            for c in tri:
                uses[c] = uses.get(c, 0) + 1
        else:
            rest.append((tri, n3))
    # Registration needs chains of triplets sharing two cameras: add the best left-out
    # triplets that join two such chains (the per-camera budget can cut a rig in two).
    comp = list(range(len(kept)))

    def root(i: int) -> int:
        while comp[i] != i:
            i = comp[i]
        return i

    for i in range(len(kept)):
        for j in range(i):
            if len(set(kept[i][0]) & set(kept[j][0])) >= 2:
                comp[root(i)] = root(j)
    for tri, n3 in rest:
        linked = {root(i) for i, (k, _) in enumerate(kept) if len(set(tri) & set(k)) >= 2}
        if len(linked) >= 2:
            kept.append((tri, n3))
            comp.append(len(comp))
            for r in linked:
                comp[r] = len(comp) - 1
    return kept


def _essential(xa: np.ndarray, xb: np.ndarray, thresh_n: float):
    """Relative pose b<-a from normalised correspondences, with its inlier mask."""
    res = essential_ransac(xa, xb, thresh_n)
    if res is None:
        return None
    E, inl = res
    mask = inl.astype(np.uint8).reshape(-1, 1) * 255
    try:
        n, R, t, mask2 = cv2.recoverPose(E, xa, xb, np.eye(3), mask=mask.copy())
    except cv2.error:
        return None
    if n < 8:
        return None
    return R, t.ravel(), mask2.ravel() > 0


def _obs(tracks: Tracks, cams: list[int]):
    """Observations of ``cams`` restricted to tracks at least two of them see."""
    sel = np.isin(tracks.cam, cams)
    views = np.bincount(tracks.track[sel], minlength=tracks.n_tracks)
    sel &= views[tracks.track] >= 2
    local = {c: i for i, c in enumerate(cams)}
    cam_l = np.array([local[c] for c in tracks.cam[sel]], int)
    ids, pt_l = np.unique(tracks.track[sel], return_inverse=True)
    return cam_l, pt_l, tracks.xy_n[sel], ids


def reconstruct_triplet(
    tracks: Tracks, tri: tuple[int, int, int], *, thresh_px: float = 1.0,
    max_rms_px: float = 1.0, max_cycle_deg: float = 5.0, min_points: int = 20,
) -> Triplet:
    """Calibrated three-view reconstruction of cameras ``tri`` with its consistency checks."""
    cams = list(tri)
    f = float(np.mean(tracks.focal_px[cams]))
    thresh_n = thresh_px / f
    cam_l, pt_l, xy, ids = _obs(tracks, cams)
    n_pts = len(ids)
    # Per-point normalised coordinates in each camera (nan where unseen).
    table = np.full((3, n_pts, 2), np.nan)
    table[cam_l, pt_l] = xy
    seen = ~np.isnan(table[..., 0])
    fail = Triplet(cams, np.zeros((3, 3, 3)), np.zeros((3, 3)), ids[:0], np.zeros((0, 3)),
                   ok=False)
    rel = {}
    for i, j in ((0, 1), (0, 2), (1, 2)):
        both = seen[i] & seen[j]
        if both.sum() < max(8, min_points):
            fail.reason = f"pair {tracks.cameras[cams[i]]}-{tracks.cameras[cams[j]]} shares " \
                          f"only {int(both.sum())} points"
            return fail
        e = _essential(table[i, both], table[j, both], thresh_n)
        if e is None:
            fail.reason = f"no essential matrix for {tracks.cameras[cams[i]]}-" \
                          f"{tracks.cameras[cams[j]]}"
            return fail
        rel[(i, j)] = (e, int(both.sum()))
    (i0, j0) = max(rel, key=lambda k: rel[k][1])
    k0 = 3 - i0 - j0
    R_ij, t_ij, _ = rel[(i0, j0)][0]
    R = np.zeros((3, 3, 3))
    t = np.zeros((3, 3))
    R[i0], R[j0], t[j0] = np.eye(3), R_ij, t_ij
    base = (cam_l == i0) | (cam_l == j0)
    X, good = triangulate_many(R, t, cam_l[base], pt_l[base], xy[base], n_pts)
    two = seen[i0] & seen[j0] & good
    use = two & seen[k0]
    if use.sum() < 6:
        fail.reason = "too few points for the third camera's PnP"
        return fail
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        X[use], table[k0, use], np.eye(3), None, reprojectionError=3 * thresh_n,
        confidence=0.9999, flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < 6:
        fail.reason = "PnP of the third camera failed"
        return fail
    R[k0] = cv2.Rodrigues(rvec)[0]
    t[k0] = tvec.ravel()
    X, good = triangulate_many(R, t, cam_l, pt_l, xy, n_pts)
    keep = good[pt_l]
    remap = -np.ones(n_pts, int)
    remap[good] = np.arange(int(good.sum()))
    rv = np.array([cv2.Rodrigues(Ri)[0].ravel() for Ri in R])
    ba = bundle_adjust(rv, t, X[good], cam_l[keep], remap[pt_l[keep]], xy[keep],
                       tracks.focal_px[cams], fixed_cameras=(i0,), loss_scale_px=thresh_px,
                       outlier_px=3 * thresh_px)
    Rb = np.array([cv2.Rodrigues(r)[0] for r in ba.rvecs])
    # Scale gauge: unit baseline between the base pair.
    c = -np.einsum("kji,kj->ki", Rb, ba.tvecs)
    s = 1.0 / max(np.linalg.norm(c[j0] - c[i0]), 1e-12)
    inl_pts = np.zeros(int(good.sum()), bool)
    inl_pts[remap[pt_l[keep]][ba.inliers]] = True
    out = Triplet(cams, Rb, ba.tvecs * s, ids[good][inl_pts], ba.points[inl_pts] * s, ba.rms_px)
    n3 = int(np.sum(seen.all(axis=0)[good][inl_pts]))
    worst = 0.0
    for (i, j), ((R_e, _, _), _) in rel.items():
        worst = max(worst, rotation_angle_deg(R_e.T @ Rb[j] @ Rb[i].T))
    names = "-".join(tracks.cameras[c] for c in cams)
    if not ba.rms_px <= max_rms_px:
        out.ok, out.reason = False, f"triplet {names}: RMS {ba.rms_px:.2f} px > {max_rms_px}"
    elif worst > max_cycle_deg:
        out.ok, out.reason = False, (f"triplet {names}: pairwise rotations disagree by "
                                     f"{worst:.2f} deg > {max_cycle_deg}")
    elif n3 < min_points:
        out.ok, out.reason = False, f"triplet {names}: only {n3} consistent three-view points"
    return out


def two_view(tracks: Tracks, a: int, b: int, *, thresh_px: float = 1.0
             ) -> tuple[np.ndarray, np.ndarray] | None:
    """Relative pose of cameras ``a``, ``b`` alone (essential matrix, then a two-view bundle
    adjustment): ``R_b_a`` and the unit baseline direction in camera a. None when too weak.

    The independent opinion that settles a dispute between two triplets about this pair.
    """
    cam_l, pt_l, xy, ids = _obs(tracks, [a, b])
    if len(ids) < 15:
        return None
    table = np.full((2, len(ids), 2), np.nan)
    table[cam_l, pt_l] = xy
    f = float(np.mean(tracks.focal_px[[a, b]]))
    e = _essential(table[0], table[1], thresh_px / f)
    if e is None:
        return None
    R = np.stack([np.eye(3), e[0]])
    t = np.stack([np.zeros(3), e[1]])
    X, good = triangulate_many(R, t, cam_l, pt_l, xy, len(ids))
    keep = good[pt_l]
    remap = -np.ones(len(ids), int)
    remap[good] = np.arange(int(good.sum()))
    rv = np.array([cv2.Rodrigues(Ri)[0].ravel() for Ri in R])
    ba = bundle_adjust(rv, t, X[good], cam_l[keep], remap[pt_l[keep]], xy[keep],
                       tracks.focal_px[[a, b]], fixed_cameras=(0,), loss_scale_px=thresh_px,
                       outlier_px=3 * thresh_px)
    Rb = cv2.Rodrigues(ba.rvecs[1])[0]
    c_b = -Rb.T @ ba.tvecs[1]
    return Rb, c_b / max(np.linalg.norm(c_b), 1e-12)
