"""SLAT peer benchmark: online iSAM2 (gtsam, track/isam2.py) on bench/slat.py's scenarios.

    .venv/bin/pip install 'rig[bench]'     # or: .venv/bin/pip install 'gtsam>=4.3,<5'
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/slat_isam2.py [--out out/bench_slat_isam2]
                                                              [--quick]

Per scenario (track.synth.generate(layout, seed=0), the same observations and false
detections as bench/slat.py): iSAM2's accuracy with track.gauge.errors (gauge frame, after
rigid alignment, inside 95 % from iSAM2's marginal covariances), time per step, and, on the
same run, the batch MAP (started from the KF, as in bench/slat.py) for the ratio; plus the
iSAM2 graph solved to convergence by Levenberg-Marquardt (offline), which separates what the
incremental solver leaves on the table from what the graph itself (kernel, initialisation)
gives. Then the robust kernel on the scenarios with false detections, and time per step against
the number of cameras (synth.grid, first 300 steps, as bench/slat.py's timing()).

Writes OUT/results.json, OUT/timing_isam2.png and prints Markdown tables
(docs/benchmarks/slat_isam2.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.files import write_json
from track import synth
from track.batch import batch_map
from track.gauge import errors
from track.isam2 import Isam2Options, run_isam2
from track.slat import run_kf


def _accuracy(poses, gauge, truth) -> dict:
    e = errors(poses, gauge, truth)
    return {"posed": len(poses), "rms_m": e["rms_m"], "rms_aligned_m": e["rms_aligned_m"],
            "rms_yaw_deg": e["rms_yaw_deg"], "inside95": e["inside95"]}


def _lm_on_graph(res) -> tuple[dict, float, float]:
    """The final iSAM2 graph solved by gtsam's Levenberg-Marquardt from iSAM2's estimate:
    camera poses with covariances from gtsam.Marginals, and the graph error before / after."""
    import gtsam

    isam = res.info["isam2"]
    graph, start = isam.getFactorsUnsafe(), isam.calculateEstimate()
    # removed factors of re-initialised cameras leave null slots: copy the live ones
    live = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        if graph.exists(i):
            live.add(graph.at(i))
    opt = gtsam.LevenbergMarquardtOptimizer(live, start, gtsam.LevenbergMarquardtParams())
    sol = opt.optimize()
    # covariances at the LM optimum: one batch QR elimination (a fresh iSAM2 with QR), since
    # gtsam.Marginals (Cholesky) meets the same indeterminate chains as iSAM2's Cholesky
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    marg = gtsam.ISAM2(params)
    marg.update(live, sol)
    poses = {}
    for name, key in res.info["camera_keys"].items():
        p = sol.atPose2(key)
        m = np.array([p.x(), p.y(), p.theta()])
        c, s = np.cos(m[2]), np.sin(m[2])
        A = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        P = A @ marg.marginalCovariance(key) @ A.T
        poses[name] = (m, 0.5 * (P + P.T))
    return poses, float(live.error(start)), float(live.error(sol))


def accuracy(layouts, seed: int = 0) -> dict:
    rows = {}
    for lay in layouts:
        sc, truth = synth.generate(lay, seed)
        r = {"cameras": len(sc.cameras), "seen": len(set(sc.cam.tolist())),
             "observations": int(sc.t.size), "steps": sc.steps,
             "false_rows": len(truth["false_rows"])}
        tic = time.perf_counter()
        res = run_isam2(sc)
        total = time.perf_counter() - tic
        st = res.step_time_s[res.info["first_step"]:]
        r["isam2"] = {**_accuracy(res.poses, res.gauge, truth), "seconds": total,
                      "mean_step_ms": 1e3 * float(st.mean()),
                      "max_step_ms": 1e3 * float(st.max()),
                      "reinitialised": len(res.info["reinitialised"]),
                      "posed_after_last_step": len(res.info["posed_after_last_step"]),
                      "rows_beyond_gate": res.info["rows_outlier"]}
        tic = time.perf_counter()
        lm_poses, err0, err1 = _lm_on_graph(res)
        r["isam2_graph_lm"] = {**_accuracy(lm_poses, res.gauge, truth),
                               "seconds": time.perf_counter() - tic,
                               "graph_error_isam2": err0, "graph_error_lm": err1}
        kf = run_kf(sc)
        tic = time.perf_counter()                    # the batch alone, as in bench/slat.py
        b = batch_map(sc, kf)
        r["batch"] = {**_accuracy(b.poses, b.gauge, truth), "seconds": time.perf_counter() - tic}
        # the same batch MAP started from iSAM2's estimate and inliers instead of the KF's:
        # a reference that does not depend on the online filter reaching the right basin
        tic = time.perf_counter()
        bi = batch_map(sc, res)
        r["batch_from_isam2"] = {**_accuracy(bi.poses, bi.gauge, truth),
                                 "seconds": time.perf_counter() - tic}
        r["isam2_over_batch"] = r["isam2"]["rms_m"] / r["batch"]["rms_m"]
        rows[lay] = r
        print(lay, json.dumps(r), flush=True)
    return rows


def kernels(layouts, seed: int = 0) -> dict:
    rows = {}
    for lay in layouts:
        sc, truth = synth.generate(lay, seed)
        for robust, k in (("cauchy", 2.3849), ("huber", 1.345), ("none", 1.0)):
            tic = time.perf_counter()
            try:
                res = run_isam2(sc, Isam2Options(robust=robust, robust_k=k))
            except Exception as exc:                 # a failing variant is a result too
                rows[f"{lay}/{robust}"] = {"failed": str(exc).strip().splitlines()[0]}
                continue
            rows[f"{lay}/{robust}"] = {**_accuracy(res.poses, res.gauge, truth),
                                       "seconds": time.perf_counter() - tic,
                                       "reinitialised": len(res.info["reinitialised"])}
            print("kernel", lay, robust, json.dumps(rows[f"{lay}/{robust}"]), flush=True)
    return rows


def timing(sizes, out: Path, steps: int = 300) -> list:
    rows = []
    for n in sizes:
        sc, sub = synth.timing_grid(n, steps)
        tic = time.perf_counter()
        res = run_isam2(sub)
        total = time.perf_counter() - tic
        st = res.step_time_s[res.info["first_step"]:]
        rows.append({"cameras": len(sc.cameras), "seen": len(set(sub.cam.tolist())),
                     "posed": len(res.poses),
                     "isam2_ms": 1e3 * float(st.mean()), "isam2_max_ms": 1e3 * float(st.max()),
                     "isam2_median_ms": 1e3 * float(np.median(st)), "steps": len(st),
                     "seconds": total})
        print("timing", json.dumps(rows[-1]), flush=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=110)
    c = [r["cameras"] for r in rows]
    ax.plot(c, [r["isam2_ms"] for r in rows], "o-", label="iSAM2 mean")
    ax.plot(c, [r["isam2_median_ms"] for r in rows], "s--", label="iSAM2 median")
    ax.set_xlabel("cameras")
    ax.set_ylabel("ms per time step")
    ax.set_yscale("log")
    ax.legend()
    fig.savefig(out / "timing_isam2.png", bbox_inches="tight")
    return rows


def history(out: Path, cols: int = 20) -> dict:
    """One long run on a 5 x ``cols`` grid (all steps): time per step against the number of
    cameras posed so far, i.e. against the size of the graph iSAM2 carries."""
    sc, truth = synth.grid(seed=1, rows=5, cols=cols)
    tic = time.perf_counter()
    res = run_isam2(sc)
    total = time.perf_counter() - tic
    t0 = res.info["first_step"]
    st = res.step_time_s[t0:]
    names = sc.camera_names
    gauge_step = int(sc.t[np.flatnonzero(sc.cam == names.index(res.gauge))[0]])
    starts = [gauge_step, *res.info["init_step"].values()]
    posed = np.searchsorted(np.sort(starts), np.arange(t0, t0 + len(st)), side="right")
    bins = []
    for lo in range(0, int(posed.max()) + 1, 10):
        sel = (posed >= lo) & (posed < lo + 10)
        if sel.any():
            bins.append({"posed": f"{lo}-{lo + 9}", "steps": int(sel.sum()),
                         "mean_ms": 1e3 * float(st[sel].mean()),
                         "median_ms": 1e3 * float(np.median(st[sel])),
                         "max_ms": 1e3 * float(st[sel].max())})
    e = _accuracy(res.poses, res.gauge, truth)
    row = {"cameras": len(sc.cameras), "seen": len(set(sc.cam.tolist())), "steps": len(st),
           "observations": int(sc.t.size), "seconds": total, **e, "bins": bins}
    print("history", json.dumps(row), flush=True)
    return row


def markdown(res: dict) -> str:
    out: list[str] = []
    acc, ker, tim = res.get("accuracy", {}), res.get("kernels", {}), res.get("timing", [])
    if acc:
        out += ["| scenario | cameras (seen) | obs | false | method | posed | RMS pos (m) | "
                "RMS aligned (m) | RMS yaw (deg) | inside 95 % | ratio to batch | mean / max "
                "ms per step | time (s) |", "|" + "---|" * 13]
    for lay, r in acc.items():
        head = f"| {lay} | {r['cameras']} ({r['seen']}) | {r['observations']} | " \
               f"{r['false_rows']} |"
        b = r["batch"]["rms_m"]
        for key, label in (("isam2", "iSAM2"), ("isam2_graph_lm", "iSAM2 graph + LM"),
                           ("batch", "batch MAP (from KF)"),
                           ("batch_from_isam2", "batch MAP (from iSAM2)")):
            m = r[key]
            ms = (f"{m['mean_step_ms']:.1f} / {m['max_step_ms']:.0f}" if key == "isam2"
                  else "-")
            out.append(f"{head} {label} | {m['posed']} | {m['rms_m']:.3f} | "
                       f"{m['rms_aligned_m']:.3f} | {m['rms_yaw_deg']:.2f} | "
                       f"{100 * m['inside95']:.0f} % | {m['rms_m'] / b:.2f} | {ms} | "
                       f"{m['seconds']:.1f} |")
    if acc:
        out += ["", "| scenario | re-initialised | posed after last step | rows beyond gate | "
                "graph error iSAM2 / LM |", "|---|---|---|---|---|"]
    for lay, r in acc.items():
        m, g = r["isam2"], r["isam2_graph_lm"]
        out.append(f"| {lay} | {m['reinitialised']} | {m['posed_after_last_step']} | "
                   f"{m['rows_beyond_gate']} | {g['graph_error_isam2']:.0f} / "
                   f"{g['graph_error_lm']:.0f} |")
    if ker:
        out += ["", "| scenario / kernel | posed | RMS pos (m) | RMS aligned (m) | "
                "inside 95 % | re-initialised | time (s) |", "|---|---|---|---|---|---|---|"]
    for k, m in ker.items():
        if "failed" in m:
            out.append(f"| {k} | failed: {m['failed']} | | | | | |")
            continue
        out.append(f"| {k} | {m['posed']} | {m['rms_m']:.3f} | {m['rms_aligned_m']:.3f} | "
                   f"{100 * m['inside95']:.0f} % | {m['reinitialised']} | "
                   f"{m['seconds']:.1f} |")
    if tim:
        out += ["", "| cameras | seen | posed | mean ms/step | median ms/step | max ms/step | "
                "total (s) |", "|---|---|---|---|---|---|---|"]
    for r in tim:
        out.append(f"| {r['cameras']} | {r['seen']} | {r['posed']} | {r['isam2_ms']:.1f} | "
                   f"{r['isam2_median_ms']:.1f} | {r['isam2_max_ms']:.0f} | "
                   f"{r['seconds']:.1f} |")
    if "history" in res:
        h = res["history"]
        out += ["", f"History: grid of {h['cameras']} cameras ({h['seen']} seen), all "
                f"{h['steps']} steps, {h['posed']} posed, RMS {h['rms_m']:.3f} m "
                f"(aligned {h['rms_aligned_m']:.3f} m), inside 95 % "
                f"{100 * h['inside95']:.0f} %, {h['seconds']:.0f} s in all.", "",
                "| cameras posed so far | steps | mean ms/step | median ms/step | max ms/step |",
                "|---|---|---|---|---|"]
        for b in h["bins"]:
            out.append(f"| {b['posed']} | {b['steps']} | {b['mean_ms']:.1f} | "
                       f"{b['median_ms']:.1f} | {b['max_ms']:.0f} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/bench_slat_isam2")
    ap.add_argument("--quick", action="store_true", help="tower only, small timing sweep")
    ap.add_argument("--sections", default="accuracy,kernels,timing,history",
                    help="comma-separated subset of accuracy,kernels,timing,history")
    args = ap.parse_args()
    try:
        import gtsam  # noqa: F401
    except ImportError:
        sys.exit("error: gtsam is not installed: .venv/bin/pip install 'gtsam>=4.3,<5'")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sections = set(args.sections.split(","))
    res = {}
    if "accuracy" in sections:
        res["accuracy"] = accuracy(["tower"] if args.quick else
                                   ["corridor", "grid", "mixed", "tower", "random"])
    if "kernels" in sections:
        res["kernels"] = kernels(["random"] if args.quick else ["mixed", "random", "tower"])
    if "timing" in sections:
        res["timing"] = timing([10, 25] if args.quick else [10, 25, 50, 100, 200], out)
    if "history" in sections:
        res["history"] = history(out, cols=4 if args.quick else 20)
    write_json(out / "results.json", res)
    print(markdown(res))


if __name__ == "__main__":
    main()
