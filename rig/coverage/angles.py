"""Optional constraint: M-fold coverage with a minimum angle between two viewing rays.

Triangulating a point from two views is ill-conditioned when the rays from the two camera
centres to the point are nearly parallel (or nearly opposite). With ``min_ray_angle_deg = a``
in the instance (0 < a < 90, M >= 2), a point counts as covered only when

* at least M cameras see it (design section 3, with occlusion), and
* among the cameras that see it there is at least one *good pair* (n, m): the rays
  ``d_n = X - c_n`` and ``d_m = X - c_m`` make an angle in [a, 180 - a] degrees.

For M = 2 that is "the two rays" of the usual triangulation criterion; for M > 2 one good pair
among the M (or more) cameras suffices. The rule is monotone: one more camera seeing a point
never uncovers it. The angle test is written without ``arccos`` (robust, and fixed arithmetic
so that the solvers' table and the independent evaluator decide boundary cases alike)::

    |d_n . d_m| <= cos(a) |d_n| |d_m|        (theta in [a, 180 - a]  <=>  |cos theta| <= cos a)

A ray depends on the camera centre only, not on its pan or tilt, so whether a pair is good at a
point is fixed in advance; only *whether both see it* depends on the poses. The visibility table
refines its point classes by the good pairs too (:mod:`rig.coverage.visibility`), so a class
carries one set of good pairs, ``good`` (J, E) over the camera pairs ``pairs`` (E, 2).

Per camera n, :class:`Partners` lists for each class n can see the cameras m with (n, m) good
there; the search keeps how many of those currently see the class (``G[n]``). With ``cnt`` the
cameras seeing a class and ``pc`` the good pairs among them, moving camera n changes ``pc`` by
``G[n]`` on the classes it enters or leaves, and ``G`` by one on its partners there: every
solver quantity stays a sparse product or a gather.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["Partners", "bound_table", "covered_rule", "greedy_with_angle", "pair_counts",
           "rays_meet_angle"]


def rays_meet_angle(D1: np.ndarray, D2: np.ndarray, min_angle_deg: float) -> np.ndarray:
    """(P,) bool: the rays D1, D2 (P, 3) (camera centre to point) differ by a..180-a degrees."""
    cos_a = np.cos(np.deg2rad(min_angle_deg))
    dot = D1[:, 0] * D2[:, 0] + D1[:, 1] * D2[:, 1] + D1[:, 2] * D2[:, 2]
    n1 = np.sqrt(D1[:, 0] * D1[:, 0] + D1[:, 1] * D1[:, 1] + D1[:, 2] * D1[:, 2])
    n2 = np.sqrt(D2[:, 0] * D2[:, 0] + D2[:, 1] * D2[:, 1] + D2[:, 2] * D2[:, 2])
    return np.abs(dot) <= cos_a * (n1 * n2)


def covered_rule(cnt: np.ndarray, pc: np.ndarray, M: int) -> np.ndarray:
    """Covered: at least M cameras see the class and at least one good pair of them does."""
    return (cnt >= M) & (pc >= 1)


class Partners:
    """Per camera, its good partners on the classes it can see (see the module docstring).

    ``csr[n]`` (len(cols[n]), N): row = a class camera n can see at some pose (``cols[n]``,
    the same order as :func:`rig.coverage.heuristic.compact_blocks`), one entry per partner m
    with (n, m) good there. The search keeps ``G`` (N, J): ``G[m, j]`` = the good partners of
    m at class j that currently see j; it does not depend on m's own pose, and moving camera n
    changes it only on n's partners at the classes n leaves or enters (:meth:`flat`).
    """

    def __init__(self, table) -> None:
        T = table
        N = T.n_cameras
        self.J = T.A.shape[1]
        G = T.good.tocsc()
        per_cam: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(N)]
        for e, (a, b) in enumerate(T.pairs):
            cls = G.indices[G.indptr[e]:G.indptr[e + 1]].astype(np.int64)
            per_cam[a].append((cls, np.full(cls.size, b, np.int64)))
            per_cam[b].append((cls, np.full(cls.size, a, np.int64)))
        self.cols: list[np.ndarray] = []
        self.csr: list[sp.csr_matrix] = []
        for n in range(N):
            cols = np.unique(T.block(n).indices).astype(np.int64)
            self.cols.append(cols)
            col = np.concatenate([c for c, _ in per_cam[n]] or [np.zeros(0, np.int64)])
            m = np.concatenate([p for _, p in per_cam[n]] or [np.zeros(0, np.int64)])
            P = sp.csr_matrix((np.ones(col.size), (np.searchsorted(cols, col), m)),
                              shape=(cols.size, N))
            P.sort_indices()
            self.csr.append(P)
        self._pair_index = {(int(a), int(b)): e for e, (a, b) in enumerate(T.pairs)}
        self._G = G

    def flat(self, n: int, local_rows: np.ndarray) -> np.ndarray:
        """Flat indices ``m * J + j`` into G of n's partners m at the given classes of n."""
        P = self.csr[n]
        starts = P.indptr[local_rows]
        lens = P.indptr[local_rows + 1] - starts
        total = int(lens.sum())
        if total == 0:
            return np.zeros(0, np.int64)
        # concatenated ranges starts[i] .. starts[i] + lens[i]
        offs = np.repeat(starts - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
        idx = np.arange(total) + offs
        col = np.repeat(self.cols[n][local_rows], lens)
        return P.indices[idx].astype(np.int64) * self.J + col

    def partner_counts(self, S: np.ndarray) -> np.ndarray:
        """(N, J) int: ``G`` for the seen-matrix S (N, J) bool (each camera at one pose)."""
        N = S.shape[0]
        G = np.zeros(N * self.J, dtype=np.int64)
        for n in range(N):
            rows = np.flatnonzero(S[n, self.cols[n]])
            G[self.flat(n, rows)] += 1       # (m, j) pairs are distinct for one n
        return G.reshape(N, self.J)

    def pair_good(self, a: int, b: int) -> np.ndarray:
        """(J,) 0/1: the pair (a, b) is good at the class."""
        key = (min(a, b), max(a, b))
        out = np.zeros(self.J)
        e = self._pair_index.get(key)
        if e is not None:
            out[self._G.indices[self._G.indptr[e]:self._G.indptr[e + 1]]] = 1.0
        return out


def pair_counts(table, S: np.ndarray) -> np.ndarray:
    """(J,) the good pairs among the cameras that see each class (S (N, J) bool)."""
    G = table.good.tocsc()
    pc = np.zeros(table.A.shape[1], dtype=np.int64)
    for e, (a, b) in enumerate(table.pairs):
        cls = G.indices[G.indptr[e]:G.indptr[e + 1]]
        pc[cls] += S[a, cls] & S[b, cls]
    return pc


def greedy_with_angle(T, partners: Partners, compact: list, rng: np.random.Generator | None,
                      order_noise: float) -> np.ndarray:
    """The search's greedy start with the angle (one local pose index per camera).

    Repeatedly places the camera whose best pose earns most credit: per class not yet covered,
    its weight once if the class still lacks a count, and once more where the camera forms a
    good pair with a camera already placed. ``compact`` is
    :func:`rig.coverage.heuristic.compact_blocks`; ``order_noise`` > 0 perturbs the credit.
    """
    M = T.min_cameras
    J = T.A.shape[1]
    cnt = np.zeros(J, dtype=np.int64)
    pc = np.zeros(J, dtype=np.int64)
    G = np.zeros((T.n_cameras, J), dtype=np.int64)   # placed good partners seeing
    choice = np.zeros(T.n_cameras, dtype=np.int64)
    free = list(range(T.n_cameras))
    while free:
        best = (-np.inf, -1, -1)
        for n in free:
            cols, B, Wc = compact[n]
            g = G[n, cols]
            open_ = ~covered_rule(cnt[cols], pc[cols], M)
            credit = np.where(open_, Wc * ((cnt[cols] < M).astype(float) + (g >= 1)), 0.0)
            v = B @ credit
            if order_noise > 0 and rng is not None:
                v = v * (1.0 + order_noise * rng.random(v.size))
            k = int(np.argmax(v))
            if v[k] > best[0]:
                best = (v[k], n, k)
        _, n, k = best
        cols, B, _ = compact[n]
        local = B.indices[B.indptr[k]:B.indptr[k + 1]]
        row = cols[local]
        choice[n] = k
        pc[row] += G[n, row]
        G.reshape(-1)[partners.flat(n, local)] += 1
        cnt[row] += 1
        free.remove(n)
    return choice


def bound_table(table):
    """A table without the angle whose M-fold optimum bounds the angle-constrained one.

    Valid relaxations (each choice covers at least as much weight in the result):

    * a class with no good pair can never be covered: its weight is set to 0;
    * for M = 2 a class is covered exactly when a good pair sees it (two seers are then
      there), so camera n seeing class j matters only if n has a good partner at j: such
      entries of ``A`` are dropped (for M > 2 a third camera still counts, so they stay).

    The Lagrangian/LP bounds of :mod:`rig.coverage.bound` on the result are therefore valid
    (and tighter than on the unconstrained table). Returns ``table`` itself without the angle.
    """
    from rig.coverage.visibility import VisibilityTable

    T = table
    if T.good is None:
        return T
    has_pair = np.asarray(T.good.sum(axis=1)).ravel() > 0
    weights = np.where(has_pair, T.weights, 0.0)
    A = T.A
    if T.min_cameras == 2:
        N = T.n_cameras
        J = A.shape[1]
        has_partner = np.zeros((N, J), dtype=bool)
        G = T.good.tocsc()
        for e, (a, b) in enumerate(T.pairs):
            cls = G.indices[G.indptr[e]:G.indptr[e + 1]]
            has_partner[a, cls] = True
            has_partner[b, cls] = True
        cam_of_row = np.repeat(np.arange(N), np.diff(T.offsets))
        coo = A.tocoo()
        keep = has_partner[cam_of_row[coo.row], coo.col]
        A = sp.csr_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])), shape=A.shape)
        A.sort_indices()
    return VisibilityTable(
        names=T.names, pan_deg=T.pan_deg, tilt_deg=T.tilt_deg, offsets=T.offsets, A=A,
        weights=weights, counts=T.counts, point_class=T.point_class,
        point_weights=T.point_weights, excluded=T.excluded, total_weight=T.total_weight,
        total_count=T.total_count, min_cameras=T.min_cameras)
