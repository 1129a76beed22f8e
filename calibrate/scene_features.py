"""Scene features for the extrinsics (paper §2.2, §2.4.1): SIFT, stable keypoints, matching.

- **Temporal stability**: a static camera sees the static scene at the same pixels in every
  frame; a keypoint of the first frame is kept only if its neighbourhood is the same in every
  other frame. Keypoints on moving people and objects (and on the background they uncover or
  hide) are dropped.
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

from calibrate.multiview import essential_ransac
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


def _patches(img: np.ndarray, xy: np.ndarray, r: int) -> np.ndarray:
    """(N, (2r+1)^2) float32 patches around the rounded positions (edges replicated)."""
    g = cv2.copyMakeBorder(img, r, r, r, r, cv2.BORDER_REPLICATE).astype(np.float32)
    q = np.round(xy).astype(int) + r
    off = np.arange(-r, r + 1)
    rows = q[:, 1, None, None] + off[None, :, None]
    cols = q[:, 0, None, None] + off[None, None, :]
    return g[rows, cols].reshape(len(xy), -1)


def detect_stable(frames: list[np.ndarray], *, n_features: int = 4000, min_ncc: float = 0.9,
                  max_mad: float = 10.0, half_window: int = 5) -> CameraFeatures:
    """SIFT keypoints of ``frames[0]`` that are temporally stable over all ``frames``.

    A keypoint is stable when its neighbourhood looks the same in every frame: normalised
    cross-correlation of the ``2 half_window + 1`` patch at least ``min_ncc`` and mean
    absolute difference at most ``max_mad`` grey levels. Whatever moves between frames
    (people, a box carried through) fails that, and so do background keypoints it hides or
    uncovers; image noise does not. Comparing patches instead of re-running SIFT on every
    frame costs a few milliseconds per frame.

    Parameters
    ----------
    frames : images of one static camera (grey or BGR), at least one.
    n_features : keypoints SIFT keeps (strongest first).
    """
    sift = _sift(n_features)
    grey = [_grey(np.asarray(f)) for f in frames]
    kps, desc = sift.detectAndCompute(grey[0], None)
    if desc is None or not kps:
        return CameraFeatures(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0),
                              np.zeros(0), grey[0], 0)
    xy = np.array([k.pt for k in kps], np.float64)
    keep = np.ones(len(kps), bool)
    p0 = _patches(grey[0], xy, half_window)
    c0 = p0 - p0.mean(1, keepdims=True)
    for g in grey[1:]:
        if g.shape != grey[0].shape:
            raise ValueError(f"frames differ in size: {g.shape} vs {grey[0].shape}")
        p = _patches(g, xy, half_window)
        c = p - p.mean(1, keepdims=True)
        ncc = (c0 * c).sum(1) / np.sqrt(np.maximum((c0 * c0).sum(1) * (c * c).sum(1), 1e-9))
        keep &= (ncc >= min_ncc) & (np.abs(p - p0).mean(1) <= max_mad)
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
    res = essential_ransac(xa, xb, thresh_px / f)
    if res is None:
        return np.zeros((0, 2), int)
    inl = res[1]
    if inl.sum() < min_inliers:
        return np.zeros((0, 2), int)
    return m[inl]


def match_all(feats: list[CameraFeatures], Ks: list[np.ndarray], dists: list[np.ndarray], *,
              ratio: float = 0.8, thresh_px: float = 1.0, min_inliers: int = 30,
              probe: int = 300, min_probe: int = 8, max_neighbours: int = 6,
              progress: Callable[[str, int, int], None] | None = None,
              ) -> dict[tuple[int, int], np.ndarray]:
    """Verified matches of camera pairs that have at least ``min_inliers``.

    With many cameras most pairs share nothing, and matching all of them fully costs
    O(n^2). Each pair is first probed with the ``probe`` strongest descriptors of both
    (exact matching, ratio test); a pair is matched fully when it has ``min_probe`` probe
    matches and is among the ``max_neighbours`` best-probed pairs of one of its cameras.
    With up to ``max_neighbours + 1`` cameras every pair is matched fully.
    """
    n = len(feats)
    pairs = list(itertools.combinations(range(n), 2))
    if n <= max_neighbours + 1:
        todo = pairs
    else:
        probes = [_probe(f, probe) for f in feats]
        score = np.zeros((n, n), int)
        for a, b in pairs:
            score[a, b] = score[b, a] = len(_ratio_matches(probes[a], probes[b], ratio, True))
        best = np.argsort(-score, axis=1)[:, :max_neighbours]
        todo = [(a, b) for a, b in pairs if score[a, b] >= min_probe
                and (b in best[a] or a in best[b])]
    out = {}
    for k, (a, b) in enumerate(todo):
        m = match_pair(feats[a], feats[b], Ks[a], dists[a], Ks[b], dists[b], ratio=ratio,
                       thresh_px=thresh_px, min_inliers=min_inliers)
        if len(m):
            out[(a, b)] = m
        if progress:
            progress("matching", k + 1, len(todo))
    return out
