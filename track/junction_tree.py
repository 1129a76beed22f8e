"""The junction tree of camera cliques for the Boyen-Koller filter (paper section 6, Fig. 5a).

Cliques are sets of cameras; the object state M belongs to every clique and every separator
implicitly (and, in track.bk, the object's last few positions). Cameras are grouped by *coarse
topology* (the paper's footnote 5: gross topology, not the precise poses). The default
("chain") is the order in which the marker first reaches the cameras, with a window of K
consecutive cameras per clique: a path-shaped junction tree.

The alternative ("tree") uses co-observation: two cameras are neighbours when they see the
object within ``window`` steps of each other. A maximum spanning tree of that graph, rooted at
the camera that watches the object most with the first one, gives each camera a parent; the
clique of camera i is i with its K-1 nearest ancestors, and clique(i) is joined to
clique(parent(i)). A camera then appears exactly in the cliques of itself and of its
descendants within K-1 generations, a connected subtree: the running intersection property
holds by construction (checked by :meth:`JunctionTree.check`). For the paper's BK (no lags,
never re-linearised) it is the better choice where many cameras watch the object at once (the
mixed room) and much the worse in the corridor and the overhead grid (docs/benchmarks/
slat_bk.md), so "chain" is this function's default and the distributed filter's. With the
lags and the re-linearisation of :func:`track.slat.run_bk` the tree is level with the chain
there and keeps more of BK's ellipses honest in the mixed room (88-90 % inside over noise
draws, against 73-76 %), so run_bk uses it
(:data:`track.slat.CLIQUES`; docs/benchmarks/slat.md, "Cliques").
"blocks" (disjoint groups, separators holding M only) is the structure of BK's conservative
roll-up.

Everything is plain tuples of ints, so a tree can be sent as JSON.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

__all__ = ["JunctionTree", "build_junction_tree", "coobservation"]


@dataclass(frozen=True)
class JunctionTree:
    """cliques[k]: camera indices of clique k (M implied); edges: (k, l) clique pairs."""

    cliques: tuple[tuple[int, ...], ...]
    edges: tuple[tuple[int, int], ...]

    def neighbours(self, k: int) -> list[int]:
        return [b if a == k else a for a, b in self.edges if k in (a, b)]

    def separator(self, k: int, l: int) -> tuple[int, ...]:
        """Cameras shared by adjacent cliques k and l (M is always shared too)."""
        s = set(self.cliques[l])
        return tuple(c for c in self.cliques[k] if c in s)

    def home(self, cam: int) -> int:
        """The clique that conditions on ``cam``'s observations (the first holding it)."""
        for k, c in enumerate(self.cliques):
            if cam in c:
                return k
        raise KeyError(f"camera {cam} is in no clique")

    def cameras(self) -> list[int]:
        return sorted({c for cl in self.cliques for c in cl})

    def sweep(self, root: int) -> list[tuple[int, int]]:
        """Edges (from, to) in breadth-first order away from ``root``: one message each."""
        out, seen, q = [], {root}, deque([root])
        while q:
            k = q.popleft()
            for n in self.neighbours(k):
                if n not in seen:
                    seen.add(n)
                    out.append((k, n))
                    q.append(n)
        return out

    def check(self) -> None:
        """Raise ValueError unless this is a tree with the running intersection property."""
        n = len(self.cliques)
        if len(self.edges) != max(n - 1, 0) or len(self.sweep(0)) != max(n - 1, 0):
            raise ValueError("the clique graph is not a tree")
        for cam in self.cameras():
            holders = {k for k, c in enumerate(self.cliques) if cam in c}
            start = next(iter(holders))
            reach, q = {start}, deque([start])
            while q:
                k = q.popleft()
                for nb in self.neighbours(k):
                    if nb in holders and nb not in reach:
                        reach.add(nb)
                        q.append(nb)
            if reach != holders:
                raise ValueError(f"camera {cam} breaks the running intersection property")

    def to_json(self) -> dict:
        return {"cliques": [list(c) for c in self.cliques], "edges": [list(e) for e in self.edges]}


def coobservation(t: np.ndarray, cam: np.ndarray, n_cams: int, window: int = 3) -> np.ndarray:
    """(C, C) counts of observation pairs of two cameras at most ``window`` steps apart."""
    W = np.zeros((n_cams, n_cams))
    order = np.argsort(t, kind="stable")
    ts, cs = t[order], cam[order]
    j0 = 0
    for i in range(len(ts)):
        while ts[i] - ts[j0] > window:
            j0 += 1
        for j in range(j0, i):
            if cs[j] != cs[i]:
                W[cs[i], cs[j]] += 1
                W[cs[j], cs[i]] += 1
    return W


def build_junction_tree(t: np.ndarray, cam: np.ndarray, n_cams: int, clique_size: int,
                        root: int | None = None, exclude: tuple[int, ...] = (),
                        window: int = 3, strategy: str = "chain") -> JunctionTree:
    """Cliques of ``clique_size`` cameras from the coarse topology of the rows (t, cam).

    ``strategy``: ``"chain"`` (default) orders the cameras as the marker first reaches them
    and slides a window of K cameras along that order; ``"tree"`` hangs the cameras from a
    maximum spanning tree of co-observation counts and gives each camera its K-1 nearest
    ancestors; ``"spectral"`` slides the window along the Fiedler order of the co-observation
    graph; ``"blocks"`` cuts the first-sighting order into disjoint groups of K (separators
    hold M only, for :class:`track.bk.BKFilter`'s conservative roll-up).
    ``root``: the camera the tree hangs from (default: the first observed);
    ``exclude``: cameras that carry no state (the gauge camera), left out of every clique.
    Cameras never observed are in no clique.
    """
    if clique_size < 1:
        raise ValueError("clique size must be at least 1")
    seen = sorted(set(int(c) for c in cam))
    if not seen:
        return JunctionTree(((),), ())
    if strategy in ("chain", "spectral"):
        first = {c: int(t[cam == c].min()) for c in seen}
        order = [c for c in sorted(seen, key=lambda c: (first[c], c)) if c not in exclude]
        if strategy == "spectral" and len(order) > 2:
            # Fiedler order of the co-observation graph: strongly co-observing cameras
            # end up next to each other
            W = coobservation(t, cam, n_cams, window)[np.ix_(order, order)]
            W = W + 1e-6
            np.fill_diagonal(W, 0)
            Lap = np.diag(W.sum(1)) - W
            vec = np.linalg.eigh(Lap)[1][:, 1]
            order = [order[k] for k in np.argsort(vec, kind="stable")]
        if len(order) <= clique_size:
            return JunctionTree((tuple(order),), ())
        cl = tuple(tuple(order[i:i + clique_size]) for i in range(len(order) - clique_size + 1))
        tree = JunctionTree(cl, tuple((i, i + 1) for i in range(len(cl) - 1)))
        tree.check()
        return tree
    if strategy == "blocks":
        # disjoint groups of K cameras in first-sighting order, joined in a path whose
        # separators hold M only: the structure BKFilter(conservative=True) needs
        first = {c: int(t[cam == c].min()) for c in seen}
        order = [c for c in sorted(seen, key=lambda c: (first[c], c)) if c not in exclude]
        cl = tuple(tuple(order[i:i + clique_size]) for i in range(0, len(order), clique_size))
        tree = JunctionTree(cl or ((),), tuple((i, i + 1) for i in range(len(cl) - 1)))
        tree.check()
        return tree
    if strategy != "tree":
        raise ValueError("strategy must be 'tree', 'chain', 'spectral' or 'blocks', "
                         f"got {strategy!r}")
    root = int(cam[np.argmin(t)]) if root is None else root
    W_all = coobservation(t, cam, n_cams, window)
    if root in exclude:
        # a stateless root (the gauge) would leave an empty clique and take a slot from each
        # of its children: hang the tree from the camera that watches the object with it most
        # (ties: the first to see the object)
        rest = [c for c in seen if c not in exclude]
        if rest:
            first_t = {c: int(t[cam == c].min()) for c in rest}
            root = max(rest, key=lambda c: (W_all[root, c], -first_t[c], -c))
    seen = [c for c in seen if c not in exclude]
    if not seen:
        return JunctionTree(((),), ())
    if len(seen) <= clique_size:
        return JunctionTree((tuple(seen),), ())
    W = W_all[np.ix_(seen, seen)]
    # keep the graph connected: a tiny weight for temporal proximity between every pair
    first = {c: t[cam == c] for c in seen}
    n = len(seen)
    gap = np.zeros((n, n))
    for a in range(n):
        ta = first[seen[a]]
        for b in range(a + 1, n):
            tb = first[seen[b]]
            idx = np.clip(np.searchsorted(tb, ta), 1, len(tb) - 1) if len(tb) > 1 else 0
            d = np.min(np.abs(ta - tb[idx])) if len(tb) > 1 else np.min(np.abs(ta - tb[0]))
            if len(tb) > 1:
                d = min(d, np.min(np.abs(ta - tb[idx - 1])))
            gap[a, b] = gap[b, a] = d
    score = W + 1e-3 / (1.0 + gap)
    np.fill_diagonal(score, 0)
    # maximum spanning tree = minimum spanning tree of (big - score)
    cost = np.where(score > 0, score.max() + 1.0 - score, 0.0)
    rows, cols = np.nonzero(np.triu(cost))
    mst = minimum_spanning_tree(coo_matrix((cost[rows, cols], (rows, cols)), shape=(n, n)))
    sym = mst + mst.T
    r = seen.index(root) if root in seen else 0
    order, pred = breadth_first_order(sym, r, directed=False, return_predecessors=True)
    parent = {seen[i]: (seen[pred[i]] if pred[i] >= 0 else None) for i in order}
    clique_of: dict[int, int] = {}
    cliques: list[tuple[int, ...]] = []
    edges: list[tuple[int, int]] = []
    for i in order:
        c = seen[i]
        members, p = [c], parent[c]
        while p is not None and len(members) < clique_size:
            members.append(p)
            p = parent[p]
        clique_of[c] = len(cliques)
        cliques.append(tuple(m for m in members if m not in exclude))
        if parent[c] is not None:
            edges.append((clique_of[parent[c]], clique_of[c]))
    tree = JunctionTree(tuple(cliques), tuple(edges))
    tree.check()
    return tree
