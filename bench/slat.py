"""SLAT benchmark: accuracy of KF / BK / batch MAP on the paper-like scenarios, the paper's
Fig. 3 comparison of linearisations, and time per step against the number of cameras.

    .venv/bin/python bench/slat.py [--out out/bench_slat] [--quick]

Writes OUT/results.json, OUT/*.png and prints a Markdown summary (docs/benchmarks/slat.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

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
            "rejected_rows": int((~res.accepted).sum()),
            "relinearised": int(res.info.get("relinearised", 0)),
            "mean_d2": float(np.mean([v["d2"] for v in e["per_camera"].values()] or [0.0]))}


def accuracy(layouts, out: Path, seeds=(0,)):
    """KF, BK (K = 3, :data:`track.bk.LAGS` lags) and the batch MAP per layout and seed; the
    KF also as the paper's filter (never re-linearised), against the same batch."""
    rows = {}
    for lay in layouts:
        for seed in seeds:
            sc, truth = synth.generate(lay, seed)
            seen = len(set(sc.cam.tolist()))
            r = {"layout": lay, "seed": seed, "cameras": len(sc.cameras), "seen": seen,
                 "observations": int(sc.t.size), "steps": sc.steps,
                 "false_rows": len(truth["false_rows"])}
            tic = time.perf_counter()
            kf = run_kf(sc)
            r["kf"] = _row(kf, truth, time.perf_counter() - tic)
            tic = time.perf_counter()
            r["kf_plain"] = _row(run_kf(sc, relinearise=False), truth, time.perf_counter() - tic)
            tic = time.perf_counter()
            bk = run_bk(sc, 3)
            r["bk3"] = _row(bk, truth, time.perf_counter() - tic)
            tic = time.perf_counter()
            b = batch_map(sc, kf)
            r["batch"] = _row(b, truth, time.perf_counter() - tic)
            r["kf_over_batch"] = r["kf"]["rms_m"] / r["batch"]["rms_m"]
            r["bk_over_batch"] = r["bk3"]["rms_m"] / r["batch"]["rms_m"]
            r["kf_plain_over_batch"] = r["kf_plain"]["rms_m"] / r["batch"]["rms_m"]
            tg = truth_in_gauge(truth, kf.gauge)
            plot_png(out / f"{lay}_s{seed}_kf.png", kf, tg, f"{lay} seed {seed}: KF, + = truth")
            rows[f"{lay}/{seed}"] = r
            print(lay, seed, json.dumps(r), flush=True)
            (out / "accuracy.json").write_text(json.dumps(rows, indent=2))
    return rows


def consistency(cases, draws: int, out: Path, cliques=("tree",),
                until: int | None = None, velocity_scale: float = 1.0) -> dict:
    """KF, BK and the batch MAP over ``draws`` fresh noise draws of each (layout, seed).

    One draw's "inside 95 %" is a poor judge of an estimator: all cameras' errors hang on one
    gauge chain, so they leave their ellipses together. Over draws, a consistent estimator has
    mean d2 (squared Mahalanobis error per camera) near 2 and about 95 % inside on average.
    ``until``: only the rows before that step, i.e. the estimates a live run shows then;
    ``velocity_scale``: every estimator's eq. 1 noise is the scenario's times this.
    """
    res = {}
    for case in cases:
        lay, seed = case.split("/")
        sc0, truth = synth.generate(lay, int(seed))
        runs = []
        for d in range(draws):
            sc = synth.renoise(sc0, truth, 1000 + d)
            if until is not None:
                sc = sc.first_steps(until)
            sc = dataclasses.replace(sc, velocity_noise_std=sc.velocity_noise_std
                                     * velocity_scale)
            kf = run_kf(sc)
            r = {"draw": d, "kf": _row(kf, truth, 0.0)}
            for strategy in cliques:
                r[f"bk3_{strategy}"] = _row(run_bk(sc, 3, cliques=strategy), truth, 0.0)
            r["batch"] = _row(batch_map(sc, kf), truth, 0.0)
            runs.append(r)
            print(case, d, json.dumps(r), flush=True)
        summary = {}
        for m in [k for k in runs[0] if k != "draw"]:
            ins = np.array([r[m]["inside95"] for r in runs])
            summary[m] = {"mean_inside95": float(ins.mean()),
                          "draws_at_85": int((ins >= 0.85).sum()),
                          "mean_d2": float(np.mean([r[m]["mean_d2"] for r in runs])),
                          "rms_m": float(np.sqrt(np.mean([r[m]["rms_m"] ** 2 for r in runs])))}
        res[case] = {"draws": draws, "until": until, "velocity_scale": velocity_scale,
                     "runs": runs, "summary": summary}
        (out / "consistency.json").write_text(json.dumps(res, indent=2))
    return res


def consistency_markdown(res: dict) -> str:
    """One line per (scenario, estimator): the averages over the noise draws."""
    lines = ["| scenario | estimator | draws with >= 85 % inside | mean in 95 % | mean d2 "
             "(2 = consistent) | RMS over draws (m) |", "|---|---|---|---|---|---|"]
    names = {"kf": "KF", "batch": "batch MAP"}
    for case, r in res.items():
        label = case if r.get("until") is None else f"{case}, steps < {r['until']}"
        if r.get("velocity_scale", 1.0) != 1.0:
            label += f", velocity noise x{r['velocity_scale']:g}"
        for m, s in r["summary"].items():
            name = names.get(m) or f"BK K=3, {m.split('_', 1)[1]} cliques"
            lines.append(f"| {label} | {name} | {s['draws_at_85']} / {r['draws']} "
                         f"| {100 * s['mean_inside95']:.0f} % | {s['mean_d2']:.2f} "
                         f"| {s['rms_m']:.4f} |")
    return "\n".join(lines) + "\n"


def accuracy_markdown(rows: dict) -> str:
    """One line per (layout, seed): the estimators and the issue's targets."""
    head = ("| scenario | seed | cameras (seen) | obs | false | KF RMS (m) | KF in 95 % | KF ratio "
            "| BK RMS (m) | BK in 95 % | BK ratio | batch RMS (m) | batch in 95 % "
            "| paper's KF: RMS / in 95 % / ratio | re-linearisations KF / BK "
            "| KF / BK / batch time (s) |\n" + "|---" * 16 + "|\n")
    lines = []

    def mark(ok: bool, text: str) -> str:
        return text if ok else f"**{text}**"

    for r in rows.values():
        k, b, m = r["kf"], r["bk3"], r["batch"]
        kin, bin_ = f"{100 * k['inside95']:.0f} %", f"{100 * b['inside95']:.0f} %"
        kr, br = f"{r['kf_over_batch']:.2f}", f"{r['bk_over_batch']:.2f}"
        p = r.get("kf_plain")
        plain = (f"{p['rms_m']:.4f} / {100 * p['inside95']:.0f} % / "
                 f"{r['kf_plain_over_batch']:.2f}" if p else "")
        lines.append(
            f"| {r['layout']} | {r['seed']} | {r['cameras']} ({r['seen']}) | {r['observations']} "
            f"| {r['false_rows']} | {k['rms_m']:.4f} | {mark(k['inside95'] >= 0.85, kin)} "
            f"| {mark(r['kf_over_batch'] <= 1.3, kr)} | {b['rms_m']:.4f} "
            f"| {mark(b['inside95'] >= 0.85, bin_)} | {mark(r['bk_over_batch'] <= 1.5, br)} "
            f"| {m['rms_m']:.4f} | {100 * m['inside95']:.0f} % | {plain} "
            f"| {k.get('relinearised', 0)} / {b.get('relinearised', 0)} "
            f"| {k['seconds']:.0f} / {b['seconds']:.0f} / {m['seconds']:.0f} |")
    return head + "\n".join(lines) + "\n"


def fig3(out: Path, seed: int = 0):
    sc, truth = synth.generate("tower", seed)
    rows = {}
    for lin in ("abs-ekf", "abs-ukf", "rop-ukf", "hybrid"):
        tic = time.perf_counter()
        try:
            res = run_kf(sc, lin, relinearise=False)     # the paper's filters, as in Fig. 3
        except Exception as exc:                    # a diverging baseline is a result too
            rows[lin] = {"failed": str(exc)}
            continue
        rows[lin] = _row(res, truth, time.perf_counter() - tic)
        plot_png(out / f"fig3_{lin}.png", res, truth_in_gauge(truth, res.gauge),
                 f"tower: {lin}, + = truth")
        print("fig3", lin, json.dumps(rows[lin]), flush=True)
    return rows


class _LinearisationClock:
    """Wall time spent linearising observations (hybrid / unscented update of the local
    p(M, C_i), the inverse projection of a first sighting): the same work per observation
    whatever the number of cameras. The rest of a step (carrying the local result to the rest
    of the state, prediction and roll-up) is what grows with the cameras. Wraps the functions
    where the filters look them up, for the duration of a ``with`` block."""

    TARGETS = (("track.kf", "local_update"), ("track.kf", "unscented_update"),
               ("track.bk", "local_update"), ("track.bk", "unscented_update"),
               ("track.engine", "inverse_projection_uv"))

    def __init__(self):
        self.seconds = 0.0
        self._saved = []

    def _wrap(self, fn):
        def timed(*a, **k):
            tic = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.seconds += time.perf_counter() - tic
        return timed

    def __enter__(self):
        import importlib

        for mod, name in self.TARGETS:
            m = importlib.import_module(mod)
            fn = getattr(m, name)
            self._saved.append((m, name, fn))
            setattr(m, name, self._wrap(fn))
        return self

    def __exit__(self, *exc):
        for m, name, fn in self._saved:
            setattr(m, name, fn)
        self._saved.clear()


def _timed_run(sub: Scenario, backend, models) -> dict:
    from track.engine import run_filter

    with _LinearisationClock() as clock:
        run = run_filter(sub.t, sub.cam, sub.uv, models, backend, sub.pixel_noise_std,
                         steps=sub.steps)
    st = run.step_time_s[run.first_step:]
    n_steps, n_obs = len(st), int((sub.t >= run.first_step).sum())
    total, lin = float(st.sum()), clock.seconds
    return {"ms_per_step": 1e3 * total / n_steps, "lin_ms_per_step": 1e3 * lin / n_steps,
            "rest_ms_per_step": 1e3 * (total - lin) / n_steps,
            "rest_ms_per_obs": 1e3 * (total - lin) / max(n_obs, 1),
            "obs_per_step": n_obs / n_steps, "steps": n_steps}


def _slope(x, y) -> float:
    """Least-squares exponent p of y ~ x^p (log-log)."""
    import numpy as np

    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def timing(sizes, out: Path, steps: int = 300):
    """Time per step of the joint KF and BK (K = 3) on overhead grids of n cameras.

    Both filters hold every camera of the grid: the KF's state has a block per camera; BK's
    junction tree is built from the whole walk (every camera the marker ever reaches), then both
    run the same first ``steps`` steps. Per step the wall time is split into the linearisation
    (fixed per observation) and the rest, which is O(state^2) for the KF (Joseph carry-over to
    the whole covariance) and O(cliques) for BK (one message per tree edge per observation,
    prediction/roll-up per clique), for the paper's BK (chain cliques) and for run_bk's BK
    (``track.bk.LAGS`` past object positions in every clique, :data:`track.slat.CLIQUES`
    cliques: larger cliques, the same linear growth)."""
    from track.bk import LAGS, BKFilter
    from track.kf import JointKF
    from track.observation import models_from_scenario
    from track.slat import CLIQUES, junction_tree_for

    rows = []
    for n in sizes:
        sc, sub = synth.timing_grid(n, steps)
        models = models_from_scenario(sub)
        tree = junction_tree_for(sc, 3, gauge=int(sub.cam[0]))
        tree_lags = junction_tree_for(sc, 3, gauge=int(sub.cam[0]), strategy=CLIQUES)
        kf = JointKF(models, sub.pixel_noise_std, sub.velocity_noise_std)
        bk = BKFilter(models, tree, sub.pixel_noise_std, sub.velocity_noise_std)
        bk_lags = BKFilter(models, tree_lags, sub.pixel_noise_std, sub.velocity_noise_std,
                           lags=LAGS)
        row = {"cameras": len(sc.cameras), "kf_state_dim": int(kf.mean.size),
               "bk_cliques": len(tree.cliques), "bk_lags_cliques": len(tree_lags.cliques),
               "bk_lags_strategy": CLIQUES, "bk_cameras": len(tree.cameras()),
               "bk_lags": LAGS, "kf": _timed_run(sub, kf, models),
               "bk3": _timed_run(sub, bk, models), "bk3_lags": _timed_run(sub, bk_lags, models)}
        # the flat names older summaries read
        row["kf_ms"], row["bk3_ms"] = row["kf"]["ms_per_step"], row["bk3"]["ms_per_step"]
        rows.append(row)
        print("timing", json.dumps(row), flush=True)
    big = [r for r in rows if r["cameras"] >= 50]
    big = big if len(big) >= 2 else rows
    fit = {"kf_rest_exponent": _slope([r["kf_state_dim"] for r in big],
                                      [r["kf"]["rest_ms_per_obs"] for r in big]),
           "bk_rest_exponent": _slope([r["bk_cliques"] for r in big],
                                      [r["bk3"]["rest_ms_per_obs"] for r in big]),
           "bk_lags_rest_exponent": _slope([r["bk_lags_cliques"] for r in big],
                                           [r["bk3_lags"]["rest_ms_per_obs"] for r in big]),
           "fit_over_cameras": [r["cameras"] for r in big]}
    print("timing fit", json.dumps(fit), flush=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = [r["cameras"] for r in rows]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for key, label, mk, col in (("kf", "joint KF", "o", "C0"), ("bk3", "BK, K=3", "s", "C1"),
                                ("bk3_lags", f"BK, K=3, {LAGS} lags, {CLIQUES}", "^", "C2")):
        ax0.plot(c, [r[key]["ms_per_step"] for r in rows], mk + "-", color=col,
                 label=f"{label}: total")
        ax0.plot(c, [r[key]["lin_ms_per_step"] for r in rows], mk + ":", color=col,
                 label=f"{label}: linearisation")
        ax1.loglog(c, [r[key]["rest_ms_per_obs"] for r in rows], mk + "-", color=col,
                   label=label)
    ref = c[-1]
    for p, name in ((1, "slope 1"), (2, "slope 2")):
        y0 = rows[-1]["bk3" if p == 1 else "kf"]["rest_ms_per_obs"]
        ax1.loglog(c, [y0 * (x / ref) ** p for x in c], "k--" if p == 2 else "k:",
                   lw=0.8, label=name)
    ax0.set_xlabel("cameras")
    ax0.set_ylabel("ms per time step")
    ax0.legend(fontsize=7)
    ax1.set_xlabel("cameras")
    ax1.set_ylabel("ms per observation, without linearisation")
    ax1.legend(fontsize=7)
    fig.savefig(out / "timing.png", bbox_inches="tight")
    return {"rows": rows, "fit": fit}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/bench_slat")
    ap.add_argument("--quick", action="store_true", help="tower only, small timing sweep")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                    help="scenario seeds for the accuracy table (default 0 1 2)")
    ap.add_argument("--layouts", nargs="+",
                    default=["corridor", "grid", "mixed", "tower", "random"])
    ap.add_argument("--draws", type=int, default=8,
                    help="noise draws per scenario for --only consistency (default 8)")
    ap.add_argument("--cases", nargs="+", default=["corridor/2", "mixed/0"],
                    help="LAYOUT/SEED scenarios for --only consistency")
    ap.add_argument("--cliques", nargs="+", choices=("chain", "tree"), default=["tree"],
                    help="BK clique strategies for --only consistency (default tree)")
    ap.add_argument("--until", type=int, metavar="STEP",
                    help="--only consistency on the rows before STEP: the estimates a live "
                         "run shows at that step (default: the whole walk)")
    ap.add_argument("--velocity-scale", type=float, default=1.0, metavar="F",
                    help="--only consistency with eq. 1's velocity noise F times the "
                         "scenario's, in every estimator (default 1)")
    ap.add_argument("--only", choices=("accuracy", "consistency", "fig3", "timing"), nargs="+",
                    default=["accuracy", "fig3", "timing"], help="parts to run")
    args = ap.parse_args()
    if args.draws < 1:
        ap.error(f"--draws: expected at least 1, got {args.draws}")
    for case in args.cases:
        lay, _, seed = case.partition("/")
        if lay not in synth.LAYOUTS or not seed.isdigit():
            ap.error(f"--cases: expected LAYOUT/SEED with LAYOUT one of "
                     f"{', '.join(synth.LAYOUTS)}, got {case!r}")
    if args.until is not None and args.until < 2:
        ap.error(f"--until: expected a step of at least 2, got {args.until}")
    if not args.velocity_scale > 0:
        ap.error(f"--velocity-scale: expected a positive factor, got {args.velocity_scale}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {}
    if "accuracy" in args.only:
        res["accuracy"] = accuracy(["tower"] if args.quick else args.layouts, out,
                                   [0] if args.quick else args.seeds)
        (out / "accuracy.md").write_text(accuracy_markdown(res["accuracy"]))
        print(accuracy_markdown(res["accuracy"]))
    if "consistency" in args.only:
        res["consistency"] = consistency(args.cases, args.draws, out, args.cliques,
                                             args.until, args.velocity_scale)
        (out / "consistency.md").write_text(consistency_markdown(res["consistency"]))
        print(consistency_markdown(res["consistency"]))
    if "fig3" in args.only:
        res["fig3"] = fig3(out)
    if "timing" in args.only:
        res["timing"] = timing([10, 25] if args.quick else [10, 25, 50, 100, 200, 400], out)
    (out / "results.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
