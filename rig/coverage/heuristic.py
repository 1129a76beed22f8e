"""Large-instance solver: greedy start, exact best-response local search, perturbation restarts.

One pose per camera (a partition matroid) and M-fold coverage. The moves are cheap because the
objective is linear in one camera's choice once the others are fixed: with ``cnt`` the number of
the *other* cameras that see each class, camera n's pose k covers
``covered_by_others + sum_j W_j [cnt_j == M - 1] A[n,k,j]`` -- one sparse matrix-vector
product gives the exact value of every pose of camera n.

* Greedy (M = 1: the classic 1/2-approximation for a partition matroid; M >= 2: greedy on the
  fractional credit ``min(cnt, M) / M``, since no single camera completes an M-fold point).
* Local search: best response camera by camera until no camera improves, then pair moves
  (two cameras that see common points re-chosen jointly, exactly) until no pair improves.
* Iterated local search until the deadline: jump a random camera and a neighbour to random
  poses, or nudge 1-3 cameras of a neighbourhood by one pan or tilt step; repair by a work-list
  local search (only cameras whose neighbours moved are re-examined); threshold acceptance
  (up to ``ACCEPT_WORSE`` worse early on, nothing at the end); the best state is kept apart.

With a minimum ray angle (:mod:`rig.coverage.angles`) the state also keeps which camera sees
which class (``S``), the good pairs among a class's seers (``pc``) and, per camera, how many
of its good partners see each class (``G``); a camera's gains stay
one sparse product (a class is completed by camera n when, without n, it lacks only n's count
or only a good pair that n forms with a current seer), and pair moves stay exact (the covered
indicator of each class for the four seen/unseen combinations of the two cameras).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from rig.coverage.angles import Partners, covered_rule, greedy_with_angle, pair_counts
from rig.coverage.constraints import VisionGraph
from rig.coverage.visibility import VisibilityTable

__all__ = ["PAIR_MAX_NNZ", "Search", "greedy", "local_search", "solve_heuristic"]

PAIR_MAX_NNZ = 4_000_000
ACCEPT_WORSE = 0.002      # threshold acceptance: up to 0.2 % worse at the start, 0 at the end


@dataclass
class Search:
    """A choice (one local pose index per camera) with its class counts, kept consistent."""

    table: VisibilityTable
    choice: np.ndarray
    graph: VisionGraph | None = None     # optional connectivity penalty
    cnt: np.ndarray = field(init=False)
    blocks: list[sp.csr_matrix] = field(init=False)

    def __post_init__(self) -> None:
        T = self.table
        self.blocks = [T.block(n) for n in range(T.n_cameras)]
        self.compact = compact_blocks(T)
        self.choice = np.asarray(self.choice, dtype=np.int64).copy()
        self.cnt = T.counts_of(self.choice).astype(np.int64)
        self.partners = partners_of(T)
        if self.partners is not None:
            self.S = T.sees(self.choice)                    # (N, J) camera sees class
            self.pc = pair_counts(T, self.S)                # (J,) good pairs among seers
            self.G = self.partners.partner_counts(self.S)   # (N, J) good partners seeing

    @property
    def value(self) -> float:
        """Covered weight."""
        M = self.table.min_cameras
        if self.partners is None:
            return float(self.table.weights[self.cnt >= M].sum())
        return float(self.table.weights[covered_rule(self.cnt, self.pc, M)].sum())

    @property
    def score(self) -> float:
        """What the search maximises: covered weight minus the constraint penalty."""
        if self.graph is None:
            return self.value
        return self.value - self.graph.cost(self.choice)

    def row(self, n: int, k: int) -> np.ndarray:
        b = self.blocks[n]
        return b.indices[b.indptr[k]:b.indptr[k + 1]]

    def set(self, n: int, k: int) -> None:
        if k == self.choice[n]:
            return
        old, new = self.row(n, self.choice[n]), self.row(n, k)
        if self.partners is not None:
            _, B, _ = self.compact[n]
            k0 = self.choice[n]
            # G[n] (n's good partners seeing a class) does not depend on n's own pose
            self.pc[old] -= self.G[n, old]
            self.pc[new] += self.G[n, new]
            Gf = self.G.reshape(-1)
            Gf[self.partners.flat(n, B.indices[B.indptr[k0]:B.indptr[k0 + 1]])] -= 1
            Gf[self.partners.flat(n, B.indices[B.indptr[k]:B.indptr[k + 1]])] += 1
            self.S[n, old] = False
            self.S[n, new] = True
        self.cnt[old] -= 1
        self.cnt[new] += 1
        self.choice[n] = k

    def gains(self, n: int) -> np.ndarray:
        """(K_n,) covered weight with camera n at each pose, minus what the others cover."""
        M = self.table.min_cameras
        cols, B, Wc = self.compact[n]
        cnt = self.cnt[cols]
        k = self.choice[n]
        if self.partners is not None:
            mine = self.S[n, cols]
            cnt = cnt - mine
            g = self.G[n, cols]
            pc = self.pc[cols] - mine * g
            completes = ((cnt + 1 >= M) & ((pc >= 1) | (g >= 1))
                         & ~((cnt >= M) & (pc >= 1)))
            return B @ np.where(completes, Wc, 0.0)
        cnt[B.indices[B.indptr[k]:B.indptr[k + 1]]] -= 1
        return B @ np.where(cnt == M - 1, Wc, 0.0)

    def best_response(self, n: int, rng: np.random.Generator | None = None) -> bool:
        """Move camera n to its best pose; True if the value went up."""
        g = self.gains(n)
        if self.graph is not None:
            g = g - self.graph.pose_costs(n, self.choice, self.blocks[n])
        cur = g[self.choice[n]]
        best = g.max()
        if best <= cur + 1e-9 * max(1.0, abs(cur)):
            return False
        ties = np.flatnonzero(g >= best - 1e-12 * max(1.0, abs(best)))
        self.set(n, int(ties[0] if rng is None else rng.choice(ties)))
        return True

    def pair_move(self, a: int, b: int) -> bool:
        """Re-choose cameras a and b jointly (exactly); True if the value went up."""
        ea, eb, d = self._pair_terms(a, b)
        nz = np.flatnonzero(d)
        Ba, Bb = self.blocks[a], self.blocks[b]
        val = (Ba @ ea)[:, None] + (Bb @ eb)[None, :]
        if nz.size:
            Ca = Ba[:, nz]
            Cb = Bb[:, nz]
            val = val + (Ca.multiply(d[nz][None, :]) @ Cb.T).toarray()
        cur = val[self.choice[a], self.choice[b]]
        ka, kb = np.unravel_index(int(np.argmax(val)), val.shape)
        if val[ka, kb] <= cur + 1e-9 * max(1.0, abs(cur)):
            return False
        self.set(a, int(ka))
        self.set(b, int(kb))
        return True

    def _pair_terms(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(J,) x3: covered weight gained by a alone, by b alone, and the interaction.

        With the others fixed, class j is covered as c(s_a, s_b) for the four seen/unseen
        combinations; value = c00 + (c10 - c00) s_a + (c01 - c00) s_b
        + (c11 - c10 - c01 + c00) s_a s_b, weighted.
        """
        M = self.table.min_cameras
        W = self.table.weights
        if self.partners is None:
            cnt = self.cnt.copy()
            cnt[self.row(a, self.choice[a])] -= 1
            cnt[self.row(b, self.choice[b])] -= 1
            e1 = np.where(cnt == M - 1, W, 0.0)          # need one more camera
            e2 = np.where(cnt == M - 2, W, 0.0)          # need both
            return e1, e1, e2 - e1
        P = self.partners
        sa, sb = self.S[a].astype(float), self.S[b].astype(float)
        ga, gb = self.G[a].astype(float), self.G[b].astype(float)
        gab = P.pair_good(a, b)
        cnt0 = self.cnt - sa - sb
        pc0 = self.pc - sa * ga - sb * gb + sa * sb * gab      # pairs with neither a nor b
        ga0, gb0 = ga - sb * gab, gb - sa * gab                # partners other than b / a

        def cov(x: float, y: float) -> np.ndarray:
            ok = (cnt0 + x + y >= M) & (pc0 + x * ga0 + y * gb0 + x * y * gab >= 1)
            return ok.astype(float)

        c00, c10, c01, c11 = cov(0, 0), cov(1, 0), cov(0, 1), cov(1, 1)
        return W * (c10 - c00), W * (c01 - c00), W * (c11 - c10 - c01 + c00)


def partners_of(table: VisibilityTable) -> Partners | None:
    """The angle constraint's partner lists (cached on the table), None without the angle."""
    if table.good is None:
        return None
    cached = getattr(table, "_partners", None)
    if cached is None:
        cached = Partners(table)
        table._partners = cached
    return cached


def compact_blocks(table: VisibilityTable) -> list[tuple[np.ndarray, sp.csr_matrix, np.ndarray]]:
    """Per camera (columns it can see, its block on those columns only, their weights).

    Cached on the table: gains then touch only the classes a camera can see, not all of them.
    """
    cached = getattr(table, "_compact", None)
    if cached is not None:
        return cached
    out = []
    for n in range(table.n_cameras):
        b = table.block(n)
        cols = np.unique(b.indices)
        local = np.searchsorted(cols, b.indices).astype(np.int32)
        B = sp.csr_matrix((b.data, local, b.indptr), shape=(b.shape[0], cols.size))
        out.append((cols, B, table.weights[cols]))
    table._compact = out
    return out


def greedy(table: VisibilityTable, rng: np.random.Generator | None = None,
           order_noise: float = 0.0) -> np.ndarray:
    """Greedy start: repeatedly give the camera whose best pose adds most its pose.

    ``order_noise`` > 0 perturbs the gains multiplicatively (randomised restarts).
    """
    T = table
    if T.good is not None:
        return greedy_with_angle(T, partners_of(T), compact_blocks(T), rng, order_noise)
    M = T.min_cameras
    blocks = [T.block(n) for n in range(T.n_cameras)]
    cnt = np.zeros(T.A.shape[1], dtype=np.int64)
    choice = np.zeros(T.n_cameras, dtype=np.int64)
    free = list(range(T.n_cameras))
    while free:
        # M = 1: the exact marginal gain; M >= 2: one M-th of a point per camera it still needs
        v = np.where(cnt < M, T.weights, 0.0)
        best = (-np.inf, -1, -1)
        for n in free:
            g = blocks[n] @ v
            if order_noise > 0 and rng is not None:
                g = g * (1.0 + order_noise * rng.random(g.size))
            k = int(np.argmax(g))
            if g[k] > best[0]:
                best = (g[k], n, k)
        _, n, k = best
        choice[n] = k
        b = blocks[n]
        cnt[b.indices[b.indptr[k]:b.indptr[k + 1]]] += 1
        free.remove(n)
    return choice


def overlap_graph(table: VisibilityTable) -> list[np.ndarray]:
    """Per camera, the other cameras that can see a class in common (any poses)."""
    T = table
    N = T.n_cameras
    cam_of_row = np.repeat(np.arange(N), np.diff(T.offsets))
    S = sp.csr_matrix((np.ones(T.A.shape[0]), (cam_of_row, np.arange(T.A.shape[0]))),
                      shape=(N, T.A.shape[0])) @ T.A          # (N, J) poses of n seeing j
    S.data[:] = 1.0
    O = (S @ S.T).toarray()
    np.fill_diagonal(O, 0)
    return [np.flatnonzero(O[n] > 0) for n in range(N)]


def repair(s: Search, dirty: list[int], neighbours: list[np.ndarray], deadline: float,
           rng: np.random.Generator | None = None) -> None:
    """Best responses from a work list: only cameras whose neighbours moved are re-examined.

    A camera's best response depends only on the counts of classes it can see, which change
    only when a camera sharing some of them moves; when the list is empty no single camera can
    improve (the same local optimum a full sweep reaches, at a fraction of the cost).
    """
    queue = deque(dirty)
    queued = set(dirty)
    while queue and time.monotonic() < deadline:
        n = queue.popleft()
        queued.discard(n)
        if s.best_response(n, rng):
            for m in neighbours[n]:
                if m not in queued:
                    queue.append(int(m))
                    queued.add(int(m))


def local_search(s: Search, deadline: float, pairs: bool = True,
                 neighbours: list[np.ndarray] | None = None,
                 rng: np.random.Generator | None = None) -> None:
    """Best responses until none improves, then pair moves (if asked) until none improves."""
    N = s.table.n_cameras
    while time.monotonic() < deadline:
        improved = False
        order = np.arange(N) if rng is None else rng.permutation(N)
        for n in order:
            improved |= s.best_response(int(n), rng)
        if improved:
            continue
        if not pairs or neighbours is None:
            return
        for a in (np.arange(N) if rng is None else rng.permutation(N)):
            for b in neighbours[a]:
                if b > a and s.pair_move(int(a), int(b)):
                    improved = True
                if time.monotonic() >= deadline:
                    return
        if not improved:
            return


def solve_heuristic(table: VisibilityTable, time_limit_s: float, seed: int = 0,
                    init: np.ndarray | None = None, stop_at: float | None = None,
                    min_overlap: int = 0) -> tuple[np.ndarray, float, dict]:
    """Best choice found within ``time_limit_s`` (and its covered weight, and statistics).

    ``stop_at``: stop as soon as the value reaches it (a proven upper bound).
    ``min_overlap`` > 0: keep the vision graph connected (:mod:`rig.coverage.constraints`);
    ``stats["components"]`` tells whether that succeeded (1).
    """
    t0 = time.monotonic()
    deadline = t0 + time_limit_s
    rng = np.random.default_rng(seed)
    T = table
    neighbours = overlap_graph(T)
    starts = [greedy(T)] if init is None else [np.asarray(init), greedy(T)]
    best_choice, best_val = None, -np.inf
    # Pair moves cost a sparse product per pair: worth it on mid-size tables only.
    graph = VisionGraph(T, min_overlap) if min_overlap > 0 else None
    pairs = T.A.nnz <= PAIR_MAX_NNZ and graph is None    # pair moves know no penalty
    if graph is not None:
        # connectivity may need cameras that do not overlap yet: every camera is a neighbour
        neighbours = [np.array([m for m in range(T.n_cameras) if m != n])
                      for n in range(T.n_cameras)]
    for c in starts:
        s = Search(T, c, graph)
        # the first single-move local search always completes (a plan is never worse than
        # greedy + local search, even when the time is gone); pair moves only within time
        local_search(s, float("inf"), pairs=False, neighbours=neighbours)
        local_search(s, deadline, pairs=pairs, neighbours=neighbours)
        if s.score > best_val:
            best_choice, best_val = s.choice.copy(), s.score
    stats = {"restarts": 0, "improved": 0, "after_local_search": best_val}
    s = Search(T, best_choice, graph)
    cur_val = best_val
    N = T.n_cameras
    n_tilt = [np.unique(T.tilt_deg[n]).size for n in range(N)]
    span = max(deadline - time.monotonic(), 1e-9)
    t_start = time.monotonic()
    while time.monotonic() < deadline:
        if stop_at is not None and best_val >= stop_at - 1e-9:
            break
        stats["restarts"] += 1
        saved = s.choice.copy()
        n = int(rng.integers(N))
        pool = [n, *map(int, neighbours[n])]
        if rng.random() < 0.5:
            # jump: a camera and a neighbour to random poses
            group = [n] + ([int(rng.choice(neighbours[n]))] if neighbours[n].size else [])
            for m in group:
                s.set(m, int(rng.integers(T.n_poses(m))))
        else:
            # nudge: 1-3 cameras of a neighbourhood one pan or tilt step
            group = list(rng.choice(pool, size=min(len(pool), int(rng.integers(1, 4))),
                                    replace=False))
            for m in map(int, group):
                nt = n_tilt[m]
                i, j = divmod(int(s.choice[m]), nt)
                if rng.random() < 0.5:
                    i = int(np.clip(i + rng.choice((-1, 1)), 0, T.n_poses(m) // nt - 1))
                else:
                    j = int(np.clip(j + rng.choice((-1, 1)), 0, nt - 1))
                s.set(m, i * nt + j)
        dirty = sorted({int(m) for g in group for m in (g, *neighbours[int(g)])})
        repair(s, dirty, neighbours, deadline, rng)
        # threshold acceptance: a slightly worse state may be kept (the threshold shrinks to
        # zero by the deadline); the best state is kept apart
        frac = (time.monotonic() - t_start) / span
        tau = ACCEPT_WORSE * best_val * max(0.0, 1.0 - frac)
        if s.score > best_val + 1e-12:
            local_search(s, deadline, pairs=pairs, neighbours=neighbours)
            best_val, best_choice = s.score, s.choice.copy()
            stats["improved"] += 1
        if s.score >= cur_val - tau:
            cur_val = s.score
        else:
            for m in range(N):
                s.set(m, int(saved[m]))
    if graph is not None:
        stats["components"] = graph.n_components(best_choice)
    return best_choice, table.value(best_choice), stats
