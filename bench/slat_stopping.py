"""Is the live stop advice premature? (issue 8: knowing when to stop)

Each scenario's rows are fed to :class:`track.live.LiveSlat` step by step, as a live walk
would; every 5 steps the status is read. For each camera, at the first step the rule calls it
done (95 % position region below ``--radius``, yaw below 2 degrees), its error against the
truth is taken there, in the gauge frame of that moment. A rule worth following calls a
camera done only when it is: its error then should be below the radius it promises (and the
truth inside the 95 % ellipse about 95 % of the time).

    .venv/bin/python bench/slat_stopping.py --out out/bench_stop --cases grid/1 --radius 0.1 0.5
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from track import synth
from track.gauge import truth_in_gauge
from track.live import LiveSlat
from track.stopping import CHI2_95

EVERY = 5   # steps between status reads (the pipeline's advice comes every 5 s)


def first_done(layout: str, seed: int, radius_m: float) -> dict:
    """Per camera (not the gauge) the first step it is done, its error (m) and d2 there."""
    sc, truth = synth.generate(layout, seed)
    live = LiveSlat(sc.cameras, sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std,
                    max_radius_m=radius_m)
    names = sc.camera_names
    bounds = np.searchsorted(sc.t, np.arange(sc.steps + 1))
    done: dict[str, dict] = {}
    for k in range(sc.steps):
        rows = range(bounds[k], bounds[k + 1])
        live.step({names[sc.cam[r]]: sc.uv[r] for r in rows})
        if k % EVERY and k != sc.steps - 1:
            continue
        gauge = names[live.filter.gauge] if live.filter.gauge >= 0 else None
        new = [s.name for s in live.status() if s.done and s.name not in done
               and s.name != gauge]
        if not new:
            continue
        tg, poses = truth_in_gauge(truth, gauge), live.poses()
        for n in new:
            m, P = poses[n]
            e = m[:2] - np.asarray(tg[n][:2])
            done[n] = {"step": k, "err_m": float(np.linalg.norm(e)),
                       "d2": float(e @ np.linalg.solve(P[:2, :2], e))}
    errs = [v["err_m"] for v in done.values()]
    return {"case": f"{layout}/{seed}", "radius_m": radius_m, "cameras": len(names) - 1,
            "steps": sc.steps, "done": len(done),
            "outside95": sum(v["d2"] > CHI2_95 for v in done.values()),
            "over_radius": sum(e > radius_m for e in errs),
            "max_err_m": max(errs, default=0.0),
            "median_step": float(np.median([v["step"] for v in done.values()])) if done
            else None,
            "per_camera": done}


def markdown(rows: list[dict]) -> str:
    out = ["| scenario | radius (m) | cameras done / seen-able | truth outside 95 % when done "
           "| error > radius when done | largest error when done (m) | median step done "
           "(walk length) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        med = "-" if r["median_step"] is None else f"{r['median_step']:.0f}"
        out.append(f"| {r['case']} | {r['radius_m']:g} | {r['done']} / {r['cameras']} "
                   f"| {r['outside95']} | {r['over_radius']} | {r['max_err_m']:.3f} "
                   f"| {med} ({r['steps']}) |")
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/bench_stop")
    ap.add_argument("--cases", nargs="+", default=["corridor/2", "grid/1", "mixed/0",
                                                   "tower/1", "random/3"],
                    help="LAYOUT/SEED scenarios")
    ap.add_argument("--radius", type=float, nargs="+", default=[0.1],
                    help="done radii in m (default 0.1, the rule's default)")
    args = ap.parse_args()
    cases = []
    for case in args.cases:
        lay, _, seed = case.partition("/")
        if lay not in synth.LAYOUTS or not seed.isdigit():
            ap.error(f"--cases: expected LAYOUT/SEED with LAYOUT one of "
                     f"{', '.join(synth.LAYOUTS)}, got {case!r}")
        cases.append((lay, int(seed)))
    if not all(r > 0 for r in args.radius):
        ap.error(f"--radius: expected positive radii in m, got {args.radius}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for lay, seed in cases:
        for radius in args.radius:
            rows.append(first_done(lay, seed, radius))
            r = rows[-1]
            print(f"{r['case']} radius {radius:g}: done {r['done']}/{r['cameras']}, outside "
                  f"{r['outside95']}, over radius {r['over_radius']}", flush=True)
    (out / "stopping.json").write_text(json.dumps(rows, indent=1))
    (out / "stopping.md").write_text(markdown(rows))
    print(markdown(rows))


if __name__ == "__main__":
    main()
