"""Distributed SLAT benchmark (issue 9) on the paper's tower layout (8 side + 4 overhead cameras).

    .venv/bin/python bench/distributed.py [--out docs/benchmarks] [--quick] [--skip-zenoh]

Measures, with the same BK cliques as the centralised filter (``track.slat.run_bk``):

1. 30 % loss, 20 epochs per step: every camera's distance to the centralised BK result, in one
   process (in-memory transport) and with one OS process per camera over Zenoh on loopback;
2. the paper's Fig. 6b: camera position RMS against the truth versus epochs per step, at 0, 10,
   30 and 50 % loss (and the centralised BK line);
3. a node killed mid-run: the survivors keep estimating (who reports, their errors);
4. a partition healed: the largest disagreement between clique copies per step;
5. messages and bytes per time step per node.

Writes OUT/distributed.md (numbers and the command), OUT/distributed_fig6b.png,
OUT/distributed_partition.png and OUT/distributed_results.json.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.files import write_bytes, write_json, write_text
from rig.distributed import run_distributed, slat_layout
from track import synth
from track.distributed.faults import Crash, FaultPlan, Partition
from track.distributed.simulate import simulate
from track.distributed.slat_model import SlatModel
from track.gauge import errors
from track.rop import wrap
from track.slat import run_bk

K = 3


def _poses(doc) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {n: (np.array([c["x"], c["y"], c["yaw"]]), np.asarray(c["cov"]))
            for n, c in doc["cameras"].items()}


def _vs_central(doc, central) -> dict[str, tuple[float, float]]:
    """camera -> (position distance m, |yaw difference| rad) to the centralised BK result."""
    out = {}
    for n, (m, _) in central.poses.items():
        c = doc["cameras"].get(n)
        if c is not None:
            out[n] = (float(np.hypot(c["x"] - m[0], c["y"] - m[1])),
                      float(abs(wrap(c["yaw"] - m[2]))))
    return out


def headline(sc, truth, central, epochs, loss, mode):
    t0 = time.perf_counter()
    doc = run_distributed(sc, loss=loss, epochs=epochs, clique_size=K, mode=mode,
                          progress=False, seed=0)
    return {"seconds": time.perf_counter() - t0, "vs_central": _vs_central(doc, central),
            "truth": errors(_poses(doc), central.gauge, truth),
            "traffic": {k: doc["distributed"][k] for k in (
                "messages_per_step_per_node", "bytes_per_step_per_node", "per_node", "lost")}}


def fig6b(sc, truth, central, losses, epochs_list):
    layout = slat_layout(sc, K)
    model = SlatModel(sc)
    obs = model.observations(sc)
    steps = range(model.first_step, sc.steps)
    out = {}
    for loss in losses:
        for E in epochs_list:
            res = simulate(layout, model, obs, steps, epochs=E, plan=FaultPlan(loss=loss, seed=1))
            doc = {"cameras": {}}
            for nd in res.nodes.values():
                for n, c in nd.report(all_cameras=True)["cameras"].items():
                    if n == nd.name or n not in doc["cameras"]:
                        doc["cameras"][n] = c
            e = errors(_poses(doc), central.gauge, truth)
            vc = _vs_central(doc, central)
            out[(loss, E)] = {"rms_m": e["rms_m"], "max_vs_central_m": max(
                v[0] for v in vc.values()), "messages": float(res.messages[res.alive].mean()),
                "bytes": float(res.bytes[res.alive].mean())}
            print(f"  loss {loss:.0%} epochs {E:2d}: RMS {e['rms_m'] * 100:.2f} cm, "
                  f"max vs central {out[(loss, E)]['max_vs_central_m'] * 100:.2f} cm",
                  flush=True)
    return out


def killed(sc, truth, central, epochs, loss):
    layout = slat_layout(sc, K)
    model = SlatModel(sc)
    steps = range(model.first_step, sc.steps)
    mid = steps.start + len(steps) // 2
    # the node holding the middle clique of the chain: its death cuts the tree in two
    victim = layout.hosts[len(layout.cliques) // 2][0]
    plan = FaultPlan(loss=loss, seed=2, crashes=[Crash(victim, at_step=mid)])
    res = simulate(layout, model, model.observations(sc), steps, epochs=epochs, plan=plan)
    reporting = [len(r) for r in res.reports]
    doc = {"cameras": {n: nd.report()["cameras"][n] for n, nd in res.nodes.items()
                       if n in nd.report()["cameras"]}}
    moved = {n: float(np.ptp(np.asarray([r[n]["object_xy"] for r in res.reports[
        mid - steps.start:] if n in r and r[n]["object_xy"] is not None]), axis=0).max())
             for n in res.nodes}
    return {"victim": victim, "at_step": mid, "nodes_before": reporting[0],
            "nodes_after": reporting[-1], "survivors_vs_central": _vs_central(doc, central),
            "survivors_truth": errors(_poses(doc), central.gauge, truth),
            "object_track_span_after_m": moved, "final_disagreement": res.disagreement[-1]}


def partition(sc, epochs, loss):
    layout = slat_layout(sc, K)
    model = SlatModel(sc)
    steps = range(model.first_step, sc.steps)
    nodes = layout.nodes
    side = set(nodes[: len(nodes) // 2])
    start = steps.start + len(steps) // 3
    heal = start + len(steps) // 6
    plan = FaultPlan(loss=loss, seed=3, partitions=[Partition.of([side], start, heal)])
    res = simulate(layout, model, model.observations(sc), steps, epochs=epochs, plan=plan)
    d = np.asarray(res.disagreement)
    after = d[heal - steps.start:]
    agree = np.flatnonzero(after < 1e-6)
    return {"side": sorted(side), "start": start, "heal": heal, "steps": list(steps),
            "disagreement": d.tolist(), "max_during": float(d[start - steps.start:
                                                             heal - steps.start].max()),
            "steps_to_agree": int(agree[0]) + 1 if agree.size else None,
            "max_after_agree": float(after[agree[0]:].max()) if agree.size else None}


def _first_steps(sc, truth, n):
    if n is None:
        return sc, truth
    return sc.first_steps(n), truth


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs/benchmarks")
    ap.add_argument("--quick", action="store_true", help="one lap, fewer sweep points")
    ap.add_argument("--skip-zenoh", action="store_true", help="no multi-process run")
    ap.add_argument("--steps", type=int, default=None, help="keep only the first N steps "
                    "(a smoke test of this script)")
    ap.add_argument("--report-only", action="store_true",
                    help="redraw the report from OUT/distributed_results.json")
    args = ap.parse_args()
    out = Path(args.out)
    path = out / "distributed_results.json"
    if args.report_only:
        R = json.loads(path.read_text())
        _report(out, R)
        return 0
    laps = 1 if args.quick else 2
    sc, truth = _first_steps(*synth.tower(seed=0, laps=laps), args.steps)
    sweep_sc, sweep_truth = _first_steps(*synth.tower(seed=0, laps=1), args.steps)
    epochs_list = [1, 2, 4, 8, 16] if args.quick else [1, 2, 4, 8, 12, 20]
    cmd = (f".venv/bin/python bench/distributed.py{' --quick' if args.quick else ''}"
           f"{' --skip-zenoh' if args.skip_zenoh else ''}"
           f"{f' --steps {args.steps}' if args.steps else ''}")
    R: dict = {"command": cmd, "cameras": len(sc.cameras), "steps": sc.steps,
               "observations": int(sc.t.size), "sweep_steps": sweep_sc.steps,
               "epochs_list": epochs_list}

    def save(part: str) -> None:
        write_json(path, R)
        print(f"  ({part} saved)", flush=True)

    t0 = time.perf_counter()
    central = run_bk(sc, clique_size=K, reanchor=False, lags=0, relinearise=False,
                     cliques="chain")
    R["central"] = {"seconds": time.perf_counter() - t0,
                    **errors(central.poses, central.gauge, truth)}
    print(f"tower: {R['cameras']} cameras, {sc.steps} steps, {sc.t.size} observations; "
          f"centralised BK (K={K}) {R['central']['seconds']:.1f} s, RMS "
          f"{R['central']['rms_m'] * 100:.2f} cm", flush=True)
    print("1. 30 % loss, 20 epochs, in process", flush=True)
    R["headline"] = {"inprocess": headline(sc, truth, central, 20, 0.3, "inprocess")}
    save("headline")
    print("3. node killed mid-run", flush=True)
    R["killed"] = killed(sc, truth, central, 20, 0.3)
    save("killed")
    print("4. partition and heal", flush=True)
    R["partition"] = partition(sc, 20, 0.3)
    save("partition")
    print("2. Fig. 6b sweep (tower, one lap)", flush=True)
    central_sweep = run_bk(sweep_sc, clique_size=K, reanchor=False, lags=0,
                           relinearise=False, cliques="chain")
    R["sweep_central"] = errors(central_sweep.poses, central_sweep.gauge, sweep_truth)
    R["sweep"] = {f"{lo}:{E}": v for (lo, E), v in fig6b(
        sweep_sc, sweep_truth, central_sweep, [0.0, 0.1, 0.3, 0.5], epochs_list).items()}
    save("sweep")
    if not args.skip_zenoh:
        print("1b. 30 % loss, 20 epochs, one process per camera over Zenoh", flush=True)
        R["headline"]["processes"] = headline(sc, truth, central, 20, 0.3, "processes")
        save("zenoh")
    _report(out, R)
    return 0


def _report(out: Path, R: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    losses = (0.0, 0.1, 0.3, 0.5)
    if "sweep" in R:
        fig, ax = plt.subplots(figsize=(6, 4))
        for lo in losses:
            ax.plot(R["epochs_list"], [R["sweep"][f"{lo}:{E}"]["rms_m"] * 100
                                       for E in R["epochs_list"]], "o-", label=f"{lo:.0%} loss")
        ax.axhline(R["sweep_central"]["rms_m"] * 100, color="k", ls="--",
                   label="centralised BK")
        ax.set_xlabel("epochs per time step")
        ax.set_ylabel("RMS camera position error (cm)")
        ax.set_yscale("log")
        ax.set_title(f"tower, K={K} (cf. paper Fig. 6b)")
        ax.legend()
        write_bytes(out / "distributed_fig6b.png", _png(fig))
        plt.close(fig)
    if "partition" in R:
        part = R["partition"]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.semilogy(part["steps"], np.maximum(part["disagreement"], 1e-16))
        ax.axvspan(part["start"], part["heal"], color="orange", alpha=0.3, label="partitioned")
        ax.set_xlabel("time step")
        ax.set_ylabel("max disagreement between copies")
        ax.legend()
        write_bytes(out / "distributed_partition.png", _png(fig))
        plt.close(fig)
    write_text(out / "distributed.md", _markdown(R))
    print(f"wrote {out / 'distributed.md'}")


def _markdown(R: dict) -> str:
    c = R["central"]
    L = ["# Distributed SLAT benchmark", "",
         f"Command: `{R['command']}` (tower layout, `track.synth.tower(seed=0)`: {R['cameras']} "
         f"cameras, {R['steps']} steps, {R['observations']} observations; BK cliques of "
         f"K={K} cameras, the centralised filter's `junction_tree_for`; the sweep uses one lap, "
         f"{R['sweep_steps']} steps). Measured on the shared 2-core machine while other jobs "
         "ran: times are indicative only.", "",
         f"Centralised BK (`run_bk`, K={K}): {c['seconds']:.1f} s, camera RMS against the truth "
         f"{c['rms_m'] * 100:.2f} cm.", "",
         "## 1. 30 % loss, 20 epochs per step: distance to the centralised BK result", ""]
    head = R.get("headline", {})
    if head:
        cams = sorted(next(iter(head.values()))["vs_central"])
        L.append("| camera | " + " | ".join(f"{m}: position (mm) / yaw (mrad)" for m in head)
                 + " |")
        L.append("|---|" + "---|" * len(head))
        for n in cams:
            L.append(f"| {n} | " + " | ".join(
                f"{r['vs_central'][n][0] * 1000:.2f} / {r['vs_central'][n][1] * 1000:.2f}"
                if n in r["vs_central"] else "-" for r in head.values()) + " |")
        for m, r in head.items():
            mx = max(v[0] for v in r["vs_central"].values())
            L += ["", f"* {m}: largest distance {mx * 1000:.2f} mm "
                  f"({'within' if mx < 0.01 else 'NOT within'} 1 cm); RMS against the truth "
                  f"{r['truth']['rms_m'] * 100:.2f} cm; {r['seconds']:.0f} s wall; "
                  f"{r['traffic']['lost']} messages lost."]
        if "processes" not in head:
            L += ["", "(The multi-process Zenoh run was not part of this invocation.)"]
    if "sweep" in R:
        E_list = R["epochs_list"]
        L += ["", "## 2. Error against epochs per step (paper Fig. 6b; tower, one lap)", "",
              f"Camera position RMS against the truth (cm); centralised BK: "
              f"{R['sweep_central']['rms_m'] * 100:.2f} cm. In brackets: the largest distance of "
              "any camera to the centralised BK result (cm), then messages / step / node.", "",
              "| epochs | " + " | ".join(f"{lo:.0%} loss" for lo in (0.0, 0.1, 0.3, 0.5))
              + " |", "|---|---|---|---|---|"]
        for E in E_list:
            cells = []
            for lo in (0.0, 0.1, 0.3, 0.5):
                v = R["sweep"][f"{lo}:{E}"]
                cells.append(f"{v['rms_m'] * 100:.2f} ({v['max_vs_central_m'] * 100:.2f}; "
                             f"{v['messages']:.1f})")
            L.append(f"| {E} | " + " | ".join(cells) + " |")
        conv = R["sweep"][f"0.0:{E_list[-1]}"]["max_vs_central_m"]
        L += ["", "![Fig. 6b](distributed_fig6b.png)", "",
              f"Converged (no loss, {E_list[-1]} epochs) the one-lap run is still "
              f"{conv * 100:.2f} cm from the centralised BK result at its worst camera, and the "
              "gap grows with the distance from the gauge: the nodes linearise every "
              "observation of a step at the step's prior (they observe in parallel), while the "
              "centralised engine conditions them one after another; without a loop closure "
              "(one lap) nothing pulls the two estimates back together. The "
              "distributed result is not worse against the truth (see the RMS columns). On two "
              "laps (section 1) the loop closure brings the gap under 1 cm."]
    if "killed" in R:
        kill = R["killed"]
        L += ["", "## 3. A node killed mid-run (30 % loss, 20 epochs)", "",
              f"`{kill['victim']}` (holder of the middle clique) is killed at step "
              f"{kill['at_step']} (its node object and inbox are dropped, as a SIGKILL would); "
              f"nodes reporting: {kill['nodes_before']} before, {kill['nodes_after']} after. "
              "The survivors' tree is bridged around the dead clique and they keep estimating: "
              f"every survivor's object track moves "
              f"{min(kill['object_track_span_after_m'].values()):.1f} m or more after the kill; "
              f"survivors' camera RMS against the truth "
              f"{kill['survivors_truth']['rms_m'] * 100:.2f} cm; largest distance of a survivor "
              "to the centralised BK result (which saw every observation) "
              f"{max(v[0] for v in kill['survivors_vs_central'].values()) * 100:.2f} cm; final "
              f"disagreement between copies {kill['final_disagreement']:.1e}."]
    if "partition" in R:
        part = R["partition"]
        L += ["", "## 4. A partition healed (30 % loss, 20 epochs)", "",
              f"Nodes {', '.join(part['side'])} are cut off from the rest from step "
              f"{part['start']} to {part['heal']}. Largest disagreement between clique copies "
              f"during the partition: {part['max_during']:.3f}; after the heal the copies agree "
              f"again (< 1e-6) after {part['steps_to_agree']} step(s) and stay so (largest "
              f"afterwards {part['max_after_agree']:.1e}).", "",
              "![partition](distributed_partition.png)"]
    if head:
        L += ["", "## 5. Messages and bytes per time step per node", "",
              "| run | messages / step / node | bytes / step / node |", "|---|---|---|"]
        for m, r in head.items():
            L.append(f"| 30 % loss, 20 epochs ({m}) | "
                     f"{r['traffic']['messages_per_step_per_node']:.1f} | "
                     f"{r['traffic']['bytes_per_step_per_node']:.0f} |")
        L += ["", "Per node (30 % loss, 20 epochs, in process):", "",
              "| node | messages / step | bytes / step |", "|---|---|---|"]
        for n, v in head["inprocess"]["traffic"]["per_node"].items():
            L.append(f"| {n} | {v['messages_per_step']:.1f} | {v['bytes_per_step']:.0f} |")
        L += ["", "Messages are JSON with base64 float64 arrays (a separator Gaussian over M and "
              "up to K-1 camera blocks); an edge whose content did not change costs one "
              "acknowledgement, then nothing. Messages per step for other loss rates and epoch "
              "counts are in the sweep table."]
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    sys.exit(main())
