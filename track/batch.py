"""Offline batch MAP smoother (Rahimi, Dunagan & Darrell, CVPR 2004): the baseline.

Unknowns: every camera's (x, y, yaw) except the gauge camera (fixed at the origin, yaw 0) and
the object position at every step from the first observation to the last. Eq. 1's Brownian
velocity is written on positions: v_t = p_{t+1} - p_t, so the motion prior is the second
difference (p_{t+1} - 2 p_t + p_{t-1}) / velocity_noise_std. Observation residuals are the
reprojection errors over pixel_noise_std. The sparse problem is solved by Levenberg-Marquardt
on the sparse normal equations (analytic Jacobian, scipy's sparse LU): scipy's least_squares
with an LSMR trust region stalled on these long, badly conditioned trajectories.

Non-convex, so it starts from the online KF's estimate, and uses the observations the KF's
gate accepted; after converging, every row is re-gated on its residual (chi-square, 2 dof) and
the problem is solved again if the inlier set changed. Covariances: the inverse Gauss-Newton
information at the optimum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse import eye as speye
from scipy.sparse.linalg import splu

from drivers.errors import SolverError
from track.observation import models_from_scenario
from track.rop import wrap
from track.scenario import Scenario

__all__ = ["MapWindow", "Observations", "batch_map", "solve_window"]


@dataclass(frozen=True)
class Observations:
    """What the MAP problem reads of a scenario (a :class:`Scenario` has the same fields):
    rows t (N,), cam (N,), uv (N, 2), sorted by t; the noise of eq. 1 and of the pixels."""

    t: np.ndarray
    cam: np.ndarray
    uv: np.ndarray
    pixel_noise_std: float
    velocity_noise_std: float


@dataclass
class MapWindow:
    """The MAP over steps t0..t1: x = (positions (T, 2) raveled, then (x, y, yaw) per camera
    of ``cams``), the rows it used (N,) bool, and the sparse LU of its Gauss-Newton
    information (for covariances: :meth:`cov`)."""

    x: np.ndarray
    used: np.ndarray
    t0: int
    T: int
    cams: list[int]
    lu: object
    cost: float            # 0.5 |r|^2 at x over the used rows and the motion prior
    observations: int      # rows in that cost

    def position_index(self, step: int) -> np.ndarray:
        """(2,) indices of the object's position at ``step`` in x."""
        k = 2 * (step - self.t0)
        return np.arange(k, k + 2)

    def camera_index(self, cam: int) -> np.ndarray:
        """(3,) indices of camera ``cam``'s (x, y, yaw) in x."""
        k = 2 * self.T + 3 * self.cams.index(cam)
        return np.arange(k, k + 3)

    def cov(self, idx: np.ndarray) -> np.ndarray:
        """(k, k) covariance of x[idx] (the inverse information's block; the rest marginalised)."""
        E = np.zeros((self.x.size, idx.size))
        E[idx, np.arange(idx.size)] = 1.0
        P = self.lu.solve(E)[idx]
        return 0.5 * (P + P.T)


def solve_window(obs, models, used: np.ndarray, x0: np.ndarray, t0: int, t1: int,
                 cams: list[int], gauge: int, eligible: np.ndarray | None = None,
                 gate_prob: float = 0.999, max_iter: int = 50) -> MapWindow:
    """MAP of the positions at t0..t1 and the poses of ``cams`` (gauge fixed) from ``x0``.

    ``used`` (N,) the rows to start from; after converging every ``eligible`` row (default:
    all) in the window is re-gated on its residual and the problem solved again."""
    col = {c: k for k, c in enumerate(cams)}
    T = t1 - t0 + 1
    gate_d2 = -2.0 * np.log1p(-gate_prob)
    if eligible is None:
        eligible = np.ones(len(used), bool)
    x, used = _solve_gated(obs, models, used, x0, t0, t1, T, col, cams, gauge, gate_d2,
                           max_iter, eligible)
    rows = np.flatnonzero(used & np.isin(obs.cam, [*cams, gauge]))
    r, J = _residuals_jacobian(obs, models, rows, x, t0, T, col, gauge, len(cams))
    H = (J.T @ J).tocsc() + 1e-9 * speye(J.shape[1], format="csc")
    return MapWindow(x, used, t0, T, list(cams), splu(H), float(0.5 * r @ r), rows.size)


def batch_map(sc: Scenario, start, gate_prob: float = 0.999, max_iter: int = 50):
    """MAP camera poses and trajectory from the filter result ``start`` (a SlatResult)."""
    from track.slat import SlatResult

    names = sc.camera_names
    models = models_from_scenario(sc)
    gauge = names.index(start.gauge)
    cams = [names.index(n) for n in start.poses if names.index(n) != gauge]
    t0 = int(start.run.first_step) if start.run is not None else int(sc.t.min())
    used = start.accepted & (sc.t >= t0)
    t1 = int(sc.t[used].max())
    x0 = np.concatenate([start.trajectory[t0:t1 + 1].ravel(),
                         np.concatenate([start.poses[names[c]][0] for c in cams]) if cams
                         else np.zeros(0)])
    w = solve_window(sc, models, used, x0, t0, t1, cams, gauge, gate_prob=gate_prob,
                     max_iter=max_iter)
    x, used, T = w.x, w.used, w.T
    poses = {names[gauge]: (np.zeros(3), np.zeros((3, 3)))}
    for c in cams:
        k = w.camera_index(c)
        m = x[k].copy()
        m[2] = wrap(m[2])
        poses[names[c]] = (m, w.cov(k))
    traj = np.empty((sc.steps, 2))
    traj[t0:t1 + 1] = x[:2 * T].reshape(T, 2)
    traj[:t0] = traj[t0]
    traj[t1 + 1:] = traj[t1]
    return SlatResult("batch", poses, traj, names[gauge], used, None, None,
                      {"cost": w.cost, "observations": w.observations})


def _unpack(x, T, col, gauge, cam_idx):
    P = x[:2 * T].reshape(T, 2)
    poses = np.zeros((len(cam_idx), 3))
    for i, c in enumerate(cam_idx):
        if c != gauge:
            k = 2 * T + 3 * col[c]
            poses[i] = x[k:k + 3]
    return P, poses


def _obs_residuals(sc, models, rows, x, t0, T, col, gauge):
    P, poses = _unpack(x, T, col, gauge, sc.cam[rows])
    out = np.empty((len(rows), 2))
    for c in np.unique(sc.cam[rows]):
        sel = sc.cam[rows] == c
        uv, _ = models[c].project(P[sc.t[rows][sel] - t0], poses[sel])
        out[sel] = (uv - sc.uv[rows][sel]) / sc.pixel_noise_std
    return out


def _residuals_jacobian(sc, models, rows, x, t0, T, col, gauge, nc):
    """Stacked residuals (2N + 2(T-2),) and their sparse Jacobian (analytic)."""
    n = 2 * T + 3 * nc
    P, poses = _unpack(x, T, col, gauge, sc.cam[rows])
    tt = sc.t[rows] - t0
    r_obs = np.empty((len(rows), 2))
    J_obs = np.empty((len(rows), 2, 5))
    for c in np.unique(sc.cam[rows]):
        sel = sc.cam[rows] == c
        uv, _ = models[c].project(P[tt[sel]], poses[sel])
        r_obs[sel] = (uv - sc.uv[rows][sel]) / sc.pixel_noise_std
        J_obs[sel] = models[c].jacobian(P[tt[sel]], poses[sel]) / sc.pixel_noise_std
    ri, ci, vi = [], [], []
    base = 2 * np.arange(len(rows))
    for k in range(2):                       # residual component
        for d in range(2):                   # object position
            ri.append(base + k)
            ci.append(2 * tt + d)
            vi.append(J_obs[:, k, d])
        cam_col = np.array([2 * T + 3 * col[c] if c != gauge else -1 for c in sc.cam[rows]])
        ok = cam_col >= 0
        for d in range(3):                   # camera pose
            ri.append((base + k)[ok])
            ci.append(cam_col[ok] + d)
            vi.append(J_obs[ok, k, 2 + d])
    m_obs = 2 * len(rows)
    sv = sc.velocity_noise_std
    j = np.arange(max(T - 2, 0))
    for d in range(2):
        for off, coef in ((0, 1.0), (1, -2.0), (2, 1.0)):
            ri.append(m_obs + 2 * j + d)
            ci.append(2 * (j + off) + d)
            vi.append(np.full(len(j), coef / sv))
    r_mot = ((P[2:] - 2 * P[1:-1] + P[:-2]) / sv).ravel()
    J = coo_matrix((np.concatenate(vi), (np.concatenate(ri), np.concatenate(ci))),
                   shape=(m_obs + 2 * len(j), n)).tocsr()
    return np.concatenate([r_obs.ravel(), r_mot]), J


def _levenberg_marquardt(fun, x, max_iter: int):
    """Sparse Levenberg-Marquardt: solve (J'J + lam diag) dx = -J'r with a sparse LU."""
    r, J = fun(x)
    cost, lam = 0.5 * r @ r, 1.0     # cautious start: weakly seen cameras must not jump basins
    for _ in range(max_iter):
        H = (J.T @ J).tocsc()
        g = J.T @ r
        d = H.diagonal()
        while True:
            A = H + speye(H.shape[0], format="csc").multiply(lam * d + 1e-12)
            dx = -splu(A.tocsc()).solve(g)
            r2, J2 = fun(x + dx)
            c2 = 0.5 * r2 @ r2
            if c2 < cost:
                break
            lam *= 10
            if lam > 1e12:
                return x
        x, r, J = x + dx, r2, J2
        done = cost - c2 < 1e-10 * cost
        cost, lam = c2, max(lam / 3, 1e-9)
        if done:
            break
    return x


def _solve_gated(sc, models, used, x, t0, t1, T, col, cams, gauge, gate_d2, max_iter, eligible):
    nc = len(cams)
    for _ in range(3):
        rows = np.flatnonzero(used & np.isin(sc.cam, [*cams, gauge]))
        x = _levenberg_marquardt(
            lambda z, rows=rows: _residuals_jacobian(sc, models, rows, z, t0, T, col, gauge, nc),
            x, max_iter)
        if not np.all(np.isfinite(x)):
            raise SolverError("batch MAP diverged")
        # re-gate every row in range on its residual at the optimum
        cand = np.flatnonzero((sc.t >= t0) & (sc.t <= t1) & np.isin(sc.cam, [*cams, gauge])
                              & eligible)
        rr = _obs_residuals(sc, models, cand, x, t0, T, col, gauge)
        d2 = np.zeros(len(used))
        d2[cand] = np.sum(rr ** 2, axis=1)
        inrange = np.zeros_like(used)
        inrange[cand] = True
        # every row in range is re-gated at the optimum (rows the filter rejected come back
        # when they fit), but never below 5 rows for a camera: a weakly seen camera would
        # otherwise be left free to wander
        keep = inrange & (d2 <= gate_d2)
        for c in [*cams, gauge]:
            sel = sc.cam == c
            if keep[sel].sum() < 5:
                keep[sel] = used[sel]
        if np.array_equal(keep, used):
            break
        used = keep
    return x, used
