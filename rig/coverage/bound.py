"""Upper bounds on the covered weight: Lagrangian relaxation and the LP relaxation.

The compact max-coverage MILP (:mod:`rig.coverage.milp`) is
``max sum_j W_j c_j`` s.t. ``M c_j <= sum_{n,k} A[n,k,j] x_{n,k}``, ``sum_k x_{n,k} = 1``,
``x`` binary, ``0 <= c <= 1``. Relaxing the coverage rows with prices ``lam_j >= 0`` gives, for
*every* ``lam`` in the box ``0 <= lam_j <= W_j / M``,

    L(lam) = sum_j (W_j - M lam_j) + sum_n max_k (A_n lam)_k   >=   the optimum,

(the c-part is maximised at c_j = 1 inside the box, each camera independently takes its most
valuable pose). Any ``lam`` gives a valid bound, so the minimisation may stop anywhere: it is
run by projected subgradient steps (Polyak's step towards the best coverage known) and the
smallest L seen is reported. min L equals the LP relaxation's optimum, which
:func:`lp_bound` computes exactly with HiGHS for instances small enough.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import linprog

from rig.coverage.visibility import VisibilityTable

__all__ = ["cameras_seeing", "dual_value", "lagrangian_bound", "lp_bound"]


def cameras_seeing(table: VisibilityTable) -> np.ndarray:
    """(J,) how many cameras can see each class at some pose."""
    A = table.A
    count = np.zeros(A.shape[1], dtype=np.int64)
    seen = np.zeros(A.shape[1], dtype=bool)
    for n in range(table.n_cameras):
        # a mask per camera instead of np.unique: linear in its nonzeros (hall: 0.81 -> 0.06 s)
        cols = A.indices[A.indptr[table.offsets[n]]:A.indptr[table.offsets[n + 1]]]
        seen[:] = False
        seen[cols] = True
        count += seen
    return count


def dual_value(table: VisibilityTable, lam: np.ndarray) -> tuple[float, np.ndarray]:
    """L(lam) and the rows (one per camera) of each camera's most valuable pose.

    ``lam`` must lie in [0, W/M]; it is clipped there (the bound is valid for the clipped
    prices). Classes fewer than M cameras can see are never covered: c_j = 0 is added to the
    relaxation (their price is 0 and their weight leaves the first sum). The sum is taken in
    float64 with a relative safety margin of 1e-12 added, so rounding never makes the bound
    smaller than the exact L.
    """
    T = table
    M = T.min_cameras
    live = _live(T)
    lam = np.where(live, np.clip(lam, 0.0, T.weights / M), 0.0)
    y = T.A @ lam
    starts = T.offsets[:-1]
    best = np.maximum.reduceat(y, starts)
    rows = np.empty(T.n_cameras, dtype=np.int64)
    for n in range(T.n_cameras):
        seg = y[T.offsets[n]:T.offsets[n + 1]]
        rows[n] = T.offsets[n] + int(np.argmax(seg))
    val = float(np.sum(np.where(live, T.weights - M * lam, 0.0))) + float(best.sum())
    return val + 1e-12 * (abs(val) + T.weights.sum()), rows


def _live(T: VisibilityTable) -> np.ndarray:
    cached = getattr(T, "_live", None)
    if cached is None:
        cached = cameras_seeing(T) >= T.min_cameras
        T._live = cached
    return cached


def lagrangian_bound(table: VisibilityTable, time_limit_s: float, lower: float = 0.0,
                     lam0: np.ndarray | None = None, max_iter: int = 100000,
                     tol: float = 0.0, patience: int = 20,
                     theta0: float = 1.0) -> tuple[float, np.ndarray, dict]:
    """(bound, best prices, stats): min of L(lam) found by projected subgradient descent.

    ``lower`` is the best covered weight known (the Polyak target; the bound never needs to go
    below it); ``tol``: stop when the bound is within tol (absolute) of ``lower``; the step
    factor starts at ``theta0`` and halves after ``patience`` iterations without progress.
    """
    T = table
    M = T.min_cameras
    W = T.weights
    t0 = time.monotonic()
    hi = W / M
    lam = np.clip(lam0 if lam0 is not None else 0.5 * hi, 0.0, hi)
    ncam = cameras_seeing(T)
    # M = 1: a class only one camera sees is covered exactly when that camera's pose sees it,
    # so its LP price is its weight; freezing it there takes it out of the descent
    frozen = (ncam == 1) if M == 1 else (ncam < M)
    lam[frozen] = hi[frozen] if M == 1 else 0.0
    best_val, rows = dual_value(T, lam)
    best_lam = lam.copy()
    theta = theta0
    stall = 0
    it = 0
    A = T.A
    while it < max_iter and time.monotonic() - t0 < time_limit_s:
        it += 1
        val, rows = dual_value(T, lam)
        if val < best_val - 1e-12 * max(1.0, best_val):
            best_val, best_lam = val, lam.copy()
            stall = 0
        else:
            stall += 1
            if stall >= patience:
                theta *= 0.5
                stall = 0
                lam = best_lam.copy()
                val, rows = dual_value(T, lam)
        if best_val - lower <= tol:
            break
        # subgradient of L at lam: how often the chosen poses see each class, minus M
        hits = np.concatenate([A.indices[A.indptr[r]:A.indptr[r + 1]] for r in rows])
        g = np.bincount(hits, minlength=W.size) - float(M)
        # only components that can move inside the box matter for the step
        g = np.where(((lam <= 0) & (g > 0)) | ((lam >= hi) & (g < 0)) | frozen, 0.0, g)
        gg = float(g @ g)
        if gg == 0:
            break
        target = lower if lower > 0 else 0.95 * val
        step = theta * max(val - target, 1e-9 * val) / gg
        lam = np.clip(lam - step * g, 0.0, hi)
        if theta < 1e-6:
            break
    return best_val, best_lam, {"iterations": it, "seconds": time.monotonic() - t0}


def lp_bound(table: VisibilityTable, time_limit_s: float) -> float | None:
    """The LP relaxation's optimum (HiGHS), or None when not solved within the time limit.

    HiGHS' optimal LP value can sit a feasibility tolerance below the exact one; its dual
    solution is therefore re-evaluated as Lagrangian prices, which is a bound whatever the
    rounding.
    """
    import scipy.sparse as sp

    T = table
    M = T.min_cameras
    K, J = T.A.shape
    N = T.n_cameras
    # variables [x (K), c (J)]; maximise W c  <=>  minimise -W c
    cost = np.concatenate([np.zeros(K), -T.weights])
    A_cov = sp.hstack([-T.A.T, M * sp.identity(J)], format="csr")       # M c - A^T x <= 0
    cam_of_row = np.repeat(np.arange(N), np.diff(T.offsets))
    A_one = sp.hstack([sp.csr_matrix((np.ones(K), (cam_of_row, np.arange(K))), shape=(N, K)),
                       sp.csr_matrix((N, J))], format="csr")
    live = _live(T)        # classes fewer than M cameras see stay uncovered (as in L)
    bounds = [(0, 1)] * K + [(0, 1 if ok else 0) for ok in live]
    res = linprog(cost, A_ub=A_cov, b_ub=np.zeros(J), A_eq=A_one, b_eq=np.ones(N),
                  bounds=bounds, method="highs",
                  options={"time_limit": float(time_limit_s)})
    if res.status != 0 or res.ineqlin is None:
        return None
    lam = -np.asarray(res.ineqlin.marginals)          # prices of the coverage rows, >= 0
    val, _ = dual_value(T, lam)
    return val

