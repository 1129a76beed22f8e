"""Extrinsics benchmarks (issue 7): rendered arc, 50-camera ring, real stereo chessboard.

    .venv/bin/python bench/extrinsics.py [--only arc|ring|stereo] [--cache DIR]

Renders (mocks.world's ray caster) are cached in ``--cache`` (default /tmp/rig-bench-extrinsics)
since rendering is not what is measured; the timings are of the calibration pipeline only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import extrinsics_helpers as H  # noqa: E402

from calibrate.intrinsics_file import Intrinsics  # noqa: E402
from calibrate.multiview import gauge_errors  # noqa: E402
from calibrate.scene_route import scene_extrinsics  # noqa: E402

K = np.array([[520.0, 0, 320], [0, 520.0, 240], [0, 0, 1]])
DIST = np.array([-0.05, 0.01, 0.0, 0.0])
SIZE = (640, 480)


def _frames(tag: str, R, t, frames: int, cache: Path) -> list[list[np.ndarray]]:
    d = cache / tag
    out = []
    missing = not (d / "done").exists()
    if missing:
        d.mkdir(parents=True, exist_ok=True)
        print(f"rendering {tag} ({len(R)} cameras x {frames} frames) ...", flush=True)
        for c in range(len(R)):
            fr = H.render_rig(R[c:c + 1], t[c:c + 1], K, DIST, SIZE, frames=frames,
                              seed=0)[0]
            for f, img in enumerate(fr):
                cv2.imwrite(str(d / f"cam{c:02d}_{f}.png"), img)
        (d / "done").write_text("ok")
    for c in range(len(R)):
        out.append([cv2.imread(str(d / f"cam{c:02d}_{f}.png"), cv2.IMREAD_GRAYSCALE)
                    for f in range(frames)])
    return out


def run_scene(tag: str, n_cams: int, step_deg: float, ring: bool, frames: int,
              cache: Path) -> dict:
    R, t = H.rig_poses(n_cams, step_deg, ring=ring)
    imgs = _frames(tag, R, t, frames, cache)
    names = [f"cam{c:02d}" for c in range(n_cams)]
    intr = {n: Intrinsics(n, SIZE, K, DIST) for n in names}
    t0, c0 = time.perf_counter(), time.process_time()
    sol, stats = scene_extrinsics(dict(zip(names, imgs)), intr)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    load = os.getloadavg()[0]
    posed = [n for n in names if n in sol.poses]
    idx = [names.index(n) for n in posed]
    e = gauge_errors(np.array([sol.poses[n][0] for n in posed]),
                     np.array([sol.poses[n][1] for n in posed]), R[idx], t[idx])
    res = {"scene": tag, "cameras": n_cams, "posed": len(posed), "seconds": round(dt, 1),
           "cpu_seconds": round(cpu, 1), "load_avg_1min": round(load, 1),
           "rot_median_deg": float(np.median(e["rot_deg"])),
           "rot_max_deg": float(np.max(e["rot_deg"])),
           "centre_max_pct_of_rig": float(100 * np.max(e["centre_rel"])),
           "centre_median_pct_of_rig": float(100 * np.median(e["centre_rel"])),
           "rms_px": sol.rms_px, "unlinked": sol.unlinked,
           "rejected_triplets": len(sol.rejected), "stage_seconds": stats["seconds"],
           "log": sol.log,
           "tracks": stats["tracks"], "observations": stats["observations"],
           "lk": stats.get("lk")}
    return res


def run_stereo() -> dict:
    from calibrate.board_extrinsics import stereo_chessboard_baseline

    t0 = time.perf_counter()
    T, info = stereo_chessboard_baseline(ROOT.parent / "shared" / "data"
                                         / "opencv-stereo-chessboard")
    return {"scene": "opencv-stereo-chessboard", "T_squares": np.round(T, 4).tolist(),
            "baseline_squares": float(np.linalg.norm(T)),
            "error_pct_vs_3.344": float(100 * (np.linalg.norm(T) / 3.344 - 1)),
            "rms_px": info["rms_px"], "seconds": round(time.perf_counter() - t0, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=["arc", "ring", "stereo"])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/rig-bench-extrinsics"))
    args = ap.parse_args()
    results = []
    if args.only in (None, "stereo"):
        results.append(run_stereo())
        print(json.dumps(results[-1]), flush=True)
    if args.only in (None, "arc"):
        results.append(run_scene("arc11", 11, 12.0, False, 3, args.cache))
        print(json.dumps(results[-1]), flush=True)
    if args.only in (None, "ring"):
        results.append(run_scene("ring50", 50, 0.0, True, 2, args.cache))
        print(json.dumps(results[-1]), flush=True)


if __name__ == "__main__":
    main()
