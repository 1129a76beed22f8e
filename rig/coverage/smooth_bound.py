"""The Lagrangian bound by smoothing: L-BFGS-B on a log-sum-exp upper envelope of the dual.

The Lagrangian dual of :mod:`rig.coverage.bound`,
``L(lam) = sum_j (W_j - M lam_j) + sum_n max_k (A_n lam)_k`` on the box ``0 <= lam <= W/M``,
is convex and piecewise linear; its minimum is the LP relaxation's optimum. Replacing each
camera's max by ``tau * log sum_k exp((A_n lam)_k / tau)`` gives a smooth convex function

    L_tau(lam)  with   L(lam) <= L_tau(lam) <= L(lam) + tau * sum_n log K_n,

so every value of it is an upper bound on the coverage too, and the exact ``L`` at the same
prices is smaller still. ``L_tau`` and its gradient ``-M + A^T softmax_n(A_n lam / tau)`` cost
one sparse product each way; it is minimised by L-BFGS-B on the box, with a continuation in
``tau`` (large to small, each stage warm-started from the last). From the third stage on a
stage works on an active set: prices at a bound that the full gradient pushes outwards are
held there (at the LP optimum most prices are 0 or W/M; hall: 33-37 k of 125 k variables, the
bound 2.5 times faster). The bound reported is the smallest exact ``L`` met at any evaluated
point (recomputed by :func:`bound.dual_value`), so it is valid whenever the minimisation stops.
Measurements: docs/benchmarks/coverage_bound.md, section 4.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
from scipy.optimize import Bounds, minimize

from rig.coverage.bound import _live, cameras_seeing, dual_value
from rig.coverage.visibility import VisibilityTable

__all__ = ["SmoothDual", "lp_lower", "smooth_bound"]

# smoothing error budget per stage, as a fraction of the total live weight (tau follows)
EPS_STAGES = (3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4)
WINDOW = 20                 # evaluations a stage may go without enough progress
STALL = 0.01                # "enough": this fraction of the stage's smoothing error
REDUCE_FROM = 2             # first stage (0-based) on an active set (0 or more; >= stages: never)
MAXCOR = 10                 # L-BFGS-B memory (measured: see docs/benchmarks/coverage_bound.md)


class _Stop(Exception):
    pass


class SmoothDual:
    """``L_tau`` and its gradient for one table, and the best exact ``L`` seen on the way.

    The variables may be restricted to a subset of the classes (:meth:`restrict`); the others
    keep fixed prices, folded into a constant part of ``A lam`` and of the linear term.

    Attributes
    ----------
    lo, hi : (J,) the box. Classes fewer than M cameras see are fixed at 0; with M = 1 a class
        one camera sees is fixed at its weight (L does not increase with its price there, so
        this loses nothing and takes it out of the search).
    idx : (V,) the classes that are variables now.
    best_val, best_lam : the smallest exact L evaluated, and its (J,) prices.
    """

    def __init__(self, table: VisibilityTable) -> None:
        T = table
        self.T = T
        self.M = T.min_cameras
        live = _live(T)
        self.hi = np.where(live, T.weights / self.M, 0.0)
        self.lo = np.zeros_like(self.hi)
        if self.M == 1:
            single = live & (cameras_seeing(T) == 1)
            self.lo[single] = self.hi[single]
        self.c = np.where(live, T.weights, 0.0)         # sum_j c_j - M lam_j: the linear part
        self.mlive = np.where(live, float(self.M), 0.0)
        self.At = T.A.T.tocsr()                          # the gradient's product, row-major
        self.cam = np.repeat(np.arange(T.n_cameras), np.diff(T.offsets))
        self.starts = T.offsets[:-1]
        self.log_k = float(np.log(np.diff(T.offsets)).sum())
        self.best_val = np.inf
        self.best_lam = self.lo.copy()
        self.evaluations = 0
        self.restrict(self.lo.copy(), np.ones(self.lo.size, dtype=bool))

    def restrict(self, lam: np.ndarray, free: np.ndarray) -> np.ndarray:
        """Make the classes in ``free`` (J,) bool the variables, the others fixed at ``lam``.

        Returns the (V,) starting values of the variables.
        """
        T = self.T
        self.base = np.asarray(lam, dtype=float).copy()
        self.idx = np.flatnonzero(free)
        if self.idx.size == free.size:
            self.A_v, self.At_v = T.A, self.At
            self.y0 = np.zeros(T.A.shape[0])
            self.lin0 = float(self.c.sum())
        else:
            self.At_v = self.At[self.idx]
            self.A_v = self.At_v.T.tocsr()
            fixed = self.base.copy()
            fixed[self.idx] = 0.0
            self.y0 = T.A @ fixed
            self.lin0 = float(self.c.sum() - self.mlive @ fixed)
        self.m_v = self.mlive[self.idx]
        return self.base[self.idx].copy()

    def full(self, x: np.ndarray) -> np.ndarray:
        """(J,) prices: the fixed ones and the (V,) variables ``x``."""
        lam = self.base.copy()
        lam[self.idx] = x
        return lam

    def tau_for(self, eps: float) -> float:
        """The tau whose smoothing error ``tau * sum_n log K_n`` is ``eps`` of the live weight."""
        return eps * float(self.c.sum()) / max(self.log_k, 1e-12)

    def value_grad(self, x: np.ndarray, tau: float) -> tuple[float, np.ndarray]:
        """(L_tau, (V,) gradient) at the variables ``x``; also records the exact L there."""
        self.evaluations += 1
        y = self.A_v @ x + self.y0
        best = np.maximum.reduceat(y, self.starts)
        lin = self.lin0 - float(self.m_v @ x)
        exact = lin + float(best.sum())
        if exact < self.best_val:
            self.best_val, self.best_lam = exact, self.full(x)
        z = np.exp((y - best[self.cam]) / tau)
        s = np.add.reduceat(z, self.starts)
        val = exact + tau * float(np.log(s).sum())
        p = z / s[self.cam]
        return val, self.At_v @ p - self.m_v


def smooth_bound(table: VisibilityTable, time_limit_s: float, lower: float = 0.0,
                 lam0: np.ndarray | None = None, eps_stages: tuple[float, ...] = EPS_STAGES,
                 window: int = WINDOW, stall: float = STALL,
                 reduce_from: int = REDUCE_FROM) -> tuple[float, np.ndarray, dict]:
    """(bound, best prices (J,), stats): min of the smoothed dual by L-BFGS-B, continuation.

    ``lower``: the best covered weight known; the minimisation stops once the bound reaches it
    (the bound then proves that value optimal). ``lam0``: starting prices (clipped to the box;
    default half the box). ``eps_stages``: the smoothing error of each stage as a fraction of
    the live weight (sets tau). A stage ends when its smoothed value fell by less than
    ``stall`` times its smoothing error over the last ``window`` evaluations (closer to its
    minimum than that is lost in the smoothing anyway), or when L-BFGS-B converges. From stage
    ``reduce_from`` on, prices at a bound that the gradient pushes outwards are fixed for the
    stage (fewer variables and a smaller product; any prices in the box give a valid bound).
    """
    t0 = time.monotonic()
    deadline = t0 + time_limit_s
    S = SmoothDual(table)
    lam = np.clip(0.5 * S.hi if lam0 is None else np.asarray(lam0, dtype=float), S.lo, S.hi)
    live_w = float(S.c.sum())
    stats: dict = {"stages": 0, "stage_bounds": [], "stage_evaluations": [],
                   "stage_variables": []}
    movable = S.lo < S.hi

    for stage, eps in enumerate(eps_stages):
        if time.monotonic() > deadline or S.best_val <= lower:
            break
        tau = S.tau_for(eps)
        free = np.ones(lam.size, dtype=bool)
        if stage >= reduce_from:
            # active set: prices at a bound whose gradient pushes outwards stay fixed for this
            # stage (decided afresh from the full gradient each stage, so they can come back)
            S.restrict(lam, free)
            _, g = S.value_grad(lam, tau)
            free = movable & ~(((lam <= S.lo) & (g > 0)) | ((lam >= S.hi) & (g < 0)))
        x0 = S.restrict(lam, free)
        box = Bounds(S.lo[S.idx], S.hi[S.idx])
        hist: list[float] = []          # running minimum of L_tau in this stage
        keep = {"x": x0, "f": np.inf}

        def fun(x: np.ndarray, tau: float = tau, hist: list = hist,
                keep: dict = keep, eps: float = eps) -> tuple[float, np.ndarray]:
            if time.monotonic() > deadline or S.best_val <= lower:
                raise _Stop
            if len(hist) > window and hist[-window - 1] - hist[-1] < stall * eps * live_w:
                raise _Stop
            f, g = S.value_grad(x, tau)
            if f < keep["f"]:
                keep.update(x=x.copy(), f=f)
            hist.append(keep["f"])
            return f, g

        stats["stages"] += 1
        # a stage ends by raising _Stop from fun (time, target, stall) or by converging
        with contextlib.suppress(_Stop):
            minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=box,
                     options={"maxiter": 100000, "maxfun": 100000, "maxcor": MAXCOR,
                              "ftol": 1e-15, "gtol": 1e-12})
        lam = np.clip(S.full(keep["x"]), S.lo, S.hi)
        stats["stage_bounds"].append(S.best_val)
        stats["stage_evaluations"].append(len(hist))
        stats["stage_variables"].append(int(S.idx.size))
    bound, _ = dual_value(table, S.best_lam)
    stats.update(evaluations=S.evaluations, seconds=time.monotonic() - t0,
                 lp_lower=lp_lower(table, lam, S.tau_for(eps_stages[max(stats["stages"], 1) - 1])))
    return bound, S.best_lam, stats


def lp_lower(table: VisibilityTable, lam: np.ndarray, tau: float) -> float:
    """A lower bound on the LP relaxation's optimum from prices (J,): a fractional choice.

    ``x_n = softmax(A_n lam / t)`` is feasible for the LP (a distribution over each camera's
    poses), so ``sum_j W_j min(1, (A^T x)_j / M)`` over the classes M cameras can see is at
    most the LP optimum; with the smoothed dual's minimiser this is the primal point of the
    entropy-smoothed LP. The best over a few ``t`` near ``tau`` is returned. Together with the
    bound it brackets the LP value, i.e. shows how much of a gap is the LP's own.
    """
    T = table
    M = T.min_cameras
    w = np.where(_live(T), T.weights, 0.0)
    y = T.A @ np.asarray(lam, dtype=float)
    starts = T.offsets[:-1]
    cam = np.repeat(np.arange(T.n_cameras), np.diff(T.offsets))
    top = np.maximum.reduceat(y, starts)[cam]
    best = 0.0
    for t in tau * np.array([1.0, 2.0, 4.0, 8.0]):
        z = np.exp((y - top) / t)
        x = z / np.add.reduceat(z, starts)[cam]
        best = max(best, float(w @ np.minimum(1.0, (T.A.T @ x) / M)))
    return best
