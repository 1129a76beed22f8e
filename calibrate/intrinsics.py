"""Intrinsic calibration from planar-target views (Hörster & Lienhart §2.3, OpenCV's solver).

``calibrate_views`` wraps ``cv2.calibrateCameraExtended`` (fx, fy, cx, cy, k1, k2, p1, p2; k3
when leave-views-out cross-validation says it predicts held-out views better), reports
per-parameter standard deviations and per-view errors, and re-solves without outlier points
and views. ``select_views`` picks views that cover the image; :class:`LiveCalibration` is the
loop of a live session: feed detections, read coverage and uncertainty, stop when fx, fy, cx, cy
are known well enough.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from drivers.errors import CalibrationError

__all__ = ["CalibrationResult", "LiveCalibration", "View", "calibrate_views", "coverage",
           "select_views"]

MIN_POINTS_PER_VIEW = 8
_CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass
class View:
    """One frame's correspondences: ``object_xyz`` (N, 3) on the target plane (z = 0, metres),
    ``image_xy`` (N, 2) pixels, and a ``name`` (frame file or index) for reports."""

    object_xyz: np.ndarray
    image_xy: np.ndarray
    name: str = ""


@dataclass
class CalibrationResult:
    """``K`` (3, 3), ``dist`` (5,) OpenCV order, ``rms_px`` over kept points, ``std`` of each
    parameter, ``per_view_rms_px`` per kept view, the kept views' names, point counts, poses
    (``rvecs``, ``tvecs``: target -> camera) and what was dropped."""

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    image_size: tuple[int, int]
    std: dict[str, Any]
    per_view_rms_px: list[float]
    view_names: list[str]
    points_used: int
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    k3: bool
    dropped_views: list[str] = field(default_factory=list)
    dropped_points: int = 0
    cv_rms_px: dict[str, float] = field(default_factory=dict)
    residuals: list[np.ndarray] = field(default_factory=list)
    image_points: list[np.ndarray] = field(default_factory=list)

    @property
    def views_used(self) -> int:
        return len(self.view_names)

    def summary(self) -> dict[str, Any]:
        return {"rms_px": self.rms_px, "views_used": self.views_used,
                "points_used": self.points_used, "k3": self.k3, "std": self.std,
                "dropped_views": self.dropped_views, "dropped_points": self.dropped_points,
                "cv_rms_px": self.cv_rms_px,
                "per_view_rms_px": dict(zip(self.view_names, self.per_view_rms_px))}


def _flags(k3: bool, fix_aspect: bool = False) -> int:
    f = 0 if k3 else cv2.CALIB_FIX_K3
    if fix_aspect:
        f |= cv2.CALIB_FIX_ASPECT_RATIO
    return f


def _solve(views: list[View], image_size: tuple[int, int], k3: bool,
           K0: np.ndarray | None = None, d0: np.ndarray | None = None) -> dict[str, Any]:
    obj = [v.object_xyz.astype(np.float32).reshape(-1, 1, 3) for v in views]
    img = [v.image_xy.astype(np.float32).reshape(-1, 1, 2) for v in views]
    flags = _flags(k3)
    if K0 is not None:
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    K_in = np.array(K0, np.float64) if K0 is not None else np.eye(3)
    d_in = np.zeros(5) if d0 is None else np.array(d0, np.float64)[:5]
    try:
        rms, K, d, rv, tv, sd_in, _sd_ex, per_view = cv2.calibrateCameraExtended(
            obj, img, tuple(image_size), K_in, d_in, flags=flags, criteria=_CRIT)
    except cv2.error as e:
        raise CalibrationError(f"OpenCV could not calibrate: {e.err}") from e
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError("the calibration diverged (non-finite or negative focal length)")
    return {"rms": float(rms), "K": K, "dist": d.ravel()[:5], "rvecs": list(rv),
            "tvecs": list(tv), "std": sd_in.ravel(), "per_view": per_view.ravel()}


def _residuals(view: View, K: np.ndarray, dist: np.ndarray, rvec: np.ndarray,
               tvec: np.ndarray) -> np.ndarray:
    p, _ = cv2.projectPoints(view.object_xyz.astype(np.float64), rvec, tvec, K, dist)
    return p.reshape(-1, 2) - view.image_xy


def _holdout_rms(views: list[View], K: np.ndarray, dist: np.ndarray) -> float:
    # Pose of each held-out view with the intrinsics fixed, then its reprojection error.
    sq, n = 0.0, 0
    for v in views:
        ok, rv, tv = cv2.solvePnP(v.object_xyz.astype(np.float64), v.image_xy.astype(np.float64),
                                  K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            continue
        rv, tv = cv2.solvePnPRefineLM(v.object_xyz.astype(np.float64),
                                      v.image_xy.astype(np.float64), K, dist, rv, tv)
        r = _residuals(v, K, dist, rv, tv)
        sq += float((r**2).sum())
        n += len(r)
    return float(np.sqrt(sq / max(n, 1)))


def _cross_validate_k3(views: list[View], image_size: tuple[int, int], folds: int,
                       K0: np.ndarray, d0: np.ndarray) -> dict[str, float]:
    """Held-out reprojection RMS without and with k3 (``folds``-fold over views)."""
    idx = np.arange(len(views))
    out = {}
    for name, k3 in (("k1k2", False), ("k1k2k3", True)):
        sq, n = 0.0, 0
        for f in range(folds):
            test = idx[f::folds]
            train = np.setdiff1d(idx, test)
            s = _solve([views[i] for i in train], image_size, k3, K0, d0)
            held = [views[i] for i in test]
            r = _holdout_rms(held, s["K"], s["dist"])
            m = sum(len(v.image_xy) for v in held)
            sq += r * r * m
            n += m
        out[name] = float(np.sqrt(sq / max(n, 1)))
    return out


def _pose(v: View, K: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    obj, img = v.object_xyz.astype(np.float64), v.image_xy.astype(np.float64)
    ok, rv, tv = cv2.solvePnP(obj, img, K, dist)
    if not ok:
        return np.zeros(3), np.array([0.0, 0.0, 1.0])
    return cv2.solvePnPRefineLM(obj, img, K, dist, rv, tv)


def _select(res: list[np.ndarray], sigma: float, loosen: float, point_sigma: float,
            view_factor: float) -> tuple[list[np.ndarray], np.ndarray]:
    """Points within ``loosen * point_sigma`` sigmas, views within ``loosen * view_factor``
    times the median view RMS (judged on their kept points: a few wild matches must not cost a
    good view) and with enough points left."""
    keeps = [np.linalg.norm(r, axis=1) <= loosen * point_sigma * sigma for r in res]
    rms = np.array([np.sqrt((r[k] ** 2).sum(1).mean()) if k.sum() else np.inf
                    for r, k in zip(res, keeps)])
    good = ((rms <= loosen * view_factor * max(float(np.median(rms)), 1e-3))
            & (np.array([k.sum() for k in keeps]) >= MIN_POINTS_PER_VIEW))
    return keeps, good


def _robust(views: list[View], s: dict[str, Any], image_size: tuple[int, int],
            point_sigma: float, view_factor: float, say: Any
            ) -> tuple[list[View], dict[str, Any], list[str], int]:
    """Re-solve without outlier points and views until the kept set stops changing.

    Every round judges all the original points against the latest model (views left out get
    their pose by PnP), so a good view dropped while a bad one still skewed the model comes
    back. Thresholds start loose and tighten, for the same reason.
    """
    used = {v.name: i for i, v in enumerate(views)}  # view -> index in the solve
    # The data of the current solve: all points of all views at first.
    cur_keeps = [np.ones(len(v.image_xy), bool) for v in views]
    cur_good = np.ones(len(views), bool)
    keep_views = views
    for rnd in range(5):
        res = []
        for v in views:
            j = used.get(v.name)
            rv, tv = (s["rvecs"][j], s["tvecs"][j]) if j is not None else _pose(v, s["K"],
                                                                                 s["dist"])
            res.append(_residuals(v, s["K"], s["dist"], rv, tv))
        e = np.concatenate([np.linalg.norm(r, axis=1)[k] for r, k, g
                            in zip(res, cur_keeps, cur_good) if g])
        # Robust sigma of the residual norm (Rayleigh-distributed for Gaussian noise).
        sigma = max(float(np.median(e)) / np.sqrt(2 * np.log(2)), 1e-3)

        # Converged when the final (tight) thresholds select exactly the current solve's data.
        tight_keeps, tight_good = _select(res, sigma, 1.0, point_sigma, view_factor)
        if np.array_equal(tight_good, cur_good) and all(
                np.array_equal(a, b) for a, b, g in zip(tight_keeps, cur_keeps, cur_good) if g):
            break
        # Loose at first: while outliers still skew the model, good data look bad too.
        keeps, good = _select(res, sigma, (3.0, 1.5, 1.0, 1.0, 1.0)[rnd], point_sigma,
                              view_factor)
        if good.sum() < 3:
            raise CalibrationError("fewer than 3 views left after dropping outliers")
        cur_keeps, cur_good = keeps, good
        keep_views = [View(v.object_xyz[k], v.image_xy[k], v.name)
                      for v, k, g in zip(views, keeps, good) if g]
        say("re-solve without outliers")
        s = _solve(keep_views, image_size, False, s["K"], s["dist"])
        used = {v.name: i for i, v in enumerate(keep_views)}
    kept = {v.name for v in keep_views}
    dropped_views = [v.name for v in views if v.name not in kept]
    dropped_points = int(sum((~k).sum() for k, g in zip(cur_keeps, cur_good) if g))
    return keep_views, s, dropped_views, dropped_points


def calibrate_views(views: list[View], image_size: tuple[int, int], *, k3: bool | None = None,
                    robust: bool = True, point_sigma: float = 4.0, view_factor: float = 3.0,
                    cv_folds: int = 4, progress: Any = None) -> CalibrationResult:
    """Calibrate one camera from planar views.

    Parameters
    ----------
    views : at least 3 views with >= 8 points each (fewer-point views are ignored).
    image_size : (w, h) pixels.
    k3 : fit k3 (True), fix it to 0 (False), or let cross-validation decide (None).
    robust : drop points whose residual exceeds ``point_sigma`` robust sigmas and views whose
        RMS exceeds ``view_factor`` times the median view RMS, then re-solve (up to 3 times).
    progress : optional callable(str) told about each stage.
    """
    say = progress or (lambda _msg: None)
    use = [v for v in views if len(v.image_xy) >= MIN_POINTS_PER_VIEW]
    if len(use) < 3:
        raise CalibrationError(f"need at least 3 views with >= {MIN_POINTS_PER_VIEW} points, "
                               f"got {len(use)} (of {len(views)} frames)")
    w, h = image_size
    say("initial solve")
    s = _solve(use, image_size, False)
    dropped_views: list[str] = []
    dropped_points = 0
    if len({v.name for v in use}) != len(use):  # names key the robust loop: make them unique
        use = [View(v.object_xyz, v.image_xy, f"{v.name}#{i}") for i, v in enumerate(use)]
    if robust:
        use, s, dropped_views, dropped_points = _robust(use, s, image_size, point_sigma,
                                                        view_factor, say)
    cv_rms: dict[str, float] = {}
    if k3 is None:
        if len(use) >= 2 * cv_folds:
            say("cross-validating k3")
            cv_rms = _cross_validate_k3(use, image_size, cv_folds, s["K"], s["dist"])
            # k3 must earn its place: a clear gain on held-out views, not noise fitting.
            k3 = cv_rms["k1k2k3"] < 0.98 * cv_rms["k1k2"]
        else:
            k3 = False
    if k3:
        say("solve with k3")
        s = _solve(use, image_size, True, s["K"], s["dist"])
    sd = s["std"]
    res = [_residuals(v, s["K"], s["dist"], rv, tv)
           for v, rv, tv in zip(use, s["rvecs"], s["tvecs"])]
    std = {"fx": float(sd[0]), "fy": float(sd[1]), "cx": float(sd[2]), "cy": float(sd[3]),
           "dist": [float(x) for x in sd[4:9]]}
    if s["K"][0, 2] < 0 or s["K"][0, 2] > w or s["K"][1, 2] < 0 or s["K"][1, 2] > h:
        raise CalibrationError(f"principal point ({s['K'][0, 2]:.1f}, {s['K'][1, 2]:.1f}) "
                               f"outside the {w}x{h} image: the views do not constrain it")
    return CalibrationResult(
        K=s["K"], dist=s["dist"], rms_px=s["rms"], image_size=(w, h), std=std,
        per_view_rms_px=[float(x) for x in s["per_view"]], view_names=[v.name for v in use],
        points_used=int(sum(len(v.image_xy) for v in use)), rvecs=s["rvecs"], tvecs=s["tvecs"],
        k3=bool(k3), dropped_views=dropped_views, dropped_points=dropped_points,
        cv_rms_px=cv_rms, residuals=res, image_points=[v.image_xy for v in use])


def coverage(views: list[View], image_size: tuple[int, int],
             cells: tuple[int, int] = (8, 6)) -> np.ndarray:
    """Points per image cell (rows, cols) over all views: where the data constrain the model."""
    w, h = image_size
    grid = np.zeros((cells[1], cells[0]), int)
    for v in views:
        c = np.clip((v.image_xy[:, 0] / w * cells[0]).astype(int), 0, cells[0] - 1)
        r = np.clip((v.image_xy[:, 1] / h * cells[1]).astype(int), 0, cells[1] - 1)
        np.add.at(grid, (r, c), 1)
    return grid


def _view_cells(v: View, image_size: tuple[int, int], cells: tuple[int, int]) -> set[int]:
    g = coverage([v], image_size, cells)
    return set(np.flatnonzero(g >= 3).tolist())


def select_views(views: list[View], image_size: tuple[int, int], max_views: int, *,
                 cells: tuple[int, int] = (8, 6), min_points: int = 20) -> list[int]:
    """Indices of up to ``max_views`` views chosen greedily for image coverage.

    Each step takes the view that most increases the coverage score, where a cell's score grows
    with the number of views that reach it (sqrt: the third view of a cell counts less than
    the first), and ties go to views whose tilt differs most from those chosen (tilt is what
    separates focal length from distance).
    """
    cand = [i for i, v in enumerate(views) if len(v.image_xy) >= min_points]
    sets = {i: _view_cells(views[i], image_size, cells) for i in cand}
    tilt = {i: _tilt_vector(views[i]) for i in cand}
    count = np.zeros(cells[0] * cells[1])
    chosen: list[int] = []
    while cand and len(chosen) < max_views:
        best, best_score = None, -1.0
        for i in cand:
            cs = list(sets[i])
            gain = float(np.sum(np.sqrt(count[cs] + 1) - np.sqrt(count[cs])))
            div = min((float(np.linalg.norm(tilt[i] - tilt[j])) for j in chosen), default=1.0)
            score = gain + 0.5 * div
            if score > best_score:
                best, best_score = i, score
        chosen.append(best)
        count[list(sets[best])] += 1
        cand.remove(best)
    return chosen


def _tilt_vector(v: View) -> np.ndarray:
    # The homography's projective row says how the plane is tilted towards the camera.
    H, _ = cv2.findHomography(v.object_xyz[:, :2], v.image_xy, 0)
    if H is None:
        return np.zeros(2)
    g = H[2, :2] / H[2, 2]
    return g / (1.0 + np.linalg.norm(g))


@dataclass
class LiveStatus:
    """What a live session shows: views kept, image ``coverage`` (fraction of cells with
    points), the current ``std`` of fx, fy, cx, cy, and ``done`` with the reason."""

    views: int
    coverage: float
    K: np.ndarray | None
    std: dict[str, float]
    done: bool
    message: str


class LiveCalibration:
    """Accumulate detections from a live camera and say when the intrinsics are good enough.

    ``add`` keeps a view when it brings coverage (new cells) or a new tilt; every
    ``resolve_every`` kept views the camera is re-solved. Done when fx and fy are known to
    ``focal_rel_std`` (relative std), cx and cy to ``centre_std_px``, and ``min_coverage`` of
    the image cells have points.
    """

    def __init__(self, image_size: tuple[int, int], *, focal_rel_std: float = 1e-3,
                 centre_std_px: float = 0.5, min_coverage: float = 0.7, min_views: int = 8,
                 resolve_every: int = 3, cells: tuple[int, int] = (8, 6)) -> None:
        self.image_size = image_size
        self.focal_rel_std = focal_rel_std
        self.centre_std_px = centre_std_px
        self.min_coverage = min_coverage
        self.min_views = min_views
        self.resolve_every = resolve_every
        self.cells = cells
        self.views: list[View] = []
        self.result: CalibrationResult | None = None
        self._since = 0

    def add(self, view: View) -> LiveStatus:
        """Consider one frame's view; a view of a pose already kept (the screen held still)
        replaces it when it has more points (a structured-light view after pattern views),
        else is ignored: repeated poses would make the solve look certain without being so."""
        if len(view.image_xy) < 20:
            return self.status()
        same = self._same_pose(view)
        if same is not None:
            if len(view.image_xy) > len(self.views[same].image_xy):
                self.views[same] = view
                self._since += 1
        elif self._useful(view):
            self.views.append(view)
            self._since += 1
        due = self._since >= self.resolve_every or (self._since and self.result is None)
        if len(self.views) >= 3 and due:
            self._since = 0
            try:
                self.result = calibrate_views(self.views, self.image_size, k3=False)
            except CalibrationError:
                self.result = None
        return self.status()

    def _same_pose(self, view: View) -> int | None:
        H, _ = cv2.findHomography(view.object_xyz[:, :2], view.image_xy, cv2.RANSAC, 3.0)
        if H is None:
            return None
        for i, v in enumerate(self.views):
            p = cv2.perspectiveTransform(v.object_xyz[:, :2].reshape(-1, 1, 2).astype(np.float64),
                                         H).reshape(-1, 2)
            if np.median(np.linalg.norm(p - v.image_xy, axis=1)) < 2.0:
                return i
        return None

    def _useful(self, view: View) -> bool:
        if len(self.views) < 3:
            return True
        have = coverage(self.views, self.image_size, self.cells) >= 3
        new_cells = _view_cells(view, self.image_size, self.cells) - set(
            np.flatnonzero(have).tolist())
        if new_cells:
            return True
        t = _tilt_vector(view)
        return min(float(np.linalg.norm(t - _tilt_vector(v))) for v in self.views) > 0.05

    def status(self) -> LiveStatus:
        cov = float(np.mean(coverage(self.views, self.image_size, self.cells) >= 3))
        if self.result is None:
            return LiveStatus(len(self.views), cov, None, {}, False,
                              "show the pattern: need at least 3 good views")
        r = self.result
        std = {k: r.std[k] for k in ("fx", "fy", "cx", "cy")}
        rel = max(std["fx"] / r.K[0, 0], std["fy"] / r.K[1, 1])
        missing = []
        if len(self.views) < self.min_views:
            missing.append(f"{self.min_views - len(self.views)} more views")
        if cov < self.min_coverage:
            missing.append(f"coverage {cov:.0%} < {self.min_coverage:.0%}: move the screen "
                           "towards the empty image areas")
        if rel > self.focal_rel_std:
            missing.append(f"focal std {rel:.2%} > {self.focal_rel_std:.2%}: tilt the screen more")
        if max(std["cx"], std["cy"]) > self.centre_std_px:
            missing.append(f"centre std {max(std['cx'], std['cy']):.2f} px > "
                           f"{self.centre_std_px} px")
        done = not missing
        return LiveStatus(len(self.views), cov, r.K, std, done,
                          "fx, fy, cx, cy known well enough" if done else "; ".join(missing))
