"""Offline batch MAP smoother (Rahimi, Dunagan & Darrell, CVPR 2004): the baseline.

Unknowns: every camera's (x, y, yaw) except the gauge camera (fixed at the origin, yaw 0) and
the object position at every step from the first observation to the last. Eq. 1's Brownian
velocity is written on positions: v_t = p_{t+1} - p_t, so the motion prior is the second
difference (p_{t+1} - 2 p_t + p_{t-1}) / velocity_noise_std. Observation residuals are the
reprojection errors over pixel_noise_std. The sparse problem goes to scipy's trust-region
least squares with the Jacobian's sparsity pattern (finite differences in column groups).

Non-convex, so it starts from the online KF's estimate, and uses the observations the KF's
gate accepted; after converging, rows are re-gated on their residuals (chi-square, 2 dof) and
the problem is solved again if the inlier set changed. Covariances: the inverse Gauss-Newton
information at the optimum.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csc_matrix, lil_matrix
from scipy.sparse import eye as speye
from scipy.sparse.linalg import splu

from drivers.errors import SolverError
from track.observation import models_from_scenario
from track.rop import wrap
from track.scenario import Scenario

__all__ = ["batch_map"]


def batch_map(sc: Scenario, start, gate_prob: float = 0.999, max_nfev: int = 60):
    """MAP camera poses and trajectory from the filter result ``start`` (a SlatResult)."""
    from track.slat import SlatResult

    names = sc.camera_names
    models = models_from_scenario(sc)
    gauge = names.index(start.gauge)
    cams = [names.index(n) for n in start.poses if names.index(n) != gauge]
    col = {c: k for k, c in enumerate(cams)}
    t0 = int(start.run.first_step) if start.run is not None else int(sc.t.min())
    used = start.accepted & (sc.t >= t0)
    t1 = int(sc.t[used].max())
    T = t1 - t0 + 1
    nc = len(cams)
    x0 = np.concatenate([start.trajectory[t0:t1 + 1].ravel(),
                         np.concatenate([start.poses[names[c]][0] for c in cams]) if cams
                         else np.zeros(0)])
    gate_d2 = -2.0 * np.log1p(-gate_prob)
    sv, sp = sc.velocity_noise_std, sc.pixel_noise_std
    res = None
    for _ in range(3):
        rows = np.flatnonzero(used & np.isin(sc.cam, [*cams, gauge]))
        fun, sparsity = _problem(sc, models, rows, t0, T, col, gauge, nc, sv, sp)
        res = least_squares(fun, x0, jac_sparsity=sparsity, method="trf", x_scale="jac",
                            tr_solver="lsmr", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
        x0 = res.x
        # re-gate every row in range on its residual at the optimum
        cand = np.flatnonzero((sc.t >= t0) & (sc.t <= t1) & np.isin(sc.cam, [*cams, gauge]))
        r = _obs_residuals(sc, models, cand, res.x, t0, T, col, gauge) * sp
        keep = np.zeros_like(used)
        keep[cand] = np.sum(r ** 2, axis=1) / sp ** 2 <= gate_d2
        if np.array_equal(keep, used):
            break
        used = keep
    if res is None or not np.all(np.isfinite(res.x)):
        raise SolverError("batch MAP did not converge")
    J = csc_matrix(res.jac)
    H = (J.T @ J).tocsc() + 1e-9 * speye(J.shape[1], format="csc")
    lu = splu(H)
    poses = {names[gauge]: (np.zeros(3), np.zeros((3, 3)))}
    for c in cams:
        k = 2 * T + 3 * col[c]
        E = np.zeros((H.shape[0], 3))
        E[k:k + 3] = np.eye(3)
        P = lu.solve(E)[k:k + 3]
        m = res.x[k:k + 3].copy()
        m[2] = wrap(m[2])
        poses[names[c]] = (m, 0.5 * (P + P.T))
    traj = np.empty((sc.steps, 2))
    traj[t0:t1 + 1] = res.x[:2 * T].reshape(T, 2)
    traj[:t0] = traj[t0]
    traj[t1 + 1:] = traj[t1]
    return SlatResult("batch", poses, traj, names[gauge], used, None, None,
                      {"cost": float(res.cost), "nfev": int(res.nfev),
                       "status": int(res.status)})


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


def _problem(sc, models, rows, t0, T, col, gauge, nc, sv, sp):
    n = 2 * T + 3 * nc
    m_obs = 2 * len(rows)
    m_mot = 2 * max(T - 2, 0)
    S = lil_matrix((m_obs + m_mot, n), dtype=np.int8)
    for i, r in enumerate(rows):
        tt = int(sc.t[r]) - t0
        S[2 * i:2 * i + 2, 2 * tt:2 * tt + 2] = 1
        c = int(sc.cam[r])
        if c != gauge:
            k = 2 * T + 3 * col[c]
            S[2 * i:2 * i + 2, k:k + 3] = 1
    for j in range(T - 2):
        for d in range(3):
            S[m_obs + 2 * j, 2 * (j + d)] = 1
            S[m_obs + 2 * j + 1, 2 * (j + d) + 1] = 1

    def fun(x):
        r_obs = _obs_residuals(sc, models, rows, x, t0, T, col, gauge).ravel()
        P = x[:2 * T].reshape(T, 2)
        r_mot = ((P[2:] - 2 * P[1:-1] + P[:-2]) / sv).ravel()
        return np.concatenate([r_obs, r_mot])

    del sp
    return fun, S.tocsr()
