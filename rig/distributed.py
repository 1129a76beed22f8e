"""Distributed SLAT: one OS process per camera over Eclipse Zenoh, gathered into poses.json.

:func:`run_distributed` is what ``rig slat SCEN --distributed`` calls. It writes the global model
(the BK cliques and who holds them) and the fault plan into a run folder, starts one
``python -m rig.cli node`` process per camera on loopback endpoints, drives the epoch clock,
carries out the planned crashes (SIGKILL) and restarts, and gathers each camera's marginal from
the node holding it into design section 4's SLAT result. ``mode="inprocess"`` runs the same
nodes in this process on the in-memory transport (fast, deterministic).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import SolverError, UsageError
from drivers.files import write_json
from track.distributed.faults import FaultPlan
from track.distributed.slat_model import SlatModel
from track.distributed.spanning_tree import Layout, make_layout
from track.scenario import Scenario, read_scenario, write_result, write_scenario

__all__ = ["bk_structure", "faults_from_json", "faults_to_json", "run_distributed",
           "slat_layout"]


def bk_structure(sc: Scenario, clique_size: int
                 ) -> tuple[list[list[str]], list[tuple[int, int]]]:
    """The centralised BK filter's cliques (camera names) and junction tree edges.

    ``track.slat.junction_tree_for`` with the paper's "chain" cliques (``run_bk(...,
    cliques="chain")``): the gauge carries no state and is in no clique; M is in every clique.
    """
    from track.slat import junction_tree_for

    names = sc.camera_names
    jt = junction_tree_for(sc, clique_size)
    return ([[names[c] for c in cl] for cl in jt.cliques],
            [(int(a), int(b)) for a, b in jt.edges])


def slat_layout(sc: Scenario, clique_size: int, *, redundancy: int = 1) -> Layout:
    """Who holds which clique: every camera a clique with its pose (the gauge: clique 0)."""
    from track.distributed.slat_model import find_gauge

    cliques, edges = bk_structure(sc, clique_size)
    gauge = sc.camera_names[find_gauge(sc)[0]]
    return make_layout(sc.camera_names, cliques, edges, redundancy=redundancy,
                       stateless=(gauge,), partial=True)


def faults_to_json(plan: FaultPlan) -> dict[str, Any]:
    d = asdict(plan)
    d["partitions"] = [{"groups": [sorted(g) for g in p.groups], "start_step": p.start_step,
                        "heal_step": p.heal_step} for p in plan.partitions]
    return d


def faults_from_json(doc: dict[str, Any]) -> FaultPlan:
    from track.distributed.faults import Crash, Partition

    return FaultPlan(loss=float(doc.get("loss", 0.0)), delay_prob=float(doc.get("delay_prob", 0)),
                     delay_epochs=int(doc.get("delay_epochs", 0)),
                     crashes=[Crash(**c) for c in doc.get("crashes", [])],
                     partitions=[Partition.of(p["groups"], p["start_step"], p["heal_step"])
                                 for p in doc.get("partitions", [])],
                     seed=int(doc.get("seed", 0)))


def run_distributed(scenario: str | Path | Scenario, *, loss: float = 0.0, epochs: int = 20,
                    clique_size: int = 3, out: str | Path | None = None, seed: int = 0,
                    faults: FaultPlan | None = None, redundancy: int = 1,
                    mode: str = "processes", layout: Layout | None = None,
                    epoch_timeout_s: float = 5.0, join_timeout_s: float = 90.0,
                    zenoh_config: str | None = None, host: str = "127.0.0.1",
                    keep_logs: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run distributed SLAT on ``scenario``; write ``out`` (poses.json) if given.

    Parameters
    ----------
    scenario : a scenario folder or a :class:`Scenario`.
    loss : probability that a node-to-node message is lost (ignored when ``faults`` is given).
    epochs : message-passing epochs per time step.
    clique_size : cameras per BK clique (as the centralised ``--method bk``).
    faults : the full fault plan (loss, delay, crashes, partitions; seeded).
    mode : ``"processes"`` (one OS process per camera, Zenoh on ``host``) or ``"inprocess"``.
    Returns the result document (also written to ``out``) with a ``"distributed"`` section.
    """
    if epochs < 1:
        raise UsageError(f"--epochs: expected at least 1, got {epochs}")
    if not 0.0 <= loss <= 1.0:
        raise UsageError(f"--loss: expected a probability in [0, 1], got {loss}")
    if mode not in ("processes", "inprocess"):
        raise UsageError(f"mode: expected 'processes' or 'inprocess', got {mode!r}")
    sc = scenario if isinstance(scenario, Scenario) else read_scenario(scenario)
    plan = faults if faults is not None else FaultPlan(loss=loss, seed=seed)
    layout = layout or slat_layout(sc, clique_size, redundancy=redundancy)
    model = SlatModel(sc)
    steps = range(model.first_step, sc.steps)
    if mode == "inprocess":
        reports, final, stats = _run_inprocess(sc, model, layout, plan, steps, epochs, progress)
    else:
        reports, final, stats = _run_processes(
            sc, scenario, layout, plan, steps, epochs, epoch_timeout_s, join_timeout_s,
            zenoh_config, host, keep_logs, progress)
    doc = _gather(sc, model, layout, reports, final, steps)
    doc["distributed"] = {"mode": mode, "loss": plan.loss, "epochs": epochs,
                          "clique_size": clique_size, "cliques": [list(c) for c in layout.cliques],
                          "sources": doc.pop("sources"), "stale": doc.pop("stale"), **stats}
    if out is not None:
        write_result(out, doc["cameras"], np.asarray(doc["trajectory"]),
                     distributed=doc["distributed"])
    return doc


# ---- in process -----------------------------------------------------------------------------
def _run_inprocess(sc, model, layout, plan, steps, epochs, show):
    from rig.progress import progress as bar
    from track.distributed.simulate import simulate

    done = iter(bar(steps, "distributed SLAT")) if show else None

    def tick(step, nodes):
        if done is not None:
            next(done, None)

    res = simulate(layout, model, model.observations(sc), steps, epochs=epochs, plan=plan,
                   on_step=tick)
    final = {n: nd.report(all_cameras=True) for n, nd in res.nodes.items()}
    stats = _traffic(layout, res.messages, res.bytes, res.alive)
    stats.update(lost=int(res.lost), cut=int(res.cut),
                 final_disagreement=float(res.disagreement[-1]) if res.disagreement else 0.0)
    return res.reports, final, stats


def _traffic(layout: Layout, msgs: np.ndarray, nbytes: np.ndarray,
             alive: np.ndarray) -> dict[str, Any]:
    """Means over the steps each node was running (nodes that never ran are left out)."""
    per = {}
    for j, n in enumerate(layout.cameras):
        if alive[:, j].any():
            per[n] = {"messages_per_step": float(msgs[alive[:, j], j].mean()),
                      "bytes_per_step": float(nbytes[alive[:, j], j].mean())}
    return {"messages_per_step_per_node": float(msgs[alive].mean()) if alive.any() else 0.0,
            "bytes_per_step_per_node": float(nbytes[alive].mean()) if alive.any() else 0.0,
            "per_node": per}


# ---- processes ------------------------------------------------------------------------------
def _free_ports(host: str, n: int) -> list[int]:
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def _run_processes(sc, scenario, layout, plan, steps, epochs, epoch_timeout_s, join_timeout_s,
                   zenoh_config, host, keep_logs, show):
    from rig.progress import progress as bar
    from track.distributed.runtime import Clock
    from track.distributed.transport import ZenohTransport
    from track.distributed.transport import zenoh_config as zconf

    run_dir = Path(tempfile.mkdtemp(prefix="rig-distributed-"))
    if isinstance(scenario, Scenario):
        scen_dir = run_dir / "scenario"
        # Python floats: numpy 2 scalars would be written as "np.float64(...)"
        write_scenario(scen_dir, replace(sc, uv=sc.uv.astype(object)))
    else:
        scen_dir = Path(scenario)
    write_json(run_dir / "layout.json", layout.to_json())
    write_json(run_dir / "faults.json", faults_to_json(plan))
    names = list(layout.nodes)
    ports = _free_ports(host, len(names) + 1)
    clock_ep = f"tcp/{host}:{ports[0]}"
    endpoints = {n: f"tcp/{host}:{p}" for n, p in zip(names, ports[1:])}
    prefix = f"rig/slat/{uuid.uuid4().hex[:12]}"
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    ok = False

    def spawn(name: str, incarnation: int) -> None:
        log = (run_dir / f"{name}.{incarnation}.log").open("wb")
        logs.append(log)
        cmd = [sys.executable, "-m", "rig.cli", "-q", "node", "--scenario", str(scen_dir),
               "--camera", name, "--layout", str(run_dir / "layout.json"),
               "--faults", str(run_dir / "faults.json"), "--endpoint", endpoints[name],
               "--peers", clock_ep, "--prefix", prefix, "--incarnation", str(incarnation),
               "--parent-pid", str(os.getpid())]
        if zenoh_config:
            cmd += ["--zenoh-config", zenoh_config]
        procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL)

    transport = ZenohTransport("_runner", zconf(listen=[clock_ep], connect=[],
                                                config_file=zenoh_config), prefix=prefix)
    try:
        clock = Clock(transport, epoch_timeout_s=epoch_timeout_s)
        for n in names:
            if plan.alive(n, steps.start):
                spawn(n, 0)
        _wait_join(clock, procs, set(procs), join_timeout_s, run_dir)
        reports: list[dict[str, dict]] = []
        dead: list[str] = []
        for step in (bar(steps, "distributed SLAT") if show else steps):
            for c in plan.crashes:
                if c.at_step == step and c.node in procs:
                    procs[c.node].send_signal(signal.SIGKILL)
                    procs.pop(c.node).wait(timeout=10)
                    dead.append(c.node)
                if c.restart_step == step and c.node not in procs:
                    spawn(c.node, step)
                    _wait_join(clock, procs, {c.node}, join_timeout_s, run_dir)
            step_reports: dict[str, dict] = {}
            for epoch in range(epochs + 1):
                got = clock.tick(step, epoch, epochs)
                step_reports.update(got)
            reports.append(step_reports)
        final = clock.tick(steps.stop - 1, epochs + 1, epochs, stop=True)
        stats = _process_traffic(names, reports, final, clock, len(steps))
        stats["crashed"] = dead
        stats["endpoints"] = {"clock": clock_ep, **endpoints}
        ok = True
        return reports, final, stats
    finally:
        for p in procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5 if ok else 0.1)
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        for f in logs:
            f.close()
        # closing a session that already failed must not hide the error being raised
        with contextlib.suppress(Exception):
            transport.close()
        if ok and not keep_logs:
            shutil.rmtree(run_dir, ignore_errors=True)


def _wait_join(clock, procs, names: set[str], timeout_s: float, run_dir: Path) -> None:
    end = time.monotonic() + timeout_s
    while not clock.wait_members(names, 0.2):
        for n in sorted(names):
            if procs[n].poll() is not None:
                log = run_dir / f"{n}.log"
                logs = sorted(run_dir.glob(f"{n}.*.log"))
                text = logs[-1].read_text(errors="replace").strip() if logs else ""
                raise SolverError(f"node {n} exited with code {procs[n].returncode} before "
                                  f"joining: {text.splitlines()[-1] if text else log}")
        if time.monotonic() > end:
            missing = sorted(names - set(clock.t.members()))
            raise SolverError(f"nodes did not join within {timeout_s:.0f} s: {missing} "
                              f"(logs in {run_dir})")


def _process_traffic(names, reports, final, clock, n_steps) -> dict[str, Any]:
    per, lost = {}, 0
    for n in names:
        last = final.get(n) or clock.last_reports.get(n)
        alive_steps = sum(1 for r in reports if n in r) or 1
        if last is None:
            continue
        per[n] = {"messages_per_step": last["sent"] / alive_steps,
                  "bytes_per_step": last["sent_bytes"] / alive_steps}
        lost += int(clock.last_reports.get(n, {}).get("lost", 0))
    vals = list(per.values())
    return {"messages_per_step_per_node": float(np.mean([v["messages_per_step"] for v in vals]))
            if vals else 0.0,
            "bytes_per_step_per_node": float(np.mean([v["bytes_per_step"] for v in vals]))
            if vals else 0.0,
            "per_node": per, "lost": lost, "clock_timeouts": clock.timeouts}


# ---- gathering ------------------------------------------------------------------------------
def _gather(sc, model, layout, reports, final, steps) -> dict[str, Any]:
    """Each camera's pose from its own node if alive, else from another holder, else from the
    last report its node sent before it died (listed under ``stale``)."""
    names = list(layout.cameras)
    poses, source, stale = {}, {}, []
    for n in names:
        order = [n] + [h for k in layout.held_by(n) for h in layout.hosts[k]] + \
                [h for k, cl in enumerate(layout.cliques) if n in cl for h in layout.hosts[k]]
        for h in dict.fromkeys(order):
            cam = (final.get(h) or {}).get("cameras", {}).get(n)
            if cam is not None:
                poses[n], source[n] = cam, h
                break
        else:
            for r in reversed(reports):
                cam = (r.get(n) or {}).get("cameras", {}).get(n)
                if cam is not None:
                    poses[n], source[n] = cam, n
                    stale.append(n)
                    break
    if not poses:
        raise SolverError("no node reported a camera pose")
    traj = np.full((sc.steps, 2), np.nan)
    pref = [model.gauge, *names]
    for i, step in enumerate(steps):
        for n in pref:
            xy = (reports[i].get(n) or {}).get("object_xy") if i < len(reports) else None
            if xy is not None:
                traj[step] = xy
                break
    good = np.flatnonzero(np.isfinite(traj[:, 0]))
    if good.size == 0:
        raise SolverError("no node reported the object")
    # before the first observation, and while every reporter was down, hold the last estimate
    for t in range(sc.steps):
        if not np.isfinite(traj[t, 0]):
            prev = good[good < t]
            traj[t] = traj[prev[-1]] if prev.size else traj[good[0]]
    return {"cameras": poses, "trajectory": traj.tolist(),
            "sources": source, "stale": stale}
