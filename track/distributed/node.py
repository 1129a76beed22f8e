"""One camera node of the distributed BK filter (paper §7).

A node holds copies of one or more cliques of the external junction tree (at least one with its
own pose). Each time step runs ``epochs`` epochs of message passing and then ends:

* **start of step** (epoch 0): prediction and roll-up of every local clique marginal (eq. 13),
  locally; then the evidence of this camera's observations is computed once, from the node's
  prior marginal over ``M`` and its pose (the linearisation point).
* **each epoch**: over every edge of the network junction tree the node sends the evidence of
  its side of the tree, in the form

      delta[i->j] = marg_S(A_i + L_i + sum_{k != j} delta[k->i]) - marg_S(A_i)

  (information form; ``A_i`` the aligned prior of clique i, ``L_i`` its local evidence, ``S`` the
  separator). Since the prior is a calibrated BK belief, the belief ``A_i + L_i + sum delta`` is
  at every moment the exact BK posterior given the observations whose messages have arrived:
  a principled approximation even while messages are lost or nodes are dead, and the exact
  centralised BK update once every message got through (robust message passing, [11]).
* **alignment**: lost messages can leave neighbours with different priors over their separator.
  A parent also sends its aligned separator prior ``pi = marg_S(A_parent)``; the child replaces
  its own separator marginal by it, ``A_child = prior_child - marg_S(prior_child) + pi``; a
  camera block only the child knows goes up instead (the parent adopts it with the child's
  conditional). After one step in which the messages get through, every edge agrees and the
  network again represents one joint distribution (§7, "Aligning inconsistent beliefs").
  Should too few epochs leave a belief improper, the node keeps its aligned prior and its own
  evidence for that step (``_valid_belief``).
* **delivery**: each edge's content has a version and each message acknowledges the last version
  received the other way, so a node resends until acknowledged and then goes quiet: lost
  messages are repaired, unchanged ones cost only a small acknowledgement once.

A node that restarts after a crash starts from the prior, contributes no evidence in its first
step, and ranks after the surviving copies of its cliques, so that it is aligned to them instead
of overriding them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.errors import FormatError
from track.distributed import protocol
from track.distributed.gaussian import Canonical
from track.distributed.model import FilterModel
from track.distributed.spanning_tree import OBJECT, Layout, NetworkTree, build_tree
from track.distributed.transport import Transport

__all__ = ["Node"]

log = logging.getLogger(__name__)
Inst = tuple[int, str]


@dataclass
class _Edge:
    version: int = 0                 # of what this node sends on the edge
    content: tuple[Canonical | None, Canonical | None] | None = None
    acked: int = 0                   # highest version of ours the other side confirmed
    their_version: int = 0           # highest version of theirs we received
    acked_sent: int = 0              # highest of theirs we confirmed
    delta_in: Canonical | None = None
    prior_in: Canonical | None = None


@dataclass
class _Clique:
    k: int
    variables: tuple[str, ...]
    prior: Canonical
    evidence: Canonical = field(default_factory=Canonical.empty)
    belief: Canonical | None = None
    edges: dict[Inst, _Edge] = field(default_factory=dict)


class Node:
    """The filter state and message logic of one camera; transport-agnostic.

    Parameters
    ----------
    name : this camera.
    layout : the global model (cliques, edges, holders).
    model : block sizes, evidence, roll-up, readout.
    transport : where messages go; ``members()`` is the membership view.
    observations : step -> (n, 2) pixels this camera saw.
    incarnation : the step at which this copy of the node started (0, or the restart step).
    """

    def __init__(self, name: str, layout: Layout, model: FilterModel, transport: Transport,
                 observations: dict[int, np.ndarray], *, incarnation: int = 0) -> None:
        self.name, self.layout, self.model, self.transport = name, layout, model, transport
        self.observations = observations
        self.incarnation = int(incarnation)
        self.step, self.epoch = -1, 0
        self.tree: NetworkTree | None = None
        self.cliques: dict[int, _Clique] = {
            k: _Clique(k, layout.clique_vars(k), model.initial(layout.clique_vars(k)))
            for k in layout.held_by(name)}
        if not self.cliques:
            raise ValueError(f"node {name} holds no clique")
        self.own = next((k for k in self.cliques if name in layout.cliques[k]),
                        min(self.cliques))
        self.dropped_bad = 0
        self.improper = 0            # end-of-step beliefs that had to fall back
        self._future: list[dict[str, Any]] = []
        self._dirty = True
        self._tree_key: tuple | None = None
        self.counters = {"sent": 0, "sent_bytes": 0}

    # ---- messages in ------------------------------------------------------------------------
    def receive(self, payload: bytes) -> None:
        try:
            msg = protocol.decode(payload)
        except FormatError as exc:
            self.dropped_bad += 1
            log.debug("%s: dropped a malformed message: %s", self.name, exc)
            return
        if msg["type"] == "bp":
            self._on_bp(msg)

    def _on_bp(self, msg: dict[str, Any]) -> None:
        if msg["dst"] != self.name or msg["dst_inst"] not in self.cliques:
            return
        if msg["step"] > self.step:
            self._future.append(msg)
            return
        if msg["step"] < self.step:
            return          # evidence of a finished step: its information is already rolled up
        c = self.cliques[msg["dst_inst"]]
        e = c.edges.setdefault((msg["src_inst"], msg["src"]), _Edge())
        e.acked = max(e.acked, msg["ack"])
        if msg["delta"] is not None:
            if msg["version"] > e.their_version:
                e.their_version = msg["version"]
                e.delta_in = msg["delta"]
                # a child stops sending its prior once we know all its blocks: keep the last
                if msg["prior"] is not None:
                    e.prior_in = msg["prior"]
                self._dirty = True
            # A repeat means our acknowledgement was lost: send it again.
            e.acked_sent = min(e.acked_sent, msg["version"] - 1)

    # ---- the step ---------------------------------------------------------------------------
    def tick(self, step: int, epoch: int, epochs: int) -> dict[str, Any] | None:
        """Do epoch ``epoch`` of ``step`` (``epoch == epochs`` ends it and returns a report)."""
        if step != self.step:
            self._start_step(step)
        self.epoch = epoch
        self._update_tree()
        if epoch < epochs:
            self._exchange()
            return None
        for c in self.cliques.values():
            c.belief = self._valid_belief(c)
        return self.report()

    def _valid_belief(self, c: _Clique) -> Canonical:
        """The end-of-step belief, falling back to less when messages made it improper.

        With too few epochs, neighbours' evidence can arrive relative to priors that no longer
        match ours, and a linearised factor meant for one prior can leave another indefinite.
        Then the node keeps the best proper belief it can vouch for: aligned prior and its own
        evidence, else its own prior and evidence, else its prior (proper by induction).
        """
        a = self._aligned_prior(c)
        full = self._belief(c, aligned=a)
        if _is_pd(full):
            return full
        self.improper += 1
        for b in (a + c.evidence, c.prior + c.evidence):
            if _is_pd(b):
                return b
        return c.prior

    def _start_step(self, step: int) -> None:
        for c in self.cliques.values():
            if 0 <= self.step < step:
                # A node that missed the end of a step (or whole steps) rolls up what it has.
                b = c.belief if c.belief is not None else self._belief(c)
                try:
                    for _ in range(step - self.step):
                        b = self.model.rollup(b)
                except np.linalg.LinAlgError:
                    # an improper belief cannot be predicted: start the clique afresh and let
                    # alignment refill it from the neighbours
                    log.warning("%s: clique %d was improper; reset to the prior", self.name, c.k)
                    b = self.model.initial(c.variables)
                c.prior = b
            c.edges.clear()
            c.evidence = Canonical.empty()
            c.belief = None
        self.step = step
        self._dirty = True
        self._update_tree()
        uv = self.observations.get(step)
        fresh = self.incarnation > 0 and step == self.incarnation
        if uv is not None and len(uv) and not fresh:
            c = self.cliques[self.own]
            # a camera without state (the gauge) conditions the object only
            stateless = not getattr(self.model, "has_state", lambda n: True)(self.name)
            if self.name in c.variables or stateless:
                prior = c.prior.marginal((OBJECT, self.name))
                c.evidence = self.model.evidence(prior, self.name, np.asarray(uv, float), step)
        future, self._future = self._future, []
        for msg in future:
            self._on_bp(msg)

    def _update_tree(self) -> None:
        members = dict(self.transport.members())
        members[self.name] = self.incarnation
        fresh = tuple(sorted(n for n, inc in members.items() if inc > 0 and self.step - inc < 2))
        key = (tuple(sorted(members.items())), fresh)
        if key == self._tree_key:
            return
        self._tree_key = key
        tree = build_tree(self.layout, members, self.step)
        mine = [(k, self.name) for k in self.cliques]
        shape = [(tree.neighbours.get(i), tree.parent.get(i)) for i in mine]
        old = ([(self.tree.neighbours.get(i), self.tree.parent.get(i)) for i in mine]
               if self.tree else None)
        self.tree = tree
        if shape != old:
            self._dirty = True

    def neighbours(self, k: int) -> list[Inst]:
        return list(self.tree.neighbours.get((k, self.name), ())) if self.tree else []

    def _aligned_prior(self, c: _Clique) -> Canonical:
        """The clique's prior, made to agree with its neighbours over the separators.

        From the parent: its separator marginal replaces ours (for the blocks it knows). From a
        child: a camera block the child knows and we do not (its first observation reached the
        child but not us before a step ended) is adopted with the child's conditional, so the
        block is not lost up the tree.
        """
        me = (c.k, self.name)
        a = c.prior
        if self.tree is None:
            return a
        parent = self.tree.parent.get(me)
        e = c.edges.get(parent) if parent is not None else None
        if e is not None and e.prior_in is not None:
            sep = [v for v in self.tree.separator(self.layout, me, parent)
                   if v in e.prior_in]
            a = a - a.marginal(sep) + e.prior_in.marginal(sep)
        for j in self.neighbours(c.k):
            e = c.edges.get(j)
            if self.tree.parent.get(j) != me or e is None or e.prior_in is None:
                continue
            extra = [v for v in e.prior_in.names if v not in a]
            if extra:
                base = [v for v in e.prior_in.names if v in a]
                a = a + e.prior_in.marginal(base + extra) - e.prior_in.marginal(base)
        return a

    def _belief(self, c: _Clique, exclude: Inst | None = None,
                aligned: Canonical | None = None) -> Canonical:
        a = aligned if aligned is not None else self._aligned_prior(c)
        b = a + c.evidence
        for j in self.neighbours(c.k):
            e = c.edges.get(j)
            if j != exclude and e is not None and e.delta_in is not None:
                b = b + _proper_part(e.delta_in, a)
        return b

    def _content(self, c: _Clique, j: Inst, aligned: Canonical | None = None
                 ) -> tuple[Canonical, Canonical | None]:
        """(evidence message to j, our separator prior for j's alignment or None)."""
        me = (c.k, self.name)
        sep = self.tree.separator(self.layout, me, j)
        a = aligned if aligned is not None else self._aligned_prior(c)
        a_sep = a.marginal(sep)
        # the sum without j's message (not the full belief minus it: rounding would then make
        # the message to j depend on j's own message, and the two would ping-pong)
        rest = self._belief(c, exclude=j, aligned=a)
        delta = rest.marginal(sep) - a_sep
        if self.tree.parent.get(j) == me:
            return delta, a_sep                     # j is our child: align it
        # j is our parent: send our prior only while it may lack one of our blocks
        e = c.edges.get(j)
        pi = e.prior_in if e is not None else None
        if pi is None or any(v not in pi for v in a_sep.names):
            return delta, a_sep
        return delta, None

    def _exchange(self) -> None:
        remote = [(c, j) for c in self.cliques.values() for j in self.neighbours(c.k)
                  if j[1] != self.name]
        if self._dirty:
            self._settle_local()
            aligned = {c.k: self._aligned_prior(c) for c in self.cliques.values()}
            for c, j in remote:
                e = c.edges.setdefault(j, _Edge())
                content = self._content(c, j, aligned[c.k])
                if e.content is None or not (_same(e.content[0], content[0])
                                             and _same(e.content[1], content[1])):
                    e.version += 1
                    e.content = content
            self._dirty = False
        for c, j in remote:
            self._send_edge(c, j)

    def _settle_local(self) -> None:
        # Edges between two cliques of this node are local calls: settle them first.
        for _ in range(len(self.cliques)):
            changed = False
            for c in self.cliques.values():
                for j in self.neighbours(c.k):
                    if j[1] == self.name and j[0] in self.cliques:
                        delta, pi = self._content(c, j)
                        e = self.cliques[j[0]].edges.setdefault((c.k, self.name), _Edge())
                        if e.delta_in is None or not (_same(e.delta_in, delta) and
                                                      (pi is None or _same(e.prior_in, pi))):
                            e.delta_in, changed = delta, True
                            if pi is not None:      # as for remote edges: keep the last
                                e.prior_in = pi
            if not changed:
                break

    def _send_edge(self, c: _Clique, j: Inst) -> None:
        e = c.edges[j]
        need_data = e.version > e.acked
        need_ack = e.their_version > e.acked_sent
        if not (need_data or need_ack):
            return
        payload = protocol.encode({
            "type": "bp", "src": self.name, "dst": j[1], "src_inst": c.k, "dst_inst": j[0],
            "step": self.step, "epoch": self.epoch, "version": e.version, "ack": e.their_version,
            "delta": e.content[0] if need_data else None,
            "prior": e.content[1] if need_data else None})
        e.acked_sent = e.their_version
        self.counters["sent"] += 1
        self.counters["sent_bytes"] += len(payload)
        self.transport.send(j[1], payload)

    # ---- read-out ---------------------------------------------------------------------------
    def current_belief(self, k: int | None = None) -> Canonical:
        """The node's approximation right now (valid at any moment of a step)."""
        c = self.cliques[self.own if k is None else k]
        return c.belief if c.belief is not None else self._belief(c)

    def report(self, *, all_cameras: bool = False) -> dict[str, Any]:
        b = self.current_belief()
        xy = self.model.object_xy(b)
        cams = {}
        names = [self.name] + ([n for c in self.cliques.values() for n in c.variables
                                if n != OBJECT] if all_cameras else [])
        for n in dict.fromkeys(names):
            holders = [c.k for c in self.cliques.values() if n in c.variables] or [self.own]
            for k in holders:
                pose = self.model.camera_pose(self.current_belief(k), n)
                if pose is not None:
                    cams[n] = pose
                    break
        return {"node": self.name, "step": self.step,
                "object_xy": None if xy is None else [float(v) for v in xy],
                "cameras": cams, "sent": self.counters["sent"],
                "sent_bytes": self.counters["sent_bytes"], "dropped_bad": self.dropped_bad,
                "improper": self.improper}


def _is_pd(g: Canonical) -> bool:
    try:
        np.linalg.cholesky(g.lam)
    except np.linalg.LinAlgError:
        return False
    return True


def _proper_part(delta: Canonical, prior: Canonical) -> Canonical:
    """``delta`` without the blocks it would introduce improperly.

    Evidence about a camera block the receiver has no prior for (a hybrid observation, rank 2)
    would leave that block improper; the flat prior integrates it out instead. A block that
    arrives with full information (a first observation) is kept.
    """
    new = [v for v in delta.names if v not in prior]
    if not new:
        return delta
    idx = delta.index(new)
    lam = delta.lam[np.ix_(idx, idx)]
    w = np.linalg.eigvalsh(0.5 * (lam + lam.T)) if lam.size else np.ones(1)
    if w.min() > 1e-9 * max(w.max(), 1e-300):
        return delta
    return delta.marginal([v for v in delta.names if v in prior])


def _same(a: Canonical | None, b: Canonical | None) -> bool:
    """Equal up to rounding: a recomputation from the same inputs is not news."""
    if a is None or b is None:
        return a is None and b is None
    if a.names != b.names or a.dims != b.dims:
        return False
    scale = max(float(np.abs(a.lam).max(initial=0.0)), 1e-300)
    return (np.allclose(a.lam, b.lam, rtol=1e-10, atol=1e-12 * scale)
            and np.allclose(a.eta, b.eta, rtol=1e-10,
                            atol=1e-12 * max(float(np.abs(a.eta).max(initial=0.0)), 1e-300)))
