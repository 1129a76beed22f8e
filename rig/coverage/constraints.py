"""Optional constraint: a connected vision graph (the rig stays calibratable).

Two cameras *overlap* when at least ``min_overlap`` points that count are seen by both at their
chosen poses; the plan must keep the graph of overlaps connected, so that every camera can be
re-registered to the others from shared views (extrinsics from scene features need it).

The search handles it as a penalty that dominates coverage: a choice scores
``covered weight - total weight * (components - 1)``, so any connected choice beats every
disconnected one. For camera n at each of its poses the number of components follows from the
components of the graph without n and the ones n's pose touches (one sparse product gives n's
overlap with every other camera's current view). The MILP has no model of it: constrained
instances go to the search; the Lagrangian bound ignores the constraint and stays valid.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["VisionGraph", "components"]


def components(adj: np.ndarray) -> np.ndarray:
    """(N,) component label of each node of the boolean adjacency matrix (N, N)."""
    N = adj.shape[0]
    label = np.full(N, -1, dtype=np.int64)
    c = 0
    for s in range(N):
        if label[s] >= 0:
            continue
        stack = [s]
        label[s] = c
        while stack:
            u = stack.pop()
            for v in np.flatnonzero(adj[u] & (label < 0)):
                label[v] = c
                stack.append(int(v))
        c += 1
    return label


class VisionGraph:
    """The connectivity penalty for a :class:`rig.coverage.heuristic.Search`.

    ``counts`` (J,) are the points per class (overlap is counted in points, not weight).
    """

    def __init__(self, table, min_overlap: int) -> None:
        self.table = table
        self.min_overlap = int(min_overlap)
        self.penalty = float(table.total_weight) + 1.0
        self.counts = table.counts.astype(float)

    def _rows(self, choice: np.ndarray) -> sp.csr_matrix:
        T = self.table
        return T.A[T.offsets[:-1] + np.asarray(choice)]

    def adjacency(self, choice: np.ndarray) -> np.ndarray:
        R = self._rows(choice)
        overlap = (R.multiply(self.counts[None, :]) @ R.T).toarray()
        adj = overlap >= self.min_overlap
        np.fill_diagonal(adj, False)
        return adj

    def n_components(self, choice: np.ndarray) -> int:
        return int(components(self.adjacency(choice)).max()) + 1

    def cost(self, choice: np.ndarray) -> float:
        """The penalty of a choice: total weight per extra component."""
        return self.penalty * (self.n_components(choice) - 1)

    def pose_costs(self, n: int, choice: np.ndarray, block: sp.csr_matrix) -> np.ndarray:
        """(K_n,) penalty with camera n moved to each of its poses, the others fixed."""
        N = self.table.n_cameras
        if N == 1:
            return np.zeros(block.shape[0])
        others = np.array([m for m in range(N) if m != n])
        R = self._rows(choice)[others]
        overlap = (block.multiply(self.counts[None, :]) @ R.T).toarray()   # (K_n, N-1)
        adj = self.adjacency(choice)[np.ix_(others, others)]
        lab = components(adj)
        C = int(lab.max()) + 1
        member = np.zeros((others.size, C))
        member[np.arange(others.size), lab] = 1.0
        hits = ((overlap >= self.min_overlap).astype(float) @ member > 0).sum(axis=1)
        comps = np.where(hits > 0, C - hits + 1, C + 1)
        return self.penalty * (comps - 1)
