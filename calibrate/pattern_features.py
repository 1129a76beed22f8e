"""Finding the LCD pattern in a frame: SIFT matches, a robust homography, guided dense points.

Coarse to fine, because SIFT-matching a full frame against the whole pattern database costs
~0.7 s per view:

1. SIFT on the frame at half resolution (up to ``coarse_features`` keypoints), ratio-test
   matching (FLANN) against the database features of the pattern's coarser pyramid levels
   only — the levels a camera can resolve.
2. A robust homography (MAGSAC) with a tolerance wide enough for lens distortion, then a local
   check: each match must agree with the affine map fitted to its neighbours (distortion is
   smooth, mismatches are not).
3. Dense guided points: pattern points on a grid whose image spacing is ~``grid_px``, placed by
   the local affine fit of the nearest matches, then aligned to sub-pixel accuracy by affine
   Lucas-Kanade (:mod:`calibrate.refine`). Points whose fit is poor are dropped, so a pattern
   only partly in view (or partly occluded) still gives the points it shows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from calibrate.pattern import Pattern, PatternDB, load_db
from calibrate.refine import PatternPyramid, refine_points

__all__ = ["PatternDetection", "PatternDetector"]

# Stage timings are this thread's CPU time: on a shared machine wall time measures the
# neighbours; with cv2.setNumThreads(1) this is the cost of a view.
_clock = time.thread_time


@dataclass
class PatternDetection:
    """Correspondences found in one frame.

    ``image_xy`` (N, 2) pixels, ``pattern_xy`` (N, 2) pattern pixels, ``object_xyz`` (N, 3)
    metres on the screen plane; ``H`` (3, 3) pattern px -> image px (None if not found);
    ``n_matches`` SIFT matches kept; ``timings_s`` per stage.
    """

    image_xy: np.ndarray
    pattern_xy: np.ndarray
    object_xyz: np.ndarray
    H: np.ndarray | None
    n_matches: int
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def found(self) -> bool:
        return len(self.image_xy) > 0

    @property
    def scale(self) -> float:
        """Image pixels per pattern pixel at the centre of the points (0 when not found)."""
        if self.H is None or not self.found:
            return 0.0
        J = _homography_jacobian(self.H, self.pattern_xy.mean(0)[None])[0]
        return float(np.sqrt(abs(np.linalg.det(J))))


def _local_affine(src: np.ndarray, dst: np.ndarray, tree: cKDTree, query: np.ndarray, k: int,
                  exclude_self: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Affine maps src->dst fitted to the k nearest src points of each query point.

    Returns the predicted dst (M, 2) of the queries and the linear parts (M, 2, 2).
    """
    kk = min(k + int(exclude_self), len(src))
    dist, nn = tree.query(query, k=kk)
    if exclude_self:
        nn, dist = nn[:, 1:], dist[:, 1:]
    s = src[nn] - query[:, None, :]  # centred: the fit's offset is the prediction
    d = dst[nn]
    # Weighted least squares, nearer neighbours count more.
    scale = np.maximum(dist[:, -1:], 1e-9)
    wt = np.exp(-((dist / scale) ** 2))[..., None]
    X = np.concatenate([s, np.ones((*s.shape[:2], 1))], axis=-1)
    XtX = np.einsum("mki,mkj->mij", X * wt, X) + 1e-9 * np.eye(3)
    XtY = np.einsum("mki,mkj->mij", X * wt, d)
    sol = np.linalg.solve(XtX, XtY)  # (M, 3, 2)
    return sol[:, 2, :], np.transpose(sol[:, :2, :], (0, 2, 1))


# Template blurs tried while learning (image pixels per template pixel), and over how many views.
RATIO_CANDIDATES = (0.6, 0.75, 0.95, 1.2, 1.5, 1.9)
RATIO_VIEWS = 5


class PatternDetector:
    """Detects one :class:`~calibrate.pattern.Pattern` in frames (build once, call many times)."""

    def __init__(self, pattern: Pattern, db: PatternDB | None = None, *,
                 coarse_levels: tuple[int, ...] = (2, 3), coarse_features: int = 400,
                 ratio: float = 0.8, grid_px: float = 16.0, half_window: int = 5,
                 max_field_px: float = 0.3, max_points: int = 350, sift_octave: int = 1,
                 iterations: int = 8, fine_levels: tuple[int, ...] = (1,),
                 converge_px: float = 1e-2, pixel_ratio: float | None = None) -> None:
        self.pattern = pattern
        self.db = db if db is not None else load_db(pattern)
        # Matching stages: the coarse levels first (most views, small database); a screen
        # close to the camera shows finer texture, so if they fail the finer level is tried.
        self._stages = []
        for levels in (coarse_levels, fine_levels):
            sel = np.isin(self.db.level, levels)
            if not sel.any():
                continue
            matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 48})
            matcher.add([np.ascontiguousarray(self.db.desc[sel], np.float32)])
            matcher.train()
            self._stages.append((self.db.xy[sel].astype(np.float64), matcher))
        self._sift = cv2.SIFT_create(nfeatures=coarse_features)
        self.ratio = ratio
        self.grid_px = grid_px
        self.half_window = half_window
        self.max_field_px = max_field_px
        self.max_points = max_points
        self.sift_octave = sift_octave
        self.iterations = iterations
        self.converge_px = converge_px
        self.pyramid = PatternPyramid(pattern.image)
        # The template must be about as blurred as this camera sees the screen (optics, focus,
        # the sensor's pixel integration): None learns it from the first views.
        self._ratio_votes: list[float] = []
        if pixel_ratio is not None:
            self.pyramid.pixel_ratio = pixel_ratio
        self._ratio_fixed = pixel_ratio is not None

    def _learn_pixel_ratio(self, grey: np.ndarray, cand: np.ndarray, cand_img: np.ndarray,
                           cand_A: np.ndarray) -> None:
        """Vote for the template blur whose alignment correlates best with this view; after
        ``RATIO_VIEWS`` views the median vote is kept for good."""
        rng = np.random.default_rng(len(self._ratio_votes))
        sub = rng.choice(len(cand), min(len(cand), 120), replace=False)
        best, best_ncc = self.pyramid.pixel_ratio, -np.inf
        for r in RATIO_CANDIDATES:
            self.pyramid.pixel_ratio = r
            res = refine_points(grey, self.pyramid, cand[sub], cand_img[sub], cand_A[sub],
                                half_window=self.half_window, iterations=self.iterations,
                                converge_px=self.converge_px)
            score = float(np.median(res.ncc[res.ok])) if res.ok.sum() >= 10 else -np.inf
            if score > best_ncc:
                best, best_ncc = r, score
        self._ratio_votes.append(best)
        self.pyramid.pixel_ratio = float(np.median(self._ratio_votes))
        self._ratio_fixed = len(self._ratio_votes) >= RATIO_VIEWS

    @property
    def pixel_ratio(self) -> float:
        """Image pixels per template pixel in use (see :class:`calibrate.refine.PatternPyramid`)."""
        return self.pyramid.pixel_ratio

    def detect(self, frame: np.ndarray) -> PatternDetection:
        """Correspondences of the pattern in ``frame`` ((h, w) grey or (h, w, 3) BGR)."""
        t0 = _clock()
        grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        if grey.dtype != np.uint8:
            grey = np.clip(grey, 0, 255).astype(np.uint8)
        small = grey
        for _ in range(self.sift_octave):
            small = cv2.pyrDown(small)
        kps, desc = self._sift.detectAndCompute(small, None)
        times = {"sift_s": _clock() - t0}
        empty = PatternDetection(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 3)), None, 0,
                                 times)
        if desc is None or len(kps) < 8:
            return empty
        t1 = _clock()
        coarse = None
        for xy, matcher in self._stages:
            coarse = self._coarse(kps, desc, xy, matcher)
            if coarse is not None:
                break
        times["match_s"] = _clock() - t1
        if coarse is None:
            return empty
        H, pat_pts, img_pts = coarse
        n_matches = len(pat_pts)
        t3 = _clock()
        cand, cand_img, cand_A = self._guided_points(grey.shape, H, pat_pts, img_pts)
        if len(cand) == 0:
            return empty
        if not self._ratio_fixed:
            self._learn_pixel_ratio(grey, cand, cand_img, cand_A)
        res = refine_points(grey, self.pyramid, cand, cand_img, cand_A,
                            half_window=self.half_window, iterations=self.iterations,
                            converge_px=self.converge_px)
        pxy, ixy = cand[res.ok], res.xy[res.ok]
        # A point that converged to a wrong local minimum breaks the smooth field of its
        # neighbours (one grid step apart, where lens distortion is all but affine).
        if len(pxy) >= 12:
            tree = cKDTree(pxy)
            pred, _ = _local_affine(pxy, ixy, tree, pxy, 8, exclude_self=True)
            err = np.linalg.norm(pred - ixy, axis=1)
            inl = err < max(self.max_field_px, 4.0 * np.median(err))
            pxy, ixy = pxy[inl], ixy[inl]
        times["refine_s"] = _clock() - t3
        times["total_s"] = _clock() - t0
        return PatternDetection(ixy, pxy, self.pattern.object_points(pxy), H, n_matches, times)

    def _coarse(self, kps: list, desc: np.ndarray, xy: np.ndarray, matcher: cv2.DescriptorMatcher
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Ratio-tested matches, a robust homography and the locally consistent matches."""
        pairs = matcher.knnMatch(desc.astype(np.float32), k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < self.ratio * p[1].distance]
        if len(good) < 12:
            return None
        # cv2.pyrDown centres pixel i on pixel 2 i of the level below.
        img_pts = np.array([kps[m.queryIdx].pt for m in good], np.float64) * 2.0**self.sift_octave
        pat_pts = xy[[m.trainIdx for m in good]]
        H, mask = cv2.findHomography(pat_pts, img_pts, cv2.USAC_MAGSAC, 15.0, maxIters=2000,
                                     confidence=0.999)
        if H is None or mask.sum() < 12:
            return None
        keep = mask.ravel().astype(bool)
        pat_pts, img_pts = pat_pts[keep], img_pts[keep]
        # Local consistency: distortion bends the homography, but is smooth at match spacing.
        for _ in range(2):
            if len(pat_pts) < 12:
                return None
            tree = cKDTree(pat_pts)
            pred, _ = _local_affine(pat_pts, img_pts, tree, pat_pts, 10, exclude_self=True)
            err = np.linalg.norm(pred - img_pts, axis=1)
            inl = err < max(3.0, 3.0 * np.median(err))
            pat_pts, img_pts = pat_pts[inl], img_pts[inl]
        if len(pat_pts) < 12:
            return None
        return H, pat_pts, img_pts

    def _guided_points(self, shape: tuple[int, ...], H: np.ndarray, pat_pts: np.ndarray,
                       img_pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid pattern points predicted inside the image, near enough to a match to trust."""
        h, w = shape[:2]
        # Mean image px per pattern px from the homography's Jacobian at the matches' centre.
        c = pat_pts.mean(0)
        J = _homography_jacobian(H, c[None])[0]
        s = np.sqrt(abs(np.linalg.det(J)))
        step = max(self.grid_px / max(s, 1e-6), 1.0)
        pw, ph = self.pattern.size_px
        lo, hi = pat_pts.min(0), pat_pts.max(0)
        gx = np.arange(max(lo[0], 0) + step / 2, min(hi[0], pw - 1), step)
        gy = np.arange(max(lo[1], 0) + step / 2, min(hi[1], ph - 1), step)
        if len(gx) == 0 or len(gy) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2))
        g = np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2)
        tree = cKDTree(pat_pts)
        # Only interpolate: a point must have a match within a few grid steps.
        d, _ = tree.query(g, k=1)
        g = g[d < 4 * step]
        if len(g) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2))
        pred, A = _local_affine(pat_pts, img_pts, tree, g, 12)
        m = self.half_window + 3
        inside = ((pred[:, 0] >= m) & (pred[:, 0] <= w - 1 - m) & (pred[:, 1] >= m)
                  & (pred[:, 1] <= h - 1 - m))
        g, pred, A = g[inside], pred[inside], A[inside]
        if len(g) > self.max_points:
            # A screen filling the view: keep an even subset (time per view stays bounded).
            keep = np.linspace(0, len(g) - 1, self.max_points).round().astype(int)
            g, pred, A = g[keep], pred[keep], A[keep]
        return g, pred, A


def _homography_jacobian(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """d(H x)/dx (N, 2, 2) at points (N, 2)."""
    X = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    z = X[:, 2]
    J = (H[None, :2, :2] - X[:, :2, None] * H[None, 2:3, :2] / z[:, None, None]) / z[:, None, None]
    return J
