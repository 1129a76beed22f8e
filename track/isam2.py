"""Online SLAT by iSAM2 (gtsam): the factor-graph peer a practitioner would try.

Not the paper's method: a smoother over the whole history, updated incrementally once per
time step (Kaess et al., iSAM2, 2012), on the same observations and the same models as the
filters of :mod:`track.slat`. gtsam is optional (``pip install 'rig[bench]'``); it is imported
only when :func:`run_isam2` runs.

The graph
---------
* One ``Pose2`` per camera (x, y, yaw). The first camera whose observation meets the object's
  plane is the gauge (paper section 3, as in :mod:`track.engine`): a tight prior at the origin
  with yaw 0.
* One ``Vector4`` per time step for the object (x, y, vx, vy), from the gauge's first
  observation on. Eq. 1 (:mod:`track.motion`) is a factor between consecutive steps,
  ``M_t - F M_{t-1}`` with velocity sigma ``velocity_noise_std``; the positions get a tiny sigma
  (``position_sigma_m``) instead of eq. 1's zero, since every factor needs finite information;
  the factorisation is QR: Cholesky reports an indeterminate system on long stretches where
  only the motion model carries the object. The first step has a weak prior (the gauge's
  inverse projection, zero velocity).
* One ``CustomFactor`` per observation: the reprojection error through
  :class:`track.observation.CameraModel` (its analytic Jacobian, rotated into Pose2's body-frame
  tangent), pixel sigma ``pixel_noise_std``, behind a robust kernel (Cauchy at its 95 %
  efficiency width by default; Huber or none optional) so false detections are down-weighted
  rather than gated.
* iSAM2 with gtsam's default relinearisation (threshold 0.1, every 10th update), one update
  per time step, and a few forced relinearisations after the last step.

New cameras
-----------
iSAM2 needs an initial value for every variable. A camera's rows are held back until it has
``init_min_rows`` rows whose rays meet the object's plane, spread over at least
``init_min_spread_m`` of the object's current estimated path; its pose is then the 2-D rigid
fit of the rows' ground-plane offsets (:meth:`CameraModel.ground_offset`) against the current
object estimates at those steps, robustly (every pair of rows as a minimal hypothesis, the one
with most inliers within ``init_inlier_m`` wins, refit on its inliers by Kabsch). Rows at steps
where an already posed camera also sees the object are preferred when there are enough of them
(elsewhere the object estimate is dead-reckoned). Then the pose and all its held rows enter the
graph at once. After the last step, cameras still waiting get one more try with 2 rows and no
spread requirement.

A fit can be wrong and self-consistent (false detections in a row, or a lens seen beyond its
distortion polynomial's fold, where the inverse projection returns the other root). If a
camera's last ``reset_after`` rows all miss the prediction by more than ``reset_sigmas`` pixel
sigmas, its factors are removed from iSAM2, its old variable is left with a weak prior, and it
waits again for a fit from its newest rows under a fresh variable (as :mod:`track.engine`
re-initialises a camera after a run of gated rows).

Output
------
A :class:`track.slat.SlatResult` (method ``"isam2"``) in the gauge frame: per camera the final
estimate and iSAM2's marginal covariance, turned from Pose2's body-frame tangent into
world-frame (x, y, yaw); per step wall time of the update (including camera initialisations).
``info`` holds the counts (rows added, rows the kernel leaves beyond the 99.9 % gate, cameras
re-initialised) and the live ``gtsam.ISAM2`` with the posed cameras' keys (not JSON).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.errors import SolverError
from track.gauge import align_rigid
from track.motion import F
from track.observation import CameraModel, models_from_scenario
from track.scenario import Scenario

__all__ = ["Isam2Options", "rigid_fit_camera", "run_isam2"]


@dataclass(frozen=True)
class Isam2Options:
    robust: str = "cauchy"                # "cauchy", "huber" or "none"
    robust_k: float = 2.3849              # kernel width in sigmas: Cauchy's 95 % efficiency
    init_min_rows: int = 5
    init_min_spread_m: float = 0.5
    init_inlier_m: float = 0.4
    relinearize_threshold: float = 0.1    # gtsam's defaults
    relinearize_skip: int = 10
    gauge_sigma: float = 1e-6             # m and rad
    position_sigma_m: float = 1e-4        # eq. 1 has none; see the module docstring
    first_position_sigma_m: float = 1.0
    first_velocity_sigma: float = 0.3     # m per step
    final_updates: int = 2                # extra iSAM2 iterations after the last step
    reset_after: int = 6                  # consecutive missing rows that re-initialise a camera
    reset_sigmas: float = 10.0            # a row "misses" beyond this many pixel sigmas
    factorization: str = "QR"             # Cholesky fails on long dead-reckoned chains


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def rigid_fit_camera(offsets: np.ndarray, obj_xy: np.ndarray, inlier_m: float
                     ) -> tuple[np.ndarray, np.ndarray] | None:
    """Camera (x, y, yaw) from ground offsets (n, 2) in its yaw frame and object positions
    (n, 2) in the world: ``R(yaw) offset + (x, y) = obj``. Robust over pairs of rows; returns
    (pose (3,), inlier mask (n,)) or None when no pair has two inliers."""
    n = len(offsets)
    if n < 2:
        return None
    best, best_count = None, 1
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    if len(pairs) > 400:                    # enough hypotheses; fixed seed, reproducible
        rng = np.random.default_rng(0)
        pairs = [pairs[k] for k in rng.choice(len(pairs), 400, replace=False)]
    for i, j in pairs:
        do, dp = offsets[j] - offsets[i], obj_xy[j] - obj_xy[i]
        if np.linalg.norm(do) < 1e-3 or abs(np.linalg.norm(do) - np.linalg.norm(dp)) > inlier_m:
            continue
        yaw = np.arctan2(dp[1], dp[0]) - np.arctan2(do[1], do[0])
        R = _rot(yaw)
        t = 0.5 * (obj_xy[i] + obj_xy[j] - R @ (offsets[i] + offsets[j]))
        inl = np.linalg.norm(offsets @ R.T + t - obj_xy, axis=1) < inlier_m
        if inl.sum() > best_count:
            best, best_count = inl, int(inl.sum())
    if best is None:
        return None
    R, t = align_rigid(offsets[best], obj_xy[best])
    inl = np.linalg.norm(offsets @ R.T + t - obj_xy, axis=1) < inlier_m
    if inl.sum() >= 2:
        R, t = align_rigid(offsets[inl], obj_xy[inl])
    else:
        inl = best
    return np.array([t[0], t[1], np.arctan2(R[1, 0], R[0, 0])]), inl


class _Graph:
    """The factor builders (closures over gtsam and the scenario's models)."""

    def __init__(self, gtsam, sc: Scenario, models: list[CameraModel], opt: Isam2Options):
        self.g = gtsam
        self.models = models
        base = gtsam.noiseModel.Isotropic.Sigma(2, sc.pixel_noise_std)
        if opt.robust == "huber":
            self.obs_noise = gtsam.noiseModel.Robust.Create(
                gtsam.noiseModel.mEstimator.Huber.Create(opt.robust_k), base)
        elif opt.robust == "cauchy":
            self.obs_noise = gtsam.noiseModel.Robust.Create(
                gtsam.noiseModel.mEstimator.Cauchy.Create(opt.robust_k), base)
        elif opt.robust == "none":
            self.obs_noise = base
        else:
            raise ValueError(f"robust must be huber, cauchy or none, got {opt.robust!r}")
        sv, sp = sc.velocity_noise_std, opt.position_sigma_m
        self.motion_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sp, sp, sv, sv]))
        self.gauge_noise = gtsam.noiseModel.Isotropic.Sigma(3, opt.gauge_sigma)
        self.first_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(
            [opt.first_position_sigma_m] * 2 + [opt.first_velocity_sigma] * 2))

    @staticmethod
    def X(t: int) -> int:
        import gtsam

        return gtsam.symbol("x", t)

    def projection(self, c: int, kc: int, t: int, uv: np.ndarray):
        """Reprojection factor of camera ``c`` (its current key ``kc``) at step ``t``."""
        model, kx, uv = self.models[c], self.X(t), np.array(uv, float)

        def error(this, values, H):
            pose = values.atPose2(kc)
            obj = values.atVector(kx)[:2]
            p = np.array([pose.x(), pose.y(), pose.theta()])
            pred, _ = model.project(obj, p)
            if H is not None:
                J = model.jacobian(obj, p)                 # (2, 5): obj xy, cam x, y, yaw
                Jc = np.empty((2, 3))
                Jc[:, :2] = J[:, 2:4] @ _rot(p[2])         # body-frame tangent of Pose2
                Jc[:, 2] = J[:, 4]
                H[0] = Jc
                H[1] = np.hstack([J[:, :2], np.zeros((2, 2))])
            return pred - uv

        return self.g.CustomFactor(self.obs_noise, [kc, kx], error)

    def motion(self, t: int):
        k0, k1 = self.X(t - 1), self.X(t)
        minus_F, eye = -F, np.eye(4)

        def error(this, values, H):
            if H is not None:
                H[0] = minus_F
                H[1] = eye
            return values.atVector(k1) - F @ values.atVector(k0)

        return self.g.CustomFactor(self.motion_noise, [k0, k1], error)


def run_isam2(sc: Scenario, options: Isam2Options | None = None, steps: int | None = None,
              progress: Callable[[int, int], None] | None = None):
    """Online iSAM2 over the scenario's rows; returns a :class:`track.slat.SlatResult`."""
    import gtsam

    from track.slat import SlatResult

    opt = options or Isam2Options()
    models = models_from_scenario(sc)
    G = _Graph(gtsam, sc, models, opt)
    names = sc.camera_names
    t, cam, uv = sc.t, sc.cam, sc.uv
    N, C = t.size, len(models)
    T = int(steps if steps is not None else sc.steps)
    # ground offsets of every row once: the gauge, readiness and the rigid fit need them
    offsets = np.zeros((N, 2))
    valid = np.zeros(N, bool)
    for c in range(C):
        sel = np.flatnonzero(cam == c)
        if sel.size:
            offsets[sel], valid[sel] = models[c].ground_offset(uv[sel])
    first = np.flatnonzero(valid & (t < T))
    if not first.size:
        raise SolverError("no observation meets the object's plane: nothing to localise")
    r0 = int(first[0])
    gauge, t0 = int(cam[r0]), int(t[r0])

    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(opt.relinearize_threshold)
    params.relinearizeSkip = opt.relinearize_skip
    params.setFactorization(opt.factorization)
    isam = gtsam.ISAM2(params)

    posed = np.zeros(C, bool)
    version = np.zeros(C, int)            # a re-initialised camera gets a fresh variable
    held: list[list[int]] = [[] for _ in range(C)]
    in_graph: list[list[int]] = [[] for _ in range(C)]   # rows, and their iSAM2 factor ids
    factor_ids: list[list[int]] = [[] for _ in range(C)]
    bad_run = np.zeros(C, int)
    resets: list[str] = []
    gate_d2 = float(-2.0 * np.log1p(-0.999))  # the filters' 99.9 % chi-square gate, 2 dof
    added = np.zeros(N, bool)
    anchored = np.zeros(T, bool)          # a posed camera observes the object at this step
    times = np.zeros(T)
    bounds = np.searchsorted(t, np.arange(T + 1))
    x_prev = np.zeros(4)
    init_step: dict[int, int] = {}

    def ckey(c: int) -> int:
        return gtsam.symbol("c", c + C * int(version[c]))

    def commit(graph, values, owners: list[tuple[int, int]]) -> None:
        """iSAM2 update; ``owners`` (camera, row) per projection factor, in graph order, after
        the other factors."""
        res = isam.update(graph, values)
        ids = list(res.getNewFactorsIndices())[graph.size() - len(owners):]
        for (c, r), i in zip(owners, ids):
            in_graph[c].append(r)
            factor_ids[c].append(int(i))
            added[r] = anchored[t[r]] = True

    def reset(c: int, recent: list[int]) -> None:
        """Take camera c's factors out; its old variable keeps only a weak prior."""
        graph = gtsam.NonlinearFactorGraph()
        old = ckey(c)
        graph.add(gtsam.PriorFactorPose2(old, isam.calculateEstimatePose2(old),
                                         gtsam.noiseModel.Isotropic.Sigma(3, 1e3)))
        isam.update(graph, gtsam.Values(), factor_ids[c])
        added[in_graph[c]] = False
        in_graph[c], factor_ids[c] = [], []
        version[c] += 1
        posed[c] = False
        bad_run[c] = 0
        held[c] = list(recent)
        resets.append(names[c])

    def try_init(c: int, min_rows: int, min_spread: float) -> bool:
        rows = [r for r in held[c] if valid[r]]
        if len(rows) < min_rows:
            return False
        obj = np.array([isam.calculateEstimateVector(G.X(int(t[r])))[:2] for r in rows])
        if np.ptp(obj, axis=0).max() < min_spread:
            return False
        # prefer the steps where a posed camera pins the object over dead-reckoned ones
        pinned = np.array([anchored[t[r]] for r in rows])
        if pinned.sum() >= min_rows and np.ptp(obj[pinned], axis=0).max() >= min_spread:
            rows, obj = [r for r, k in zip(rows, pinned) if k], obj[pinned]
        fit = rigid_fit_camera(offsets[rows], obj, opt.init_inlier_m)
        if fit is None or fit[1].sum() < min_rows:
            return False
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        values.insert(ckey(c), gtsam.Pose2(*fit[0]))
        for r in held[c]:
            graph.add(G.projection(c, ckey(c), int(t[r]), uv[r]))
        commit(graph, values, [(c, r) for r in held[c]])
        posed[c] = True
        held[c] = []
        return True

    for step in range(t0, T):
        tic = time.perf_counter()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if step == t0:
            values.insert(ckey(gauge), gtsam.Pose2(0.0, 0.0, 0.0))
            graph.add(gtsam.PriorFactorPose2(ckey(gauge), gtsam.Pose2(0.0, 0.0, 0.0),
                                             G.gauge_noise))
            posed[gauge] = True
            x_prev = np.array([*offsets[r0], 0.0, 0.0])   # gauge frame: obj = (a, b)
            values.insert(G.X(step), x_prev)
            graph.add(gtsam.PriorFactorVector(G.X(step), x_prev, G.first_noise))
        else:
            values.insert(G.X(step), F @ x_prev)
            graph.add(G.motion(step))
        owners = []
        x_pred = F @ x_prev
        for r in range(max(bounds[step], r0), bounds[step + 1]):
            c = int(cam[r])
            if posed[c] and c != gauge and step > t0:
                # a camera whose newest rows all miss the prediction was initialised wrong
                p = isam.calculateEstimatePose2(ckey(c))
                pred, _ = models[c].project(x_pred[:2], np.array([p.x(), p.y(), p.theta()]))
                miss = np.linalg.norm(pred - uv[r]) / sc.pixel_noise_std > opt.reset_sigmas
                bad_run[c] = bad_run[c] + 1 if miss else 0
                if bad_run[c] >= opt.reset_after:
                    recent = [q for q in in_graph[c][-(opt.reset_after - 1):]]
                    reset(c, [*recent, r])
                    continue
            if posed[c]:
                graph.add(G.projection(c, ckey(c), step, uv[r]))
                owners.append((c, r))
            else:
                held[c].append(r)
        commit(graph, values, owners)
        for c in range(C):
            if held[c] and not posed[c] and try_init(c, opt.init_min_rows,
                                                     opt.init_min_spread_m):
                init_step[c] = step
        x_prev = isam.calculateEstimateVector(G.X(step))
        times[step] = time.perf_counter() - tic
        if not np.all(np.isfinite(x_prev)):
            raise SolverError(f"iSAM2 diverged at step {step} (non-finite object estimate)")
        if progress is not None:
            progress(step - t0 + 1, T - t0)
    late = [c for c in range(C) if held[c] and not posed[c] and try_init(c, 2, 0.0)]
    for _ in range(opt.final_updates):      # relinearise what moved, whatever the skip
        isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), force_relinearize=True)
    est = isam.calculateEstimate()
    traj = np.empty((T, 2))
    for step in range(t0, T):
        traj[step] = est.atVector(G.X(step))[:2]
    traj[:t0] = traj[t0]
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for c in np.flatnonzero(posed):
        p = est.atPose2(ckey(int(c)))
        m = np.array([p.x(), p.y(), p.theta()])
        A = np.eye(3)
        A[:2, :2] = _rot(m[2])               # body-frame tangent -> world (x, y, yaw)
        P = A @ isam.marginalCovariance(ckey(int(c))) @ A.T
        poses[names[c]] = (m, 0.5 * (P + P.T))
    if not np.all(np.isfinite(traj)):
        raise SolverError("iSAM2 diverged (non-finite trajectory)")
    # rows the robust kernel treats as outliers at the end (whitened residual beyond the
    # 99.9 % chi-square gate of the filters): reported, not removed
    outlier = np.zeros(N, bool)
    for r in np.flatnonzero(added):
        c = int(cam[r])
        p = est.atPose2(ckey(c))
        pred, _ = models[c].project(est.atVector(G.X(int(t[r])))[:2],
                                    np.array([p.x(), p.y(), p.theta()]))
        outlier[r] = np.sum((pred - uv[r]) ** 2) / sc.pixel_noise_std ** 2 > gate_d2
    info: dict[str, Any] = {
        "first_step": t0, "rows_added": int(added.sum()), "rows_outlier": int(outlier.sum()),
        "init_step": {names[c]: s for c, s in init_step.items()},
        "posed_after_last_step": [names[c] for c in late], "reinitialised": resets,
        "options": dict(opt.__dict__),
        # the live solver and the keys of the posed cameras, for further gtsam queries
        "isam2": isam, "camera_keys": {names[c]: ckey(int(c)) for c in np.flatnonzero(posed)}}
    return SlatResult("isam2", poses, traj, names[gauge], added & ~outlier, times, None, info)
