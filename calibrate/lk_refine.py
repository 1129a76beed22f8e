"""Sub-pixel refinement of scene matches by affine Lucas-Kanade (paper eqs. 2-3).

SIFT positions are good to a fraction of a pixel at best, and each camera's keypoint is
detected independently, so the same scene point is found at slightly different places in
different views. Here every track picks one *reference* observation (the one in its
lowest-numbered camera) and every other observation of the track is moved to where the
reference patch best fits, under an affine warp with gain and offset (the paper's brightness
and contrast normalisation). All observations of a track then point at one and the same scene
point.

The alignment itself is :func:`calibrate.refine.refine_points` (written for pattern-to-image
alignment): the reference camera's frame plays the role of the known pattern, the other
camera's frame the image. The initial affine warp comes from the SIFT keypoints' scale and
orientation ratio.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from calibrate.refine import PatternPyramid, refine_points
from calibrate.scene_features import CameraFeatures
from calibrate.tracks import Tracks, normalise

__all__ = ["initial_affine", "refine_tracks"]


def initial_affine(ref: CameraFeatures, ia: np.ndarray, tgt: CameraFeatures,
                   ib: np.ndarray) -> np.ndarray:
    """(N, 2, 2) target px per reference px from the keypoints' scale and orientation."""
    s = tgt.size[ib] / np.maximum(ref.size[ia], 1e-6)
    th = np.radians(tgt.angle_deg[ib] - ref.angle_deg[ia])
    c, n = np.cos(th), np.sin(th)
    return s[:, None, None] * np.stack([np.stack([c, -n], -1), np.stack([n, c], -1)], -2)


def refine_tracks(
    tracks: Tracks, feats: list[CameraFeatures], Ks: list[np.ndarray], dists: list[np.ndarray],
    *, half_window: int = 7, min_ncc: float = 0.8, max_shift_px: float = 2.0,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[Tracks, dict]:
    """Refined copy of ``tracks`` (failed observations dropped) and statistics.

    Parameters
    ----------
    tracks : tracks with ``kp`` (keypoint indices into ``feats``).
    feats : per camera features, with the reference frame in ``image``.
    Ks, dists : intrinsics, to recompute the normalised coordinates.
    half_window : the LK window is ``2 * half_window + 1`` pixels wide.
    min_ncc, max_shift_px : an observation whose fit is worse, or that moved further, is
        dropped (it is most likely on a depth edge, where no affine warp fits).
    """
    if tracks.kp is None:
        raise ValueError("refine_tracks needs tracks with keypoint indices (kp)")
    order = np.lexsort((tracks.cam, tracks.track))
    first = np.r_[True, tracks.track[order][1:] != tracks.track[order][:-1]]
    ref_of_track = np.full(tracks.n_tracks, -1)
    ref_of_track[tracks.track[order][first]] = order[first]  # observation index
    ref_obs = ref_of_track[tracks.track]
    xy = tracks.xy_px.copy()
    keep = np.ones(len(xy), bool)
    moved, tried = [], 0
    pyramids: dict[int, PatternPyramid] = {}
    cams = sorted(set(tracks.cam.tolist()))
    for n_done, r in enumerate(cams):
        sel_r = (tracks.cam[ref_obs] == r) & (ref_obs != np.arange(len(xy)))
        for c in sorted(set(tracks.cam[sel_r].tolist())):
            m = np.flatnonzero(sel_r & (tracks.cam == c))
            if r not in pyramids:
                pyramids[r] = PatternPyramid(feats[r].image, octaves=1)
            ia, ib = tracks.kp[ref_obs[m]], tracks.kp[m]
            A0 = initial_affine(feats[r], ia, feats[c], ib)
            res = refine_points(feats[c].image, pyramids[r], tracks.xy_px[ref_obs[m]],
                                tracks.xy_px[m], A0, half_window=half_window,
                                min_ncc=min_ncc, max_shift_px=max_shift_px)
            tried += len(m)
            xy[m[res.ok]] = res.xy[res.ok]
            keep[m[~res.ok]] = False
            moved.append(np.linalg.norm(res.xy[res.ok] - tracks.xy_px[m[res.ok]], axis=1))
        if progress:
            progress("sub-pixel refinement", n_done + 1, len(cams))
    xy_n = tracks.xy_n.copy()
    for c in cams:
        s = tracks.cam == c
        xy_n[s] = normalise(xy[s], Ks[c], dists[c])
    out = Tracks(tracks.cameras, tracks.cam, tracks.track, xy, xy_n, tracks.focal_px,
                 tracks.n_tracks, tracks.kp).subset(keep)
    shift = np.concatenate(moved) if moved else np.zeros(0)
    stats = {"refined": int(tried - (~keep).sum()), "dropped": int((~keep).sum()),
             "median_shift_px": float(np.median(shift)) if len(shift) else 0.0}
    return out, stats
