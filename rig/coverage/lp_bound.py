"""Tight upper bounds with HiGHS: the LP relaxation by row generation, then the pair relaxation.

Both are Lagrangian bounds (:mod:`rig.coverage.bound`): whatever HiGHS returns, the reported
number is recomputed from prices ``lam`` in the box [0, W/M], so it is valid even when a solve
stops early or its tolerances bite. Only the prices come from the LPs.

**LP by row generation.** At the LP optimum most classes are slack: seen more than M times
(price 0) or fewer (price W/M, the class then only adds W/M per camera-pose seeing it). Each
class is therefore kept in one of three states: ``FREE`` (assumed covered: price 0, no row),
``LINEAR`` (price W/M: folded into the pose costs, no row) or ``ROW`` (its exact coverage row
``M c_j <= sum A x``). Both shortcuts only relax the LP, so every restricted LP, and the
Lagrangian value of its prices, bounds the optimum. Classes whose state the restricted solution
contradicts (FREE but seen fewer than M times, LINEAR but seen more) get rows; when none is
left the restricted LP *is* the LP. On the office (17,373 classes) a few thousand rows suffice.

The pair relaxation that follows it is in :mod:`rig.coverage.pairs`.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from rig.coverage.bound import _live, dual_value
from rig.coverage.visibility import VisibilityTable

__all__ = ["FREE", "LINEAR", "ROW", "BoundResult", "RowGenLP", "available", "lp_relaxation",
           "tight_bound"]

FREE, LINEAR, ROW = 0, 1, 2
LP_SHARE = 0.6             # of the bound's time for the row generation before falling back
LP_SHARE_ALONE = 0.8       # the same when no pair stage follows (M >= 2)
ROWS_PER_ROUND = 500        # classes given rows per round (measured: 250-1000 are alike)


def available() -> bool:
    """True when highspy (HiGHS' Python interface) can be imported."""
    try:
        import highspy  # noqa: F401
    except ImportError:
        return False
    return True


_banner_done = False


def _highs(deadline: float):
    """A silent HiGHS instance.

    HiGHS prints a banner to file descriptor 1 when the first instance of a process is made
    (before any option can be set); it would corrupt ``rig plan --json``, so that first
    construction runs with fd 1 pointed at /dev/null.
    """
    global _banner_done
    import highspy

    if _banner_done:
        h = highspy.Highs()
    else:
        sys.stdout.flush()
        saved = os.dup(1)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 1)
                h = highspy.Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        _banner_done = True
    h.setOptionValue("output_flag", False)
    h.setOptionValue("time_limit", max(0.01, deadline - time.monotonic()))
    return h


def _inf() -> float:
    import highspy

    return highspy.kHighsInf


def _run(h, deadline: float) -> bool:
    """Solve (warm-started); True if HiGHS reports an optimal LP."""
    import highspy

    h.setOptionValue("time_limit", max(0.01, deadline - time.monotonic()))
    h.run()
    return h.getModelStatus() == highspy.HighsModelStatus.kOptimal


def _coverage_rows(At: sp.csr_matrix, cls: np.ndarray, first_c: int, M: int):
    """Row data of ``M c_j - sum_k A[k, j] x_k <= 0`` for classes ``cls``; c_j is column
    ``first_c + i``. Returns (starts, indices, values) in HiGHS' row-wise layout."""
    sub = At[cls]
    m = cls.size
    starts = (sub.indptr[:-1] + np.arange(m)).astype(np.int32)
    ind = np.empty(sub.nnz + m, np.int32)
    val = np.empty(sub.nnz + m)
    ind[starts] = first_c + np.arange(m)
    val[starts] = float(M)
    rest = np.ones(sub.nnz + m, dtype=bool)
    rest[starts] = False
    ind[rest] = sub.indices
    val[rest] = -sub.data
    return starts, ind, val


def _initial_state(table: VisibilityTable, choice: np.ndarray | None) -> np.ndarray:
    """LINEAR for the classes a good choice leaves uncovered, FREE for the others."""
    M = table.min_cameras
    if choice is None:
        return np.full(table.A.shape[1], FREE, dtype=np.int8)
    return np.where(table.counts_of(choice) < M, LINEAR, FREE).astype(np.int8)


def _violated(live, state, s, M, cap, W) -> np.ndarray:
    """Classes whose FREE/LINEAR shortcut the coverage ``s`` contradicts (worst first)."""
    bad = np.flatnonzero(live & (((state == FREE) & (s < M - 1e-9))
                                 | ((state == LINEAR) & (s > M + 1e-9))))
    if bad.size > cap:
        bad = bad[np.argsort(-W[bad] * np.abs(M - s[bad]), kind="stable")[:cap]]
    return bad


class RowGenLP:
    """The LP relaxation restricted to the classes in state ROW (module docstring).

    Variables: x (K, one per camera-pose, one pose per camera), then one c per ROW class.
    """

    def __init__(self, table: VisibilityTable, state: np.ndarray, deadline: float) -> None:
        T = table
        M = T.min_cameras
        K = T.A.shape[0]
        N = T.n_cameras
        self.table, self.K, self.N = T, K, N
        self.live = _live(T)
        self.At = T.A.T.tocsr()
        self.state = np.where(self.live, state, FREE).astype(np.int8)
        self.rows: list[int] = []
        h = self.h = _highs(deadline)
        cam_of_row = np.repeat(np.arange(N), np.diff(T.offsets))
        E = sp.csr_matrix((np.ones(K), (cam_of_row, np.arange(K))), shape=(N, K)).tocsc()
        none_i = np.zeros(0, np.int32)
        h.addRows(N, np.ones(N), np.ones(N), 0, none_i, none_i, np.zeros(0))
        self.cost = -(T.A @ np.where(self.state == LINEAR, T.weights / M, 0.0))
        h.addCols(K, self.cost, np.zeros(K), np.ones(K), E.nnz,
                  E.indptr[:-1].astype(np.int32), E.indices.astype(np.int32), E.data)
        start = np.flatnonzero(self.state == ROW)
        self.state[start] = FREE
        self.add(start)

    def add(self, cls: np.ndarray) -> None:
        """Give the classes ``cls`` (FREE or LINEAR) their exact rows."""
        T, h = self.table, self.h
        M = T.min_cameras
        cls = np.asarray(cls, dtype=np.int64)
        if cls.size == 0:
            return
        was_linear = cls[self.state[cls] == LINEAR]
        if was_linear.size:
            self.cost = self.cost + T.A[:, was_linear] @ (T.weights[was_linear] / M)
            h.changeColsCost(self.K, np.arange(self.K, dtype=np.int32), self.cost)
        first = h.getNumCol()
        m = cls.size
        h.addCols(m, -T.weights[cls], np.zeros(m), np.ones(m), 0, np.zeros(m, np.int32),
                  np.zeros(0, np.int32), np.zeros(0))
        starts, ind, val = _coverage_rows(self.At, cls, first, M)
        h.addRows(m, np.full(m, -_inf()), np.zeros(m), ind.size, starts, ind, val)
        self.state[cls] = ROW
        self.rows.extend(cls.tolist())

    def prices(self) -> np.ndarray:
        """(J,) the Lagrangian prices of the current solution (ROW: its row duals)."""
        T = self.table
        dual = np.asarray(self.h.getSolution().row_dual)[self.N:]
        lam = np.where(self.state == LINEAR, T.weights / T.min_cameras, 0.0)
        lam[np.asarray(self.rows, dtype=np.int64)] = np.maximum(0.0, -dual)
        return lam

    def x(self) -> np.ndarray:
        return np.asarray(self.h.getSolution().col_value)[:self.K]


@dataclass
class BoundResult:
    bound: float                         # a valid upper bound on the covered weight
    lp_bound: float                      # best bound of the LP stage (inf if not run)
    lp_converged: bool = False
    pair_converged: bool = False
    stats: dict = field(default_factory=dict)


def lp_relaxation(table: VisibilityTable, deadline: float, choice: np.ndarray | None = None,
                  stop_at: float = -np.inf) -> tuple[float, RowGenLP | None, bool, int]:
    """(bound, the LP, converged, rounds): the LP relaxation by row generation.

    ``stop_at``: stop once the bound is at or below it (e.g. the value of a known choice).
    """
    T = table
    M = T.min_cameras
    lp = RowGenLP(T, _initial_state(T, choice), deadline)
    best = np.inf
    rounds = 0
    while time.monotonic() < deadline:
        rounds += 1
        ok = _run(lp.h, deadline)
        b, _ = dual_value(T, lp.prices())
        best = min(best, b)
        if not ok or best <= stop_at:
            return best, lp, False, rounds
        bad = _violated(lp.live, lp.state, lp.At @ lp.x(), M, ROWS_PER_ROUND, T.weights)
        if bad.size == 0:
            return best, lp, True, rounds
        lp.add(bad)
    return best, lp, False, rounds


def tight_bound(table: VisibilityTable, deadline: float, choice: np.ndarray | None = None,
                stop_at: float = -np.inf, pairs: bool = True,
                lp_share: float | None = None) -> BoundResult:
    """The LP bound by row generation, then (M = 1, ``pairs``) the pair bound, by ``deadline``.

    ``choice``: a good choice (its uncovered classes start LINEAR, its poses seed the pairs);
    ``stop_at``: stop as soon as the bound reaches it (the value of the best choice known:
    the bound then proves it optimal). The row generation gets ``lp_share`` of the time
    (default LP_SHARE, or LP_SHARE_ALONE when no pair stage follows); if it has not converged
    by then (its restricted LPs grew too slow), the projected subgradient bound of
    :mod:`rig.coverage.bound` gets the rest, and the smaller bound is kept.
    """
    with_pairs = pairs and table.min_cameras == 1 and table.n_cameras >= 2
    if lp_share is None:
        lp_share = LP_SHARE if with_pairs else LP_SHARE_ALONE
    t0 = time.monotonic()
    lp_deadline = t0 + lp_share * max(0.0, deadline - t0)
    lpb, lp, conv, rounds = lp_relaxation(table, lp_deadline, choice, stop_at)
    res = BoundResult(lpb, lpb, conv, stats={"lp_rounds": rounds, "lp_rows": len(lp.rows),
                                             "seconds_lp": round(time.monotonic() - t0, 3)})
    if res.bound <= stop_at or time.monotonic() >= deadline:
        return res
    if not conv:
        # row generation ran out of time: the smoothed dual (rig.coverage.smooth_bound)
        from rig.coverage.smooth_bound import smooth_bound

        b, _, st = smooth_bound(table, deadline - time.monotonic(), lower=stop_at)
        res.bound = min(res.bound, b)
        res.stats["bound_evaluations"] = st["evaluations"]
        return res
    if not with_pairs:
        return res
    from rig.coverage.pairs import pair_relaxation

    t1 = time.monotonic()
    pb, pconv, prounds, groups = pair_relaxation(table, lp, deadline, choice, stop_at)
    res.bound = min(res.bound, pb)
    res.pair_converged = pconv
    res.stats.update(pair_rounds=prounds, pair_groups=[list(g) for g in groups],
                     seconds_pairs=round(time.monotonic() - t1, 3))
    return res
