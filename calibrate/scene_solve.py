"""From multi-view tracks to camera poses: triplets, registration, final bundle adjustment.

This is the geometric half of the scene route (paper §2.4.1); :mod:`calibrate.scene_features`
is the image half that produces the :class:`~calibrate.tracks.Tracks`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibrate.bundle import bundle_adjust
from calibrate.multiview import triangulate_many
from calibrate.registration import Thresholds, register_all
from calibrate.tracks import Tracks
from calibrate.triplets import (
    Triplet,
    choose_triplets,
    pair_counts,
    reconstruct_triplet,
    two_view,
)
from drivers.errors import CalibrationError

__all__ = ["SceneSolution", "solve_tracks"]


@dataclass
class SceneSolution:
    """Poses (world-to-camera) of the linked cameras in a common relative frame."""

    poses: dict[str, tuple[np.ndarray, np.ndarray]]
    points: np.ndarray            # (P, 3) the bundle-adjusted points
    track_ids: np.ndarray         # (P,) their track ids
    rms_px: float
    unlinked: dict[str, str] = field(default_factory=dict)   # camera -> why
    rejected: list[tuple[list[str], str]] = field(default_factory=list)  # triplets left out
    residuals: dict = field(default_factory=dict)  # "cam", "track", "err_px" per observation
    log: list[str] = field(default_factory=list)


def _ba(rec: Triplet, tracks: Tracks, *, outlier_px: float = 3.0, fixed=(0,),
        loss_scale_px: float = 1.0) -> tuple[Triplet, dict]:
    """Bundle adjustment of ``rec`` over every track two or more of its cameras see."""
    cams = rec.cams
    pos = {c: i for i, c in enumerate(cams)}
    sel = np.isin(tracks.cam, cams)
    cnt = np.bincount(tracks.track[sel], minlength=tracks.n_tracks)
    sel &= cnt[tracks.track] >= 2
    cl = np.array([pos[c] for c in tracks.cam[sel]], int)
    ids, pl = np.unique(tracks.track[sel], return_inverse=True)
    xy = tracks.xy_n[sel]
    X, ok = triangulate_many(rec.R, rec.t, cl, pl, xy, len(ids))
    # Prefer the registered structure where it exists (better than one more DLT).
    _, ia, ib = np.intersect1d(ids, rec.track_ids, return_indices=True)
    X[ia], ok[ia] = rec.X[ib], True
    use = ok[pl]
    remap = -np.ones(len(ids), int)
    remap[ok] = np.arange(int(ok.sum()))
    rv = np.array([cv2.Rodrigues(R)[0].ravel() for R in rec.R])
    ba = bundle_adjust(rv, rec.t, X[ok], cl[use], remap[pl[use]], xy[use],
                       tracks.focal_px[cams], fixed_cameras=fixed, outlier_px=outlier_px,
                       loss_scale_px=loss_scale_px)
    R = np.array([cv2.Rodrigues(r)[0] for r in ba.rvecs])
    inl_pts = np.zeros(int(ok.sum()), bool)
    inl_pts[remap[pl[use]][ba.inliers]] = True
    out = Triplet(cams, R, ba.tvecs, ids[ok][inl_pts], ba.points[inl_pts], ba.rms_px)
    info = {"cam": np.array(tracks.cameras)[np.array(cams)[cl[use]]], "track": ids[pl[use]],
            "err_px": ba.residual_px,
            "inlier": ba.inliers}
    return out, info


def _extend_points(rec: Triplet, tracks: Tracks) -> Triplet:
    """``rec`` plus the DLT triangulation of tracks two of its cameras see that it lacks."""
    pos = {c: i for i, c in enumerate(rec.cams)}
    sel = np.isin(tracks.cam, rec.cams) & ~np.isin(tracks.track, rec.track_ids)
    cnt = np.bincount(tracks.track[sel], minlength=tracks.n_tracks)
    sel &= cnt[tracks.track] >= 2
    if not sel.any():
        return rec
    cl = np.array([pos[c] for c in tracks.cam[sel]], int)
    ids, pl = np.unique(tracks.track[sel], return_inverse=True)
    X, ok = triangulate_many(rec.R, rec.t, cl, pl, tracks.xy_n[sel], len(ids))
    track_ids = np.concatenate([rec.track_ids, ids[ok]])
    Xall = np.concatenate([rec.X, X[ok]])
    order = np.argsort(track_ids)
    return Triplet(rec.cams, rec.R, rec.t, track_ids[order], Xall[order], rec.rms_px)


def _resect(group: Triplet, tracks: Tracks, min_points: int, thresh_px: float
            ) -> tuple[Triplet, list[int]]:
    """Add cameras outside the group that see ``min_points`` of its points (PnP + RANSAC).

    A camera whose triplets were all left out, or whose chain of triplets broke, is still
    linked when it sees enough of the reconstructed scene.
    """
    added: list[int] = []
    while True:
        best = None
        for c in range(len(tracks.cameras)):
            if c in group.cams:
                continue
            sel = (tracks.cam == c) & np.isin(tracks.track, group.track_ids)
            if sel.sum() >= min_points and (best is None or sel.sum() > best[1].sum()):
                best = (c, sel)
        if best is None:
            return group, added
        c, sel = best
        X = group.X[np.searchsorted(group.track_ids, tracks.track[sel])]
        f = float(tracks.focal_px[c])
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            X, tracks.xy_n[sel], np.eye(3), None, reprojectionError=3 * thresh_px / f,
            confidence=0.9999, flags=cv2.SOLVEPNP_EPNP)
        if not ok or inl is None or len(inl) < min_points:
            return group, added
        rvec, tvec = cv2.solvePnPRefineLM(X[inl.ravel()], tracks.xy_n[sel][inl.ravel()],
                                          np.eye(3), None, rvec, tvec)
        group = Triplet([*group.cams, c], np.concatenate([group.R, cv2.Rodrigues(rvec)[0][None]]),
                        np.concatenate([group.t, tvec.reshape(1, 3)]), group.track_ids, group.X,
                        group.rms_px)
        added.append(c)
        # Triangulate what the new camera adds, so the next one can be resected from it
        # (one bundle adjustment over everything follows at the end).
        group = _extend_points(group, tracks)


def _why_unlinked(c: int, tracks: Tracks, pairs: dict, tri_cams: set, main: set,
                  rejected: list, min_pair: int) -> str:
    name = tracks.cameras[c]
    mine = {(a if b == c else b): n for (a, b), n in pairs.items() if c in (a, b)}
    strong = {k: n for k, n in mine.items() if n >= min_pair}
    if not strong:
        best = max(mine.items(), key=lambda kv: kv[1]) if mine else None
        return (f"{name} shares fewer than {min_pair} verified matches with every camera"
                + (f" (best: {tracks.cameras[best[0]]}, {best[1]})" if best else ""))
    if c not in tri_cams:
        others = ", ".join(f"{tracks.cameras[k]} ({n})" for k, n in sorted(strong.items()))
        return (f"{name} is in no triplet: it matches {others}, but no third camera sees "
                "enough of the same points")
    mine_rej = [why for cams, why in rejected if c in cams]
    if mine_rej:
        return f"{name}: every triplet with it was left out ({mine_rej[0]})"
    return f"{name} is in a group sharing fewer than two cameras with the main group"


def solve_tracks(
    tracks: Tracks, *, min_pair: int = 30, min_triple: int = 20, group_size: int = 5,
    thresh_px: float = 1.0, thresholds: Thresholds | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> SceneSolution:
    """Poses of every camera that can be linked, with the reasons for those that cannot.

    Parameters
    ----------
    tracks : observations, undistorted and normalised.
    min_pair, min_triple : matches a pair / three-view points a triplet needs.
    group_size : cameras per subgroup (the paper used five).
    thresh_px : the matching noise scale: RANSAC threshold and robust-loss scale.
    progress : ``progress(stage, done, total)`` callback.
    """
    th = thresholds or Thresholds()
    pairs = pair_counts(tracks)
    chosen = choose_triplets(tracks, min_pair=min_pair, min_triple=min_triple)
    triplets = []
    for k, (tri, _) in enumerate(chosen):
        triplets.append(reconstruct_triplet(tracks, tri, thresh_px=thresh_px,
                                            min_points=min_triple))
        if progress:
            progress("triplets", k + 1, len(chosen))
    if not any(t.ok for t in triplets):
        reasons = "; ".join(t.reason for t in triplets[:3]) or "no camera triplet shares " \
            f"{min_triple} points"
        raise CalibrationError(f"no consistent camera triplet: {reasons}")

    def refine(g: Triplet) -> Triplet:
        return _ba(g, tracks, loss_scale_px=thresh_px, outlier_px=3 * thresh_px)[0]

    def arbiter(a: int, b: int):
        return two_view(tracks, a, b, thresh_px=thresh_px)

    reg = register_all(triplets, tracks, group_size=group_size, th=th, refine=refine,
                       arbiter=arbiter)
    if progress:
        progress("registration", 1, 1)
    if reg.group is None:
        why = "; ".join(f"{'-'.join(tracks.cameras[c] for c in cams)}: {r}"
                        for cams, r in reg.rejected[:3])
        raise CalibrationError(f"every camera triplet was left out as inconsistent ({why})")
    group, info = _ba(reg.group, tracks, loss_scale_px=thresh_px, outlier_px=3 * thresh_px)
    group, resected = _resect(group, tracks, min_pair, thresh_px)
    if resected:
        reg.log.append("linked by resection (PnP on the group's points): "
                       + ", ".join(tracks.cameras[c] for c in resected))
        group, info = _ba(group, tracks, loss_scale_px=thresh_px, outlier_px=3 * thresh_px,
                          fixed=(0,))
    if progress:
        progress("bundle adjustment", 1, 1)
    # Relative frame: the cameras' centroid at the origin, mean distance to it 1.
    cen = -np.einsum("kji,kj->ki", group.R, group.t)
    m = cen.mean(0)
    s = 1.0 / max(float(np.mean(np.linalg.norm(cen - m, axis=1))), 1e-12)
    poses = {}
    for i, c in enumerate(group.cams):
        R = group.R[i]
        poses[tracks.cameras[c]] = (R, s * (group.t[i] + R @ m))
    main = set(group.cams)
    tri_cams = {c for t in triplets for c in t.cams}
    unlinked = {tracks.cameras[c]: _why_unlinked(c, tracks, pairs, tri_cams, main,
                                                 reg.rejected, min_pair)
                for c in range(len(tracks.cameras)) if c not in main}
    rejected = [([tracks.cameras[c] for c in cams], why) for cams, why in reg.rejected]
    return SceneSolution(poses, s * (group.X - m), group.track_ids, group.rms_px, unlinked,
                         rejected, info, reg.log)
