"""The network junction tree: which node holds which clique, and who talks to whom.

The model every node is given at start-up (paper §7, "Initialization") is a :class:`Layout`: the
BK cliques of the external junction tree (sets of cameras; the object state ``M`` is in every
clique), the tree's edges, and for each clique the cameras that hold a copy of it, in priority
order. :func:`make_layout` assigns copies so that every camera holds at least one clique with its
own pose and every clique has at least one holder (more with ``redundancy``).

Each node then builds the network junction tree from what it can see: the external tree's
neighbour relations and its current membership view (who is alive, since when).
:func:`build_tree` is a pure function of those, so nodes with the same view build the same tree
without a coordinator (link-state style):

* a clique's *primary* copy is held by its highest-priority live holder; nodes that restarted
  rank after those that did not, so a fresh copy never overrides a live one;
* other live copies hang off the primary as leaves whose separator is the whole clique;
* a clique with no live holder is bridged: the live cliques around each connected group of dead
  cliques are joined to the one with the smallest id (the separator is what they share, at least
  ``M``), so the survivors stay one tree;
* each connected component is rooted at its smallest clique id held by a node that did not just
  restart; parents are towards the root. Alignment (§7) flows from parents to children.

During a partition each side sees only itself and so builds its own tree; after the heal all
nodes see everyone again and rebuild the full tree.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

__all__ = ["OBJECT", "Layout", "NetworkTree", "build_tree", "make_layout"]

OBJECT = "M"
Inst = tuple[int, str]      # (clique id, holding node)


@dataclass(frozen=True)
class Layout:
    cameras: tuple[str, ...]
    cliques: tuple[tuple[str, ...], ...]
    edges: tuple[tuple[int, int], ...]
    hosts: tuple[tuple[str, ...], ...]

    def clique_vars(self, k: int) -> tuple[str, ...]:
        return (OBJECT, *self.cliques[k])

    def held_by(self, node: str) -> list[int]:
        return [k for k, h in enumerate(self.hosts) if node in h]

    @property
    def nodes(self) -> list[str]:
        """Cameras that hold a clique (a camera that never saw the object has no node)."""
        return [c for c in self.cameras if self.held_by(c)]

    def to_json(self) -> dict:
        return {"cameras": list(self.cameras), "cliques": [list(c) for c in self.cliques],
                "edges": [list(e) for e in self.edges], "hosts": [list(h) for h in self.hosts]}

    @staticmethod
    def from_json(doc: dict) -> Layout:
        return Layout(tuple(doc["cameras"]), tuple(tuple(c) for c in doc["cliques"]),
                      tuple((int(a), int(b)) for a, b in doc["edges"]),
                      tuple(tuple(h) for h in doc["hosts"]))


def make_layout(cameras: list[str], cliques: list[list[str]], edges: list[tuple[int, int]],
                *, owners: list[str] | None = None, redundancy: int = 1,
                stateless: tuple[str, ...] = (), partial: bool = False) -> Layout:
    """Assign clique copies to cameras.

    Parameters
    ----------
    cameras : every camera, in rank order (ties go to the earlier camera).
    cliques : camera names per external clique.
    edges : the external junction tree (clique index pairs).
    owners : the camera holding the primary copy of each clique (e.g. the BK tree's "clique of
        camera i"); default: spread over the member cameras.
    redundancy : copies of each clique (when it has that many member cameras).
    stateless : cameras in no clique that still observe (the gauge: its pose is fixed, its
        pixels condition M); each holds a copy of clique 0.
    partial : allow cameras that are in no clique (never observed): they hold nothing.
    """
    cameras = list(cameras)
    rank = {c: i for i, c in enumerate(cameras)}
    covered = {c for cl in cliques for c in cl} | set(owners or ()) | set(stateless)
    missing = [c for c in cameras if c not in covered]
    if missing and not partial:
        raise ValueError(f"cameras in no clique: {missing}")
    n = len(cliques)
    if owners is not None and (len(owners) != n or not set(owners) <= set(cameras)):
        raise ValueError(f"expected one owner camera per clique, got {owners}")
    for a, b in edges:
        if not (0 <= a < n and 0 <= b < n) or a == b:
            raise ValueError(f"bad junction tree edge ({a}, {b}) for {n} cliques")
    load = dict.fromkeys(cameras, 0)
    hosts: list[list[str]] = [[] for _ in cliques]
    # Primary holders: a member camera, spreading the load; smallest cliques first so that a
    # camera in a single clique is not pre-empted.
    for k in sorted(range(n), key=lambda k: (len(cliques[k]), k)):
        h = owners[k] if owners is not None else min(cliques[k], key=lambda c: (load[c], rank[c]))
        hosts[k].append(h)
        load[h] += 1
    # Every camera holds a clique with its own pose: a replica of its least-held clique.
    for c in cameras:
        if load[c] == 0 and c not in missing:
            mine = [k for k in range(n) if c in cliques[k]] or [0]
            k = min(mine, key=lambda k: (len(hosts[k]), k))
            hosts[k].append(c)
            load[c] += 1
    for _ in range(redundancy - 1):
        for k in range(n):
            spare = [c for c in cliques[k] if c not in hosts[k]]
            if spare:
                h = min(spare, key=lambda c: (load[c], rank[c]))
                hosts[k].append(h)
                load[h] += 1
    return Layout(tuple(cameras), tuple(tuple(c) for c in cliques),
                  tuple((int(a), int(b)) for a, b in edges), tuple(tuple(h) for h in hosts))


@dataclass
class NetworkTree:
    primary: dict[int, str]                      # live clique -> node holding its primary copy
    neighbours: dict[Inst, list[Inst]] = field(default_factory=dict)
    parent: dict[Inst, Inst | None] = field(default_factory=dict)
    root_of: dict[Inst, Inst] = field(default_factory=dict)

    def instances(self, node: str) -> list[Inst]:
        return sorted(i for i in self.neighbours if i[1] == node)

    def separator(self, layout: Layout, a: Inst, b: Inst) -> tuple[str, ...]:
        vb = set(layout.clique_vars(b[0]))
        return tuple(v for v in layout.clique_vars(a[0]) if v in vb)

    def edges(self) -> list[tuple[Inst, Inst]]:
        return sorted((a, b) for a, ns in self.neighbours.items() for b in ns if a < b)


def build_tree(layout: Layout, members: dict[str, int], step: int) -> NetworkTree:
    """The network junction tree seen with live ``members`` (name -> incarnation) at ``step``."""

    def fresh(node: str) -> bool:
        inc = members[node]
        return inc > 0 and step - inc < 2

    primary: dict[int, str] = {}
    copies: dict[int, list[str]] = {}
    for k, hs in enumerate(layout.hosts):
        live = sorted((h for h in hs if h in members),
                      key=lambda h: (members[h] > 0, members[h], hs.index(h)))
        if live:
            primary[k], copies[k] = live[0], live[1:]
    adj: dict[int, set[int]] = {k: set() for k in range(len(layout.cliques))}
    for a, b in layout.edges:
        adj[a].add(b)
        adj[b].add(a)
    clique_adj: dict[int, set[int]] = {k: set() for k in primary}
    for a, b in layout.edges:
        if a in primary and b in primary:
            clique_adj[a].add(b)
            clique_adj[b].add(a)
    # Bridge every connected group of dead cliques through its smallest live neighbour.
    seen: set[int] = set()
    for k in range(len(layout.cliques)):
        if k in primary or k in seen:
            continue
        group, border, todo = set(), set(), [k]
        while todo:
            d = todo.pop()
            if d in group:
                continue
            group.add(d)
            for nb in adj[d]:
                if nb in primary:
                    border.add(nb)
                else:
                    todo.append(nb)
        seen |= group
        if len(border) > 1:
            hub, *rest = sorted(border)
            for r in rest:
                clique_adj[hub].add(r)
                clique_adj[r].add(hub)
    tree = NetworkTree(primary)
    for k, node in primary.items():
        tree.neighbours[(k, node)] = [(j, primary[j]) for j in sorted(clique_adj[k])]
    for k, cs in copies.items():
        p = (k, primary[k])
        for c in cs:
            tree.neighbours[(k, c)] = [p]
            tree.neighbours[p].append((k, c))
    # Root each component and orient it (breadth first, so parents are towards the root).
    done: set[Inst] = set()
    for start in sorted(tree.neighbours):
        if start in done:
            continue
        comp, todo = [], [start]
        while todo:
            i = todo.pop()
            if i in done:
                continue
            done.add(i)
            comp.append(i)
            todo.extend(tree.neighbours[i])
        prim = [i for i in comp if primary[i[0]] == i[1]]
        root = min(prim, key=lambda i: (fresh(i[1]), i[0]))
        tree.parent[root] = None
        q = deque([root])
        while q:
            i = q.popleft()
            tree.root_of[i] = root
            for j in tree.neighbours[i]:
                if j not in tree.parent:
                    tree.parent[j] = i
                    q.append(j)
    return tree
