"""Scene features for the extrinsics (paper §2.2, §2.4.1): SIFT, stable keypoints, matching.

- **Temporal stability**: a static camera sees the static scene at the same pixels in every
  frame; a keypoint of the first frame is kept only if every other frame has a keypoint within
  ``stable_px`` with a similar descriptor. Keypoints on moving people and objects (and on the
  background they uncover or hide) are dropped.
- **Matching**: nearest neighbours of SIFT descriptors with Lowe's ratio test, both ways
  (mutual), then geometric verification with the known intrinsics: an essential matrix by
  RANSAC on undistorted normalised points; only its inliers are kept.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from calibrate.tracks import normalise

__all__ = ["CameraFeatures", "detect_stable", "match_all", "match_pair"]


@dataclass
class CameraFeatures:
    """Stable keypoints of one camera: ``xy`` (N, 2) px, ``desc`` (N, 128) float32,
    ``size`` (N,) px and ``angle_deg`` (N,) as OpenCV gives them, and the grey reference frame
    the keypoints were found in."""

    xy: np.ndarray
    desc: np.ndarray
    size: np.ndarray
    angle_deg: np.ndarray
    image: np.ndarray
    detected: int = 0   # keypoints in the reference frame before the stability test
    response: np.ndarray | None = None  # (N,) SIFT response (strength)


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def _sift(n_features: int) -> cv2.SIFT:
    return cv2.SIFT_create(nfeatures=n_features, contrastThreshold=0.01)


def detect_stable(frames: list[np.ndarray], *, n_features: int = 4000, stable_px: float = 1.5,
                  desc_tol: float = 0.5) -> CameraFeatures:
    """SIFT keypoints of ``frames[0]`` that are temporally stable over all ``frames``.

    Parameters
    ----------
    frames : images of one static camera (grey or BGR), at least one.
    n_features : keypoints SIFT keeps per frame (strongest first).
    stable_px : how far the same keypoint may move between frames (image noise).
    desc_tol : largest descriptor distance, relative to the descriptor norm, for "same".
    """
    sift = _sift(n_features)
    grey = [_grey(np.asarray(f)) for f in frames]
    kps, desc = sift.detectAndCompute(grey[0], None)
    if desc is None or not kps:
        return CameraFeatures(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0),
                              np.zeros(0), grey[0], 0)
    xy = np.array([k.pt for k in kps], np.float64)
    keep = np.ones(len(kps), bool)
    for g in grey[1:]:
        k2, d2 = sift.detectAndCompute(g, None)
        if d2 is None or not k2:
            keep[:] = False
            break
        dist_px, idx = cKDTree(np.array([k.pt for k in k2])).query(xy, k=1)
        near = dist_px <= stable_px
        dd = np.linalg.norm(desc - d2[idx], axis=1) / np.maximum(
            np.linalg.norm(desc, axis=1), 1e-6)
        keep &= near & (dd <= desc_tol)
    return CameraFeatures(xy[keep], desc[keep],
                          np.array([k.size for k in kps])[keep],
                          np.array([k.angle for k in kps])[keep], grey[0], len(kps),
                          np.array([k.response for k in kps])[keep])


def _knn(da: np.ndarray, db: np.ndarray, exact: bool):
    if exact:
        return cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    return flann.knnMatch(da, db, k=2)


def _ratio_matches(da: np.ndarray, db: np.ndarray, ratio: float, exact: bool = False
                   ) -> np.ndarray:
    """Mutual nearest neighbours passing Lowe's ratio test both ways: (n, 2) indices."""
    if len(da) < 2 or len(db) < 2:
        return np.zeros((0, 2), int)

    def best(ms) -> np.ndarray:
        return np.array([m[0].trainIdx if len(m) == 2 and m[0].distance < ratio * m[1].distance
                         else -1 for m in ms], int)

    ab, ba = best(_knn(da, db, exact)), best(_knn(db, da, exact))
    qa = np.flatnonzero(ab >= 0)
    mutual = ba[ab[qa]] == qa
    return np.stack([qa[mutual], ab[qa][mutual]], 1)


def _probe(f: CameraFeatures, n: int) -> np.ndarray:
    """Descriptors of the ``n`` strongest keypoints (the quick test of a camera pair)."""
    if f.response is None or len(f.desc) <= n:
        return f.desc
    return f.desc[np.argsort(-f.response)[:n]]


def match_pair(fa: CameraFeatures, fb: CameraFeatures, Ka: np.ndarray, dista: np.ndarray,
               Kb: np.ndarray, distb: np.ndarray, *, ratio: float = 0.8,
               thresh_px: float = 1.0, min_inliers: int = 30) -> np.ndarray:
    """Verified matches (n, 2) of keypoint indices (a, b); empty when fewer than
    ``min_inliers`` survive the ratio test and the essential-matrix RANSAC."""
    m = _ratio_matches(fa.desc, fb.desc, ratio)
    if len(m) < min_inliers:
        return np.zeros((0, 2), int)
    xa = normalise(fa.xy[m[:, 0]], Ka, dista)
    xb = normalise(fb.xy[m[:, 1]], Kb, distb)
    f = (Ka[0, 0] + Ka[1, 1] + Kb[0, 0] + Kb[1, 1]) / 4
    E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.RANSAC, prob=0.9999,
                                   threshold=thresh_px / f)
    if E is None or mask is None:
        return np.zeros((0, 2), int)
    if E.shape != (3, 3):  # several solutions stacked: keep the best supported one
        E = E[:3]
    inl = mask.ravel() > 0
    if inl.sum() < min_inliers:
        return np.zeros((0, 2), int)
    return m[inl]


def match_all(feats: list[CameraFeatures], Ks: list[np.ndarray], dists: list[np.ndarray], *,
              ratio: float = 0.8, thresh_px: float = 1.0, min_inliers: int = 30,
              probe: int = 300, min_probe: int = 8,
              progress: Callable[[str, int, int], None] | None = None,
              ) -> dict[tuple[int, int], np.ndarray]:
    """Verified matches of every camera pair that has at least ``min_inliers``.

    With many cameras most pairs share nothing; each pair is first probed with the ``probe``
    strongest descriptors of both (exact matching, ratio test), and fully matched only when
    ``min_probe`` of those agree.
    """
    pairs = list(itertools.combinations(range(len(feats)), 2))
    probes = [_probe(f, probe) for f in feats]
    out = {}
    for k, (a, b) in enumerate(pairs):
        if len(feats) > 3 and len(_ratio_matches(probes[a], probes[b], ratio, True)) < min_probe:
            m = np.zeros((0, 2), int)
        else:
            m = match_pair(feats[a], feats[b], Ks[a], dists[a], Ks[b], dists[b], ratio=ratio,
                           thresh_px=thresh_px, min_inliers=min_inliers)
        if len(m):
            out[(a, b)] = m
        if progress:
            progress("matching", k + 1, len(pairs))
    return out
