"""Lock-step simulation of the whole network in one process (the paper's §8 simulator).

Every node runs the same :class:`~track.distributed.node.Node` code as in ``rig node``; only
the transport differs: an :class:`~track.distributed.transport.InMemoryHub` in buffered mode
whose messages are delivered at each epoch boundary, wrapped in the fault layer. Crashes and
restarts of the :class:`~track.distributed.faults.FaultPlan` are carried out here at the start of
their step (a crashed node's object and inbox are thrown away; a restarted node is new).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from track.distributed.faults import FaultPlan, FaultyTransport
from track.distributed.model import FilterModel
from track.distributed.node import Node
from track.distributed.spanning_tree import Layout
from track.distributed.transport import InMemoryHub

__all__ = ["SimResult", "agreement", "simulate"]


@dataclass
class SimResult:
    nodes: dict[str, Node]                      # the nodes alive at the end
    reports: list[dict[str, dict[str, Any]]]    # per step: node -> end-of-step report
    messages: np.ndarray                        # (T, C) messages sent per step per node
    bytes: np.ndarray                           # (T, C) bytes sent per step per node
    alive: np.ndarray                           # (T, C) bool: the node ran that step
    lost: int = 0
    cut: int = 0
    disagreement: list[float] = field(default_factory=list)   # per step, see agreement()


def simulate(layout: Layout, model: FilterModel, observations: dict[str, dict[int, np.ndarray]],
             steps: range, *, epochs: int, plan: FaultPlan | None = None,
             on_step: Callable[[int, dict[str, Node]], None] | None = None) -> SimResult:
    """Run ``steps`` with ``epochs`` epochs each; returns the final nodes and per-step data.

    observations : camera -> step -> (n, 2) pixels.
    on_step : called after every step with the live nodes (for measurements).
    """
    plan = plan or FaultPlan()
    hub = InMemoryHub(buffered=True)
    cams = list(layout.cameras)
    nodes: dict[str, Node] = {}
    transports: dict[str, FaultyTransport] = {}
    T = len(steps)
    msgs, nbytes = np.zeros((T, len(cams)), int), np.zeros((T, len(cams)), int)
    alive = np.zeros((T, len(cams)), bool)
    reports: list[dict[str, dict[str, Any]]] = []
    disagreement: list[float] = []
    lost = cut = 0
    clock = 0

    def start(name: str, step: int) -> None:
        inc = plan.incarnation(name, step) if step > steps.start else 0
        ft = FaultyTransport(hub.transport(name), plan, incarnation=inc)
        ft.join(inc)
        transports[name] = ft
        nodes[name] = Node(name, layout, model, ft, observations.get(name, {}), incarnation=inc)

    for i, step in enumerate(steps):
        for name in layout.nodes:
            up = plan.alive(name, step)
            if name in nodes and not up:
                t = transports.pop(name)
                lost, cut = lost + t.faults.lost, cut + t.faults.cut
                t.close()
                del nodes[name]
            elif name not in nodes and up:
                start(name, step)
        before = {n: (nd.counters["sent"], nd.counters["sent_bytes"]) for n, nd in nodes.items()}
        step_reports = {}
        for epoch in range(epochs + 1):
            for name in sorted(nodes):
                t = transports[name]
                t.set_time(step, clock)
                while (env := t.recv(0)) is not None:
                    nodes[name].receive(env.payload)
                rep = nodes[name].tick(step, epoch, epochs)
                if rep is not None:
                    step_reports[name] = rep
            hub.deliver()
            clock += 1
        for j, name in enumerate(cams):
            if name in nodes and name in before:
                alive[i, j] = True
                s0, b0 = before[name]
                msgs[i, j] = nodes[name].counters["sent"] - s0
                nbytes[i, j] = nodes[name].counters["sent_bytes"] - b0
        reports.append(step_reports)
        disagreement.append(agreement(nodes))
        if on_step is not None:
            on_step(step, nodes)
    for t in transports.values():
        lost, cut = lost + t.faults.lost, cut + t.faults.cut
    return SimResult(nodes, reports, msgs, nbytes, alive, lost, cut, disagreement)


def agreement(nodes: dict[str, Node]) -> float:
    """How far the live nodes are from one joint distribution, after a step.

    For every variable (the object state and each camera block), the largest difference between
    the means that two clique copies holding it report, over all live nodes (metres, radians,
    m/step). Zero when every copy agrees, as after a step whose messages all got through;
    large during a partition, when each side tracks on its own.
    """
    means: dict[str, list[np.ndarray]] = {}
    for nd in nodes.values():
        for c in nd.cliques.values():
            if c.belief is None:
                continue
            try:
                mean, _ = c.belief.moments()
            except np.linalg.LinAlgError:
                return float("inf")
            for v, sl in c.belief.slices().items():
                means.setdefault(v, []).append(mean[sl])
    worst = 0.0
    for ms in means.values():
        if len(ms) > 1:
            a = np.asarray(ms)
            worst = max(worst, float(np.max(a.max(axis=0) - a.min(axis=0))))
    return worst
