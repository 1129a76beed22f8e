"""SLAT benchmark: accuracy of KF / BK / batch MAP on the paper-like scenarios, the paper's
Fig. 3 comparison of linearisations, and time per step against the number of cameras.

    .venv/bin/python bench/slat.py [--out out/bench_slat] [--quick]

Writes OUT/results.json, OUT/*.png and prints a Markdown summary (docs/benchmarks/slat.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.viz_slat import plot_png
from track import synth
from track.batch import batch_map
from track.gauge import errors, truth_in_gauge
from track.scenario import Scenario
from track.slat import run_bk, run_kf


def _row(res, truth, seconds):
    e = errors(res.poses, res.gauge, truth)
    return {"posed": len(res.poses), "rms_m": e["rms_m"], "rms_aligned_m": e["rms_aligned_m"],
            "rms_yaw_deg": e["rms_yaw_deg"], "inside95": e["inside95"], "seconds": seconds,
            "rejected_rows": int((~res.accepted).sum())}


def accuracy(layouts, out: Path, seed: int = 0):
    rows = {}
    for lay in layouts:
        sc, truth = synth.generate(lay, seed)
        seen = len(set(sc.cam.tolist()))
        r = {"cameras": len(sc.cameras), "seen": seen, "observations": int(sc.t.size),
             "steps": sc.steps, "false_rows": len(truth["false_rows"])}
        tic = time.perf_counter()
        kf = run_kf(sc)
        r["kf"] = _row(kf, truth, time.perf_counter() - tic)
        tic = time.perf_counter()
        bk = run_bk(sc, 3)
        r["bk3"] = _row(bk, truth, time.perf_counter() - tic)
        tic = time.perf_counter()
        b = batch_map(sc, kf)
        r["batch"] = _row(b, truth, time.perf_counter() - tic)
        r["kf_over_batch"] = r["kf"]["rms_m"] / r["batch"]["rms_m"]
        r["bk_over_batch"] = r["bk3"]["rms_m"] / r["batch"]["rms_m"]
        tg = truth_in_gauge(truth, kf.gauge)
        plot_png(out / f"{lay}_kf.png", kf, tg, f"{lay}: KF (hybrid), + = truth")
        rows[lay] = r
        print(lay, json.dumps(r), flush=True)
    return rows


def fig3(out: Path, seed: int = 0):
    sc, truth = synth.generate("tower", seed)
    rows = {}
    for lin in ("abs-ekf", "abs-ukf", "rop-ukf", "hybrid"):
        tic = time.perf_counter()
        try:
            res = run_kf(sc, lin)
        except Exception as exc:                    # a diverging baseline is a result too
            rows[lin] = {"failed": str(exc)}
            continue
        rows[lin] = _row(res, truth, time.perf_counter() - tic)
        plot_png(out / f"fig3_{lin}.png", res, truth_in_gauge(truth, res.gauge),
                 f"tower: {lin}, + = truth")
        print("fig3", lin, json.dumps(rows[lin]), flush=True)
    return rows


def timing(sizes, out: Path, steps: int = 300):
    rows = []
    for n in sizes:
        cols = max(n // 5, 2)
        sc, _ = synth.grid(seed=1, rows=n // cols, cols=cols)
        keep = sc.t < steps
        sub = Scenario(sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std, sc.cameras,
                       sc.t[keep], sc.cam[keep], sc.uv[keep])
        kf = run_kf(sub)
        bk = run_bk(sub, 3)
        a, b = kf.step_time_s[kf.run.first_step:], bk.step_time_s[bk.run.first_step:]
        rows.append({"cameras": len(sc.cameras), "kf_ms": 1e3 * float(a.mean()),
                     "bk3_ms": 1e3 * float(b.mean()), "steps": len(a)})
        print("timing", json.dumps(rows[-1]), flush=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=110)
    c = [r["cameras"] for r in rows]
    ax.plot(c, [r["kf_ms"] for r in rows], "o-", label="joint KF")
    ax.plot(c, [r["bk3_ms"] for r in rows], "s-", label="BK, clique size 3")
    ax.set_xlabel("cameras")
    ax.set_ylabel("ms per time step")
    ax.legend()
    fig.savefig(out / "timing.png", bbox_inches="tight")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/bench_slat")
    ap.add_argument("--quick", action="store_true", help="tower only, small timing sweep")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {}
    res["accuracy"] = accuracy(["tower"] if args.quick else
                               ["corridor", "grid", "mixed", "tower", "random"], out)
    res["fig3"] = fig3(out)
    res["timing"] = timing([10, 25] if args.quick else [10, 25, 50, 100, 200], out)
    (out / "results.json").write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
