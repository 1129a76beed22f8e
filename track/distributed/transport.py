"""A thin transport: send to a node, publish to a topic, receive with a timeout, membership.

Two implementations behind one interface:

* :class:`InMemoryTransport` on an :class:`InMemoryHub`: one process, no sockets; used by the
  algorithm tests and the benchmark sweeps. In ``buffered`` mode the hub holds every message
  until :meth:`InMemoryHub.deliver`, which a lock-step simulator calls at each epoch boundary.
* :class:`ZenohTransport`: an Eclipse Zenoh peer session. A node's inbox is the key
  ``<prefix>/node/<name>``, topics are ``<prefix>/topic/<topic>``, and membership is Zenoh
  liveliness: each member declares the token ``<prefix>/alive/<name>/<incarnation>``; the token
  disappears when the node leaves or its process dies, which is how the others learn of a crash.
  Endpoints, multicast scouting and any other setting (TLS, access control) come from a Zenoh
  configuration; see ``docs/distributed.md``.

Payloads are bytes (``protocol.encode``); the transport never interprets them.
"""

from __future__ import annotations

import json
import queue
import threading
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field

__all__ = ["Envelope", "InMemoryHub", "InMemoryTransport", "Transport", "TransportStats",
           "ZenohTransport", "zenoh_config"]


@dataclass
class Envelope:
    topic: str               # "node" for this node's inbox, else the topic name
    payload: bytes


@dataclass
class TransportStats:
    sent: int = 0
    sent_bytes: int = 0
    received: int = 0
    received_bytes: int = 0
    by_dest: dict[str, int] = field(default_factory=dict)


class Transport(ABC):
    """What a node needs from the network. Every method is non-blocking except :meth:`recv`."""

    name: str
    stats: TransportStats

    @abstractmethod
    def send(self, dest: str, payload: bytes) -> None:
        """Best-effort delivery to node ``dest`` (silently lost when it is gone)."""

    @abstractmethod
    def publish(self, topic: str, payload: bytes) -> None:
        """Best-effort delivery to every subscriber of ``topic``."""

    @abstractmethod
    def subscribe(self, topic: str) -> None:
        """Also receive what is published on ``topic``."""

    @abstractmethod
    def recv(self, timeout_s: float) -> Envelope | None:
        """The next message, or None after ``timeout_s`` seconds (0: do not wait)."""

    @abstractmethod
    def members(self) -> dict[str, int]:
        """Live members: name -> incarnation (the time step at which it joined)."""

    @abstractmethod
    def join(self, incarnation: int) -> None:
        """Become a member (others see this node in :meth:`members`)."""

    @abstractmethod
    def leave(self) -> None:
        """Stop being a member."""

    @abstractmethod
    def close(self) -> None:
        """Leave and release every resource."""

    def _count_sent(self, dest: str, n: int) -> None:
        self.stats.sent += 1
        self.stats.sent_bytes += n
        self.stats.by_dest[dest] = self.stats.by_dest.get(dest, 0) + 1


# ---- in memory ------------------------------------------------------------------------------
class InMemoryHub:
    """The shared "network" of :class:`InMemoryTransport` endpoints (thread-safe)."""

    def __init__(self, *, buffered: bool = False) -> None:
        self.buffered = buffered
        self._cond = threading.Condition()
        self._inbox: dict[str, deque[Envelope]] = {}
        self._topics: dict[str, set[str]] = {}
        self._members: dict[str, int] = {}
        self._pending: list[tuple[str, Envelope]] = []

    def transport(self, name: str) -> InMemoryTransport:
        with self._cond:
            self._inbox.setdefault(name, deque())
        return InMemoryTransport(self, name)

    def deliver(self) -> None:
        """Buffered mode: hand every held message to its receiver (an epoch boundary)."""
        with self._cond:
            for dest, env in self._pending:
                if dest in self._inbox:
                    self._inbox[dest].append(env)
            self._pending.clear()
            self._cond.notify_all()

    def _put(self, dest: str, env: Envelope) -> None:
        with self._cond:
            if dest not in self._inbox:
                return
            if self.buffered:
                self._pending.append((dest, env))
            else:
                self._inbox[dest].append(env)
                self._cond.notify_all()


class InMemoryTransport(Transport):
    def __init__(self, hub: InMemoryHub, name: str) -> None:
        self.hub, self.name, self.stats = hub, name, TransportStats()
        self._closed = False

    def send(self, dest: str, payload: bytes) -> None:
        self._count_sent(dest, len(payload))
        self.hub._put(dest, Envelope("node", payload))

    def publish(self, topic: str, payload: bytes) -> None:
        self._count_sent(f"topic/{topic}", len(payload))
        with self.hub._cond:
            subs = sorted(self.hub._topics.get(topic, ()))
        for s in subs:
            self.hub._put(s, Envelope(topic, payload))

    def subscribe(self, topic: str) -> None:
        with self.hub._cond:
            self.hub._topics.setdefault(topic, set()).add(self.name)

    def recv(self, timeout_s: float) -> Envelope | None:
        with self.hub._cond:
            box = self.hub._inbox.get(self.name)
            if box is None:
                return None
            if not box and timeout_s > 0:
                self.hub._cond.wait_for(lambda: bool(box), timeout=timeout_s)
            if not box:
                return None
            env = box.popleft()
        self.stats.received += 1
        self.stats.received_bytes += len(env.payload)
        return env

    def members(self) -> dict[str, int]:
        with self.hub._cond:
            return dict(self.hub._members)

    def join(self, incarnation: int) -> None:
        with self.hub._cond:
            self.hub._members[self.name] = int(incarnation)
            self.hub._inbox.setdefault(self.name, deque())

    def leave(self) -> None:
        with self.hub._cond:
            self.hub._members.pop(self.name, None)

    def close(self) -> None:
        """Leave and drop the inbox: like a crashed process, it receives nothing more."""
        self.leave()
        with self.hub._cond:
            self.hub._inbox.pop(self.name, None)
            for subs in self.hub._topics.values():
                subs.discard(self.name)
        self._closed = True


# ---- Zenoh ----------------------------------------------------------------------------------
def zenoh_config(*, listen: list[str] | None = None, connect: list[str] | None = None,
                 config_file: str | None = None, multicast_scouting: bool = False):
    """A ``zenoh.Config`` in peer mode with explicit endpoints (e.g. ``tcp/127.0.0.1:7447``).

    ``config_file`` (JSON5, Zenoh's own format) is loaded first, so TLS (``tls/...`` endpoints
    and ``transport/link/tls`` certificates) and ``access_control`` rules live there; the
    explicit endpoints then override its ``listen``/``connect``.
    """
    import zenoh

    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if not config_file:
        conf.insert_json5("mode", '"peer"')
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "true" if multicast_scouting else "false")
    return conf


class ZenohTransport(Transport):
    """One Zenoh session per node. ``prefix`` separates concurrent runs on one network."""

    def __init__(self, name: str, config, *, prefix: str = "rig/slat") -> None:
        import zenoh

        self._zenoh = zenoh
        self.name, self.prefix, self.stats = name, prefix.rstrip("/"), TransportStats()
        self._q: queue.Queue[Envelope] = queue.Queue()
        self._lock = threading.Lock()
        self._members: dict[str, int] = {}
        self._token = None
        self._pubs: dict[str, object] = {}
        self._subs: list[object] = []
        self.session = zenoh.open(config)
        self._subs.append(self.session.declare_subscriber(
            f"{self.prefix}/node/{name}",
            lambda s: self._q.put(Envelope("node", s.payload.to_bytes()))))
        self._subs.append(self.session.liveliness().declare_subscriber(
            f"{self.prefix}/alive/**", self._on_alive, history=True))

    def _on_alive(self, sample) -> None:
        parts = str(sample.key_expr)[len(self.prefix) + 1:].split("/")
        if len(parts) != 3 or parts[0] != "alive":
            return
        name, inc = parts[1], parts[2]
        with self._lock:
            if sample.kind == self._zenoh.SampleKind.PUT:
                try:
                    self._members[name] = int(inc)
                except ValueError:
                    return
            elif self._members.get(name) == _int_or_none(inc):
                self._members.pop(name, None)

    def _pub(self, key: str):
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(key)
        return pub

    def send(self, dest: str, payload: bytes) -> None:
        self._count_sent(dest, len(payload))
        self._pub(f"{self.prefix}/node/{dest}").put(payload)

    def publish(self, topic: str, payload: bytes) -> None:
        self._count_sent(f"topic/{topic}", len(payload))
        self._pub(f"{self.prefix}/topic/{topic}").put(payload)

    def subscribe(self, topic: str) -> None:
        self._subs.append(self.session.declare_subscriber(
            f"{self.prefix}/topic/{topic}",
            lambda s, t=topic: self._q.put(Envelope(t, s.payload.to_bytes()))))

    def recv(self, timeout_s: float) -> Envelope | None:
        try:
            env = self._q.get(timeout=timeout_s) if timeout_s > 0 else self._q.get_nowait()
        except queue.Empty:
            return None
        self.stats.received += 1
        self.stats.received_bytes += len(env.payload)
        return env

    def members(self) -> dict[str, int]:
        with self._lock:
            return dict(self._members)

    def join(self, incarnation: int) -> None:
        self.leave()
        self._token = self.session.liveliness().declare_token(
            f"{self.prefix}/alive/{self.name}/{int(incarnation)}")

    def leave(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def close(self) -> None:
        try:
            self.leave()
        finally:
            self.session.close()


def _int_or_none(s: str) -> int | None:
    try:
        return int(s)
    except ValueError:
        return None
