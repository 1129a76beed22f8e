"""The scene route end to end: frames of static cameras -> camera poses (paper §2.4).

SIFT per camera with temporally unstable keypoints dropped, verified pairwise matches, tracks,
affine Lucas-Kanade refinement, triplets, hierarchical registration, bundle adjustment.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from calibrate.extrinsics_file import CameraPose, Extrinsics
from calibrate.intrinsics_file import Intrinsics
from calibrate.lk_refine import refine_tracks
from calibrate.scene_features import detect_stable, match_all
from calibrate.scene_solve import SceneSolution, solve_tracks
from calibrate.tracks import build_tracks
from drivers.errors import CalibrationError

__all__ = ["scene_extrinsics", "solution_to_extrinsics"]


def scene_extrinsics(
    frames: dict[str, list[np.ndarray]], intrinsics: dict[str, Intrinsics], *,
    n_features: int = 4000, ratio: float = 0.8, thresh_px: float = 1.0,
    min_matches: int = 30, subpixel: bool = True, group_size: int = 5,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[SceneSolution, dict]:
    """Poses of the cameras from their frames of a static textured scene.

    Parameters
    ----------
    frames : camera name -> its frames (grey or BGR); several frames let keypoints on moving
        things be dropped.
    intrinsics : camera name -> intrinsics (every camera in ``frames`` needs one).
    n_features : SIFT keypoints per frame.
    ratio, thresh_px, min_matches : ratio test, RANSAC threshold (px), matches a pair needs.
    subpixel : refine matches by affine Lucas-Kanade (paper eqs. 2-3).
    group_size : cameras per registration subgroup.

    Returns the solution and timing/count statistics.
    """
    names = sorted(frames)
    missing = [n for n in names if n not in intrinsics]
    if missing:
        raise CalibrationError(f"no intrinsics for camera(s) {', '.join(missing)}")
    if len(names) < 3:
        raise CalibrationError(f"the scene route needs at least 3 cameras, got {len(names)}")
    Ks = [intrinsics[n].K for n in names]
    dists = [intrinsics[n].dist for n in names]
    stats: dict = {"cameras": len(names)}
    t0 = time.perf_counter()
    feats = []
    for k, n in enumerate(names):
        if not frames[n]:
            raise CalibrationError(f"camera {n} has no frames")
        feats.append(detect_stable(frames[n], n_features=n_features))
        if progress:
            progress("features", k + 1, len(names))
    stats["keypoints"] = {n: [f.detected, len(f.xy)] for n, f in zip(names, feats)}
    t1 = time.perf_counter()
    matches = match_all(feats, Ks, dists, ratio=ratio, thresh_px=thresh_px,
                        min_inliers=min_matches, progress=progress)
    stats["pairs_matched"] = len(matches)
    t2 = time.perf_counter()
    tracks = build_tracks(names, [f.xy for f in feats], matches, Ks, dists)
    if subpixel:
        tracks, stats["lk"] = refine_tracks(tracks, feats, Ks, dists, progress=progress)
    stats["tracks"] = tracks.n_tracks
    stats["observations"] = len(tracks.cam)
    t3 = time.perf_counter()
    sol = solve_tracks(tracks, min_pair=min_matches, thresh_px=thresh_px,
                       group_size=group_size, progress=progress)
    t4 = time.perf_counter()
    stats["seconds"] = {"features": t1 - t0, "matching": t2 - t1, "tracks_refine": t3 - t2,
                        "geometry": t4 - t3, "total": t4 - t0}
    return sol, stats


def solution_to_extrinsics(sol: SceneSolution, extra: dict | None = None) -> Extrinsics:
    """The design §4 extrinsics of a solution (relative scale until :mod:`calibrate.scale`)."""
    cams = {n: CameraPose(np.asarray(R), np.asarray(t)) for n, (R, t) in sol.poses.items()}
    ex = {"unlinked": sol.unlinked,
          "rejected_triplets": [{"cameras": c, "reason": r} for c, r in sol.rejected]}
    ex.update(extra or {})
    return Extrinsics(cams, "relative", sol.rms_px, ex)
