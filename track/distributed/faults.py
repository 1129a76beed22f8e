"""The fault layer: lost and delayed messages, crashed and restarted nodes, partitions. Seeded.

A :class:`FaultPlan` says what goes wrong and when (in time steps); a :class:`FaultyTransport`
wraps any :class:`~track.distributed.transport.Transport` and applies the plan to node-to-node
messages (``send``): each is lost with probability ``loss``, held back ``delay_epochs`` epochs
with probability ``delay_prob``, and dropped when sender and receiver are on different sides of
an active partition. During a partition, :meth:`FaultyTransport.members` also hides the nodes on
the other side, as a real node would stop hearing them. Topic traffic (the epoch clock and the
reports to the runner) is not touched: it stands in for the synchronised clocks the paper
assumes (§2.2) and for the experimenter's view.

Crashes and restarts are carried out by whoever runs the nodes (the lock-step simulator kills
and recreates a node object; ``rig.distributed`` kills the OS process with SIGKILL and starts a
new one); :meth:`FaultPlan.alive` tells them which nodes should be running at a step.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from track.distributed.transport import Envelope, Transport, TransportStats

__all__ = ["Crash", "FaultPlan", "FaultyTransport", "Partition"]


@dataclass(frozen=True)
class Crash:
    """``node`` dies at the start of step ``at_step``; restarts (fresh) at ``restart_step``."""

    node: str
    at_step: int
    restart_step: int | None = None


@dataclass(frozen=True)
class Partition:
    """From ``start_step`` until ``heal_step`` (exclusive) only nodes in one group talk.

    Nodes listed in no group form one more group together.
    """

    groups: tuple[frozenset[str], ...]
    start_step: int
    heal_step: int

    @staticmethod
    def of(groups: Iterable[Iterable[str]], start_step: int, heal_step: int) -> Partition:
        return Partition(tuple(frozenset(g) for g in groups), int(start_step), int(heal_step))

    def side(self, node: str) -> int:
        for i, g in enumerate(self.groups):
            if node in g:
                return i
        return len(self.groups)


@dataclass
class FaultPlan:
    loss: float = 0.0
    delay_prob: float = 0.0
    delay_epochs: int = 0
    crashes: list[Crash] = field(default_factory=list)
    partitions: list[Partition] = field(default_factory=list)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0 or not 0.0 <= self.delay_prob <= 1.0:
            raise ValueError(f"expected probabilities in [0, 1], got loss={self.loss}, "
                             f"delay_prob={self.delay_prob}")
        if self.delay_epochs < 0:
            raise ValueError(f"expected delay_epochs >= 0, got {self.delay_epochs}")

    def reachable(self, a: str, b: str, step: int) -> bool:
        return all(p.side(a) == p.side(b) for p in self.partitions
                   if p.start_step <= step < p.heal_step)

    def alive(self, node: str, step: int) -> bool:
        for c in self.crashes:
            if c.node == node and c.at_step <= step and (c.restart_step is None
                                                           or step < c.restart_step):
                return False
        return True

    def incarnation(self, node: str, step: int) -> int:
        """The step at which the running copy of ``node`` joined (0 unless restarted)."""
        inc = 0
        for c in self.crashes:
            if c.node == node and c.restart_step is not None and c.restart_step <= step:
                inc = max(inc, c.restart_step)
        return inc

    def rng_for(self, key: str, *numbers: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, zlib.crc32(key.encode()),
                                      *(int(n) for n in numbers)])


@dataclass
class FaultStats:
    lost: int = 0
    cut: int = 0          # dropped by a partition
    delayed: int = 0


class FaultyTransport(Transport):
    """``inner`` with ``plan`` applied to :meth:`send` and :meth:`members`."""

    def __init__(self, inner: Transport, plan: FaultPlan, *, incarnation: int = 0) -> None:
        self.inner, self.plan = inner, plan
        self.name = inner.name
        self.faults = FaultStats()
        self._incarnation = int(incarnation)
        self._step, self._clock = 0, 0
        self._count: dict[str, int] = {}
        self._held: list[tuple[int, str, bytes]] = []

    @property
    def stats(self) -> TransportStats:  # type: ignore[override]
        return self.inner.stats

    def set_time(self, step: int, clock: int) -> None:
        """The current step and a monotone epoch counter; releases due delayed messages."""
        if int(clock) != self._clock:
            self._count.clear()
        self._step, self._clock = int(step), int(clock)
        due = [h for h in self._held if h[0] <= self._clock]
        self._held = [h for h in self._held if h[0] > self._clock]
        for _, dest, payload in due:
            if self.plan.reachable(self.name, dest, self._step):
                self.inner.send(dest, payload)
            else:
                self.faults.cut += 1

    def send(self, dest: str, payload: bytes) -> None:
        # The fate of a message depends only on (seed, sender, receiver, epoch, its number in
        # that epoch), not on the rest of the traffic: runs are reproducible and comparable.
        n = self._count.get(dest, 0)
        self._count[dest] = n + 1
        u_loss, u_delay = self.plan.rng_for(f"{self.name}>{dest}", self._incarnation,
                                            self._clock, n).random(2)
        if not self.plan.reachable(self.name, dest, self._step):
            self.faults.cut += 1
            self.inner._count_sent(dest, len(payload))   # it was transmitted, then lost
            return
        if u_loss < self.plan.loss:
            self.faults.lost += 1
            self.inner._count_sent(dest, len(payload))
            return
        if self.plan.delay_epochs and u_delay < self.plan.delay_prob:
            self.faults.delayed += 1
            self._held.append((self._clock + self.plan.delay_epochs, dest, payload))
            return
        self.inner.send(dest, payload)

    def publish(self, topic: str, payload: bytes) -> None:
        self.inner.publish(topic, payload)

    def subscribe(self, topic: str) -> None:
        self.inner.subscribe(topic)

    def recv(self, timeout_s: float) -> Envelope | None:
        return self.inner.recv(timeout_s)

    def members(self) -> dict[str, int]:
        return {n: inc for n, inc in self.inner.members().items()
                if self.plan.reachable(self.name, n, self._step)}

    def join(self, incarnation: int) -> None:
        self.inner.join(incarnation)

    def leave(self) -> None:
        self.inner.leave()

    def close(self) -> None:
        self._held.clear()
        self.inner.close()
