"""Running nodes as separate processes: the node's event loop and the epoch clock.

A node process (``rig node``) owns one :class:`~track.distributed.node.Node` and its transport.
It waits for clock ticks on the ``clock`` topic; before doing an epoch it drains every message
that has arrived, then answers ``done`` on the ``done`` topic (with its report at the end of a
step). A ``stop`` tick makes it answer with its full report and exit. It also exits when no tick
came for ``idle_timeout_s`` or when its parent process is gone, so a lost runner never leaves
orphans behind.

:class:`Clock` is the runner's side: it publishes the ticks and waits, bounded, for ``done``
from every live member. The clock stands in for the synchronised clocks the paper assumes
(§2.2, nodes agree on when an epoch starts); it carries no estimation data.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any

from drivers.errors import FormatError
from track.distributed import protocol
from track.distributed.faults import FaultyTransport
from track.distributed.node import Node
from track.distributed.transport import Transport

__all__ = ["Clock", "serve_node"]

log = logging.getLogger(__name__)


def serve_node(node: Node, transport: FaultyTransport, *, idle_timeout_s: float = 60.0,
               parent_pid: int | None = None) -> int:
    """Run ``node`` until a stop tick (returns 0) or until abandoned (returns 1)."""
    transport.subscribe("clock")
    transport.join(node.incarnation)
    last = time.monotonic()
    while True:
        env = transport.recv(0.25)
        now = time.monotonic()
        if env is None:
            if now - last > idle_timeout_s:
                log.warning("%s: no clock for %.0f s, leaving", node.name, idle_timeout_s)
                return 1
            if parent_pid is not None and os.getppid() != parent_pid:
                log.warning("%s: the runner is gone, leaving", node.name)
                return 1
            continue
        if env.topic == "node":
            node.receive(env.payload)
            continue
        if env.topic != "clock":
            continue
        try:
            tick = protocol.decode(env.payload)
        except FormatError as exc:
            log.warning("%s: bad clock message: %s", node.name, exc)
            continue
        if tick["type"] != "tick":
            continue
        last = now
        # everything that arrived before this tick belongs to the previous epoch
        while (m := transport.recv(0)) is not None:
            if m.topic == "node":
                node.receive(m.payload)
        step, epoch, epochs = tick["step"], tick["epoch"], tick["epochs"]
        if tick["stop"]:
            report = node.report(all_cameras=True)
        else:
            transport.set_time(step, step * (epochs + 1) + epoch)
            report = node.tick(step, epoch, epochs)
        if report is not None:
            report["lost"] = transport.faults.lost
            report["cut"] = transport.faults.cut
        _done(transport, node.name, step, epoch, report)
        if tick["stop"]:
            return 0


def _done(transport: Transport, name: str, step: int, epoch: int,
          report: dict[str, Any] | None) -> None:
    transport.publish("done", protocol.encode({"type": "done", "node": name, "step": step,
                                               "epoch": epoch, "report": report}))


class Clock:
    """The runner's epoch clock over ``transport`` (which must not be a member itself)."""

    def __init__(self, transport: Transport, *, epoch_timeout_s: float = 5.0) -> None:
        self.t = transport
        self.t.subscribe("done")
        self.epoch_timeout_s = epoch_timeout_s
        self.timeouts = 0
        self.last_reports: dict[str, dict[str, Any]] = {}

    def wait_members(self, names: set[str], timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if names <= set(self.t.members()):
                return True
            time.sleep(0.05)
        return names <= set(self.t.members())

    def tick(self, step: int, epoch: int, epochs: int, *, stop: bool = False
             ) -> dict[str, dict[str, Any]]:
        """Publish one tick; return the reports of the members that answered in time."""
        expect = set(self.t.members())
        self.t.publish("clock", protocol.encode({"type": "tick", "step": step, "epoch": epoch,
                                                 "epochs": epochs, "stop": stop}))
        got: dict[str, dict[str, Any]] = {}
        answered: set[str] = set()
        end = time.monotonic() + self.epoch_timeout_s
        while True:
            if expect & set(self.t.members()) <= answered:
                break
            left = end - time.monotonic()
            if left <= 0:
                self.timeouts += 1
                log.warning("epoch (%d, %d): no answer from %s", step, epoch,
                            sorted(expect - answered))
                break
            env = self.t.recv(min(left, 0.05))
            if env is None or env.topic != "done":
                continue
            try:
                msg = protocol.decode(env.payload)
            except FormatError:
                continue
            if msg["type"] != "done" or msg["step"] != step or msg["epoch"] != epoch:
                continue
            answered.add(msg["node"])
            if msg["report"] is not None:
                got[msg["node"]] = msg["report"]
                self.last_reports[msg["node"]] = msg["report"]
        return got
