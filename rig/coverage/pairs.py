"""The pair relaxation (M = 1): a bound tighter than the LP, by column generation with HiGHS.

The LP relaxation is weak because a fractional camera spread over several poses behaves like a
wider camera. Grouping the cameras into pairs and letting each pair choose
a *joint* pose (k, l) counts a class seen by both cameras of a pair once, not twice::

    covered weight <= sum_j (W_j - lam_j) + sum_pairs max_{k,l} lam . (A_ak OR A_bl)

for every lam in [0, W] (a covered class is covered by at least one pair). The right-hand side
minimised over lam is the LP over joint pair poses; it is solved by column generation: a master
LP over a few joint poses per pair (with the same row generation over classes), priced by the
dense (K_a, K_b) matrix ``y_a + y_b - A_a diag(lam) A_b^T`` per pair. Pairs are the maximum
weight matching of the cameras by the priced weight they can both see. For M >= 2 joint counts
add nothing (a pair's count is the sum of its two counts), so the pairs are used for M = 1 only.

Validity does not depend on HiGHS: :func:`pair_value` evaluates the right-hand side exactly for
the prices the master LP returns (clipped to the box), and the smallest value seen is reported.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import scipy.sparse as sp

from rig.coverage import lp_bound
from rig.coverage.bound import _live
from rig.coverage.lp_bound import FREE, LINEAR, ROW, RowGenLP, _highs, _inf, _run, _violated
from rig.coverage.visibility import VisibilityTable

__all__ = ["PairMaster", "pair_groups", "pair_relaxation", "pair_value"]

COLS_PER_PAIR = 3           # joint poses added per pair and round
MATCH_BRUTE_MAX = 12        # cameras up to which the best pairing is found by enumeration
START_SMALL = True
SUPP_TOL = 1e-7             # LP pose weights above this seed the joint poses


def pair_value(table: VisibilityTable, groups: list[tuple[int, ...]], lam: np.ndarray,
               top: int = 0) -> tuple[float, list[list[tuple[int, int, float]]]]:
    """The pair bound ``sum_j (W_j - lam_j) + sum_groups max lam . (union of the views)``.

    ``groups``: a partition of the cameras into pairs and singletons (M = 1 only). ``lam`` is
    clipped to [0, W] (classes no camera sees get 0). With ``top`` > 0 also returns, per group,
    the ``top`` best joint poses as (k, l, value) (l = -1 for a singleton). A relative margin
    of 1e-10 of the total weight is added against rounding.
    """
    T = table
    if T.min_cameras != 1:
        raise ValueError("the pair relaxation is for M = 1")
    W = T.weights
    live = _live(T)
    lam = np.where(live, np.clip(lam, 0.0, W), 0.0)
    P = np.flatnonzero(lam > 0)
    lp = lam[P]
    AP = T.A[:, P].tocsr()
    y = AP @ lp
    total = float(np.sum(np.where(live, W - lam, 0.0)))
    best: list[list[tuple[int, int, float]]] = []
    for g in groups:
        a = g[0]
        ya = y[T.offsets[a]:T.offsets[a + 1]]
        if len(g) == 1:
            V = ya[:, None]
        else:
            b = g[1]
            yb = y[T.offsets[b]:T.offsets[b + 1]]
            Ba = AP[T.offsets[a]:T.offsets[a + 1]]
            Bb = AP[T.offsets[b]:T.offsets[b + 1]]
            D = (Ba.multiply(lp[None, :]).tocsr() @ Bb.T).toarray()
            V = ya[:, None] + yb[None, :] - D
        total += float(V.max())
        if top > 0:
            flat = np.argsort(-V.ravel(), kind="stable")[:top]
            ks, ls = np.unravel_index(flat, V.shape)
            best.append([(int(k), int(ll) if len(g) == 2 else -1, float(V.ravel()[f]))
                         for k, ll, f in zip(ks, ls, flat)])
    return total + 1e-10 * (abs(total) + W.sum()), best


def pair_groups(table: VisibilityTable, lam: np.ndarray) -> list[tuple[int, ...]]:
    """Pairs of cameras (maximum weight matching) by the priced weight both can see.

    Up to MATCH_BRUTE_MAX cameras the best matching is enumerated; beyond, greedy. An odd
    camera out stays a singleton.
    """
    T = table
    N = T.n_cameras
    live = _live(T)
    lam = np.where(live, np.clip(lam, 0.0, T.weights / T.min_cameras), 0.0)
    P = np.flatnonzero(lam > 0)
    cam_of_row = np.repeat(np.arange(N), np.diff(T.offsets))
    S = sp.csr_matrix((np.ones(T.A.shape[0]), (cam_of_row, np.arange(T.A.shape[0]))),
                      shape=(N, T.A.shape[0])) @ T.A[:, P]
    S.data[:] = 1.0
    O = (S.multiply(lam[P][None, :]).tocsr() @ S.T).toarray()
    np.fill_diagonal(O, 0.0)
    nodes = list(range(N))
    if N <= MATCH_BRUTE_MAX:
        if N % 2:
            nodes.append(-1)            # a dummy partner: its camera stays alone

        def weight(m):
            return sum(O[a, b] for a, b in m if b >= 0 and a >= 0)

        best = max(_matchings(nodes), key=weight)
    else:
        best, free = [], set(nodes)
        for flat in np.argsort(-np.triu(O, 1).ravel(), kind="stable"):
            a, b = divmod(int(flat), N)
            if a < b and a in free and b in free and O[a, b] > 0:
                best.append((a, b))
                free -= {a, b}
        best += [(a, -1) for a in sorted(free)]
    return [tuple(c for c in p if c >= 0) for p in best]


def _matchings(nodes: list[int]):
    if not nodes:
        yield []
        return
    a = nodes[0]
    for i in range(1, len(nodes)):
        rest = nodes[1:i] + nodes[i + 1:]
        for m in _matchings(rest):
            yield [(a, nodes[i]), *m]


class PairMaster:
    """The LP over joint pair poses (column generation) with row generation over classes.

    Rows: one convexity row per group, then a coverage row ``c_j - sum z <= 0`` per ROW class.
    Columns: the c of the ROW classes, and z for each joint pose of a group generated so far
    (cost: minus the weight of the LINEAR classes it sees).
    """

    def __init__(self, table: VisibilityTable, groups: list[tuple[int, ...]],
                 state: np.ndarray, deadline: float) -> None:
        T = table
        self.table, self.groups = T, groups
        self.live = _live(T)
        self.state = np.where(self.live, state, FREE).astype(np.int8)
        self.blocks = [T.block(n) for n in range(T.n_cameras)]
        self.h = _highs(deadline)
        G = len(groups)
        none_i = np.zeros(0, np.int32)
        self.h.addRows(G, np.ones(G), np.ones(G), 0, none_i, none_i, np.zeros(0))
        self.row_of = np.full(T.A.shape[1], -1, dtype=np.int64)
        self.rows: list[int] = []
        self.z_cols: list[int] = []              # HiGHS column of each joint pose
        self.z_sets: list[np.ndarray] = []       # classes each joint pose sees
        self.z_cost: list[float] = []
        self.z_keys: set[tuple[int, int, int]] = set()
        self._Z: sp.csr_matrix | None = None
        start = np.flatnonzero(self.state == ROW)
        self.state[start] = FREE
        self.add_rows(start)

    def view(self, g: int, k: int, ll: int) -> np.ndarray:
        grp = self.groups[g]
        ba = self.blocks[grp[0]]
        ra = ba.indices[ba.indptr[k]:ba.indptr[k + 1]]
        if len(grp) == 1:
            return ra.astype(np.int64)
        bb = self.blocks[grp[1]]
        return np.union1d(ra, bb.indices[bb.indptr[ll]:bb.indptr[ll + 1]]).astype(np.int64)

    def _matrix(self) -> sp.csr_matrix:
        """(n_z, J) 0/1: which classes each joint pose sees (cached until columns are added)."""
        if self._Z is not None and self._Z.shape[0] == len(self.z_sets):
            return self._Z
        J = self.table.A.shape[1]
        if not self.z_sets:
            return sp.csr_matrix((0, J))
        ind = np.concatenate(self.z_sets)
        ptr = np.concatenate([[0], np.cumsum([s.size for s in self.z_sets])])
        self._Z = sp.csr_matrix((np.ones(ind.size), ind, ptr), shape=(len(self.z_sets), J))
        return self._Z

    def add_cols(self, cols: list[tuple[int, int, int]]) -> int:
        W = self.table.weights
        cost, starts, ind, val = [], [], [], []
        nz = 0
        for key in cols:
            if key in self.z_keys:
                continue
            g, k, ll = key
            v = self.view(g, k, ll)
            r = self.row_of[v]
            r = r[r >= 0]
            starts.append(nz)
            ind.append(np.concatenate([[g], r]).astype(np.int32))
            val.append(np.concatenate([[1.0], -np.ones(r.size)]))
            nz += r.size + 1
            cost.append(-float(W[v[self.state[v] == LINEAR]].sum()))
            self.z_cost.append(cost[-1])
            self.z_keys.add(key)
            self.z_cols.append(self.h.getNumCol() + len(cost) - 1)
            self.z_sets.append(v)
        m = len(cost)
        if m:
            self.h.addCols(m, np.array(cost), np.zeros(m), np.full(m, _inf()), nz,
                           np.array(starts, np.int32), np.concatenate(ind), np.concatenate(val))
        return m

    def add_rows(self, cls: np.ndarray) -> None:
        T, h = self.table, self.h
        W = T.weights
        cls = np.asarray(cls, dtype=np.int64)
        cls = cls[self.row_of[cls] < 0]
        if cls.size == 0:
            return
        Z = self._matrix().tocsc() if self.z_sets else None
        was_linear = cls[self.state[cls] == LINEAR]
        if was_linear.size and self.z_cols:
            delta = Z[:, was_linear] @ W[was_linear]
            cols = np.array(self.z_cols, dtype=np.int32)
            cost = np.asarray(self.z_cost) + delta
            self.z_cost = cost.tolist()
            h.changeColsCost(cols.size, cols, cost)
        m = cls.size
        first_c = h.getNumCol()
        h.addCols(m, -W[cls], np.zeros(m), np.ones(m), 0, np.zeros(m, np.int32),
                  np.zeros(0, np.int32), np.zeros(0))
        # row i: c_i - sum of the joint poses seeing class i <= 0
        sub = Z[:, cls].T.tocsr() if self.z_cols else sp.csr_matrix((m, 0))
        zc = np.array(self.z_cols, dtype=np.int32)
        starts = (sub.indptr[:-1] + np.arange(m)).astype(np.int32)
        ind = np.empty(sub.nnz + m, np.int32)
        val = np.empty(sub.nnz + m)
        ind[starts] = first_c + np.arange(m)
        val[starts] = 1.0
        rest = np.ones(sub.nnz + m, dtype=bool)
        rest[starts] = False
        ind[rest] = zc[sub.indices] if sub.nnz else np.zeros(0, np.int32)
        val[rest] = -1.0
        first_r = h.getNumRow()
        h.addRows(m, np.full(m, -_inf()), np.zeros(m), ind.size, starts, ind, val)
        self.row_of[cls] = first_r + np.arange(m)
        self.state[cls] = ROW
        self.rows.extend(cls.tolist())

    def solution(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(prices (J,), convexity duals (G,), coverage of each class (J,))."""
        T = self.table
        sol = self.h.getSolution()
        dual = np.asarray(sol.row_dual)
        lam = np.where(self.state == LINEAR, T.weights, 0.0)
        q = np.asarray(self.rows, dtype=np.int64)
        lam[q] = np.maximum(0.0, -dual[self.row_of[q]])
        z = np.asarray(sol.col_value)[np.array(self.z_cols, dtype=np.int64)]
        s = self._matrix().T @ z if self.z_cols else np.zeros(T.A.shape[1])
        return lam, dual[:len(self.groups)], s


def pair_relaxation(table: VisibilityTable, lp: RowGenLP, deadline: float,
                    choice: np.ndarray | None = None, stop_at: float = -np.inf
                    ) -> tuple[float, bool, int, list[tuple[int, ...]]]:
    """(bound, converged, rounds, groups): the pair relaxation, started from the LP's state."""
    T = table
    lam0 = lp.prices()
    groups = pair_groups(T, lam0)
    # Start the master small: LP rows whose price sits at a box end go back to that end's
    # default (price 0: FREE, price W: LINEAR); row generation brings back what is needed.
    state = lp.state.copy()
    if START_SMALL:
        rows = np.asarray(lp.rows, dtype=np.int64)
        W = T.weights
        state[rows[lam0[rows] <= 1e-9 * W[rows]]] = FREE
        state[rows[lam0[rows] >= (1 - 1e-9) * W[rows]]] = LINEAR
    pm = PairMaster(T, groups, state, deadline)
    x = lp.x()
    init = []
    for g, grp in enumerate(groups):
        supp = [np.flatnonzero(x[T.offsets[n]:T.offsets[n + 1]] > SUPP_TOL) for n in grp]
        if choice is not None:
            supp = [np.union1d(s, [choice[n]]) for s, n in zip(supp, grp)]
        if len(grp) == 1:
            init += [(g, int(k), -1) for k in supp[0]]
        else:
            init += [(g, int(k), int(ll)) for k, ll in itertools.product(*supp)]
    pm.add_cols(init)
    best = np.inf
    rounds = 0
    tw = max(float(T.weights.sum()), 1.0)
    while time.monotonic() < deadline:
        rounds += 1
        if not _run(pm.h, deadline):
            return best, False, rounds, groups
        lam, u, s = pm.solution()
        b, tops = pair_value(T, groups, lam, top=COLS_PER_PAIR)
        best = min(best, b)
        if best <= stop_at:
            return best, False, rounds, groups
        # a joint pose improves the master when its priced view exceeds minus its pair's dual
        new = [(g, k, ll) for g, lst in enumerate(tops) for k, ll, v in lst
               if v > -u[g] + 1e-9 * tw]
        bad = _violated(pm.live, pm.state, s, 1, lp_bound.ROWS_PER_ROUND, T.weights)
        if not new and bad.size == 0:
            return best, True, rounds, groups
        pm.add_rows(bad)
        if pm.add_cols(new) == 0 and bad.size == 0:
            return best, True, rounds, groups
    return best, False, rounds, groups
