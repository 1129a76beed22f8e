"""Intrinsics benchmark: the LCD pattern vs. OpenCV's chessboard pipeline vs. plain SIFT.

    .venv/bin/python bench/intrinsics.py [--views 40] [--out docs/benchmarks/intrinsics.json]

1. The pattern (1920x1080 at 0.2 mm pitch) rendered by ``mocks.world.render`` in 40 views
   before a 640x480 camera with the paper's Table 1 distortion (k1 = -0.433, k2 = 0.101):
   ours (coarse SIFT -> homography -> guided affine-LK points -> robust calibration) and the
   plain baseline (full-resolution SIFT against the whole pattern, RANSAC homography,
   calibrateCamera, no refinement). Focal error, principal point error, model error
   (:mod:`calibrate.model_error`), detection time per view (this thread's CPU time with
   OpenCV on one thread, and wall time).
2. A chessboard rendered in the same way: OpenCV's plain pipeline (findChessboardCorners,
   cornerSubPix 11x11, calibrateCamera) vs. ours (``calibrate.boards`` + ``calibrate_views``).
3. The real images ``/work/shared/data/opencv-stereo-chessboard/left*.jpg`` (9x6 inner corners).
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from intrinsics_helpers import (  # noqa: E402
    DIST_TRUE,
    IMAGE_SIZE,
    K_TRUE,
    plane_poses,
    project,
    render,
)

from calibrate.boards import detect_chessboard  # noqa: E402
from calibrate.intrinsics import View, calibrate_views  # noqa: E402
from calibrate.model_error import model_error  # noqa: E402
from calibrate.pattern import generate_pattern  # noqa: E402
from calibrate.pattern_features import PatternDetector  # noqa: E402
from calibrate.targets import ChessboardTarget  # noqa: E402

DATA = Path("/work/shared/data/opencv-stereo-chessboard")
PITCH_M = 0.2e-3


def scores(K: np.ndarray, dist: np.ndarray) -> dict:
    me = model_error(K_TRUE, DIST_TRUE, K, dist, IMAGE_SIZE)
    return {"focal_err_pct": float(100 * max(abs(K[0, 0] / K_TRUE[0, 0] - 1),
                                             abs(K[1, 1] / K_TRUE[1, 1] - 1))),
            "pp_err_px": float(np.hypot(K[0, 2] - K_TRUE[0, 2], K[1, 2] - K_TRUE[1, 2])),
            "model_err_mean_px": me.mean_px, "model_err_max_px": me.max_px,
            "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
            "cy": float(K[1, 2]), "dist": [float(x) for x in np.ravel(dist)[:5]]}


def opencv_calibrate(views: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, np.ndarray,
                                                                         np.ndarray]:
    obj = [o.astype(np.float32).reshape(-1, 1, 3) for o, _ in views]
    img = [i.astype(np.float32).reshape(-1, 1, 2) for _, i in views]
    rms, K, d, _, _ = cv2.calibrateCamera(obj, img, IMAGE_SIZE, None, None,
                                          flags=cv2.CALIB_FIX_K3)
    return float(rms), K, d.ravel()


class PlainSift:
    """The paper's route without refinement: SIFT on the frame vs. the whole pattern."""

    def __init__(self, pattern) -> None:
        self.sift = cv2.SIFT_create()
        kps, desc = self.sift.detectAndCompute(pattern.image, None)
        self.xy = np.array([k.pt for k in kps])
        self.matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
        self.matcher.add([desc])
        self.matcher.train()
        self.pattern = pattern

    def detect(self, img: np.ndarray):
        kps, desc = self.sift.detectAndCompute(img, None)
        if desc is None or len(kps) < 8:
            return None
        pairs = self.matcher.knnMatch(desc, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        if len(good) < 12:
            return None
        ip = np.array([kps[m.queryIdx].pt for m in good])
        pp = self.xy[[m.trainIdx for m in good]]
        H, mask = cv2.findHomography(pp, ip, cv2.USAC_MAGSAC, 8.0)
        if H is None:
            return None
        m = mask.ravel().astype(bool)
        return self.pattern.object_points(pp[m]), ip[m]


def bench_pattern(n_views: int, seed: int) -> dict:
    pattern = generate_pattern(1920, 1080, PITCH_M * 1e3, seed=seed)
    size_m = (1920 * PITCH_M, 1080 * PITCH_M)
    poses = plane_poses(n_views, size_m, K_TRUE, IMAGE_SIZE, seed=seed)
    t0 = time.perf_counter()
    frames = [render(pattern.image, PITCH_M, R, t, noise_std=1.0, seed=i)
              for i, (R, t) in enumerate(poses)]
    render_s = time.perf_counter() - t0
    det = PatternDetector(pattern)
    ours, cpu_ms, wall_ms, pt_err = [], [], [], []
    for i, (img, (R, t)) in enumerate(zip(frames, poses)):
        w0 = time.perf_counter()
        d = det.detect(img)
        wall_ms.append(1e3 * (time.perf_counter() - w0))
        cpu_ms.append(1e3 * d.timings_s.get("total_s", d.timings_s.get("sift_s", 0.0)))
        if d.found:
            ours.append(View(d.object_xyz, d.image_xy, f"view{i:02d}"))
            pt_err.append(np.linalg.norm(d.image_xy - project(d.object_xyz, R, t), axis=1))
    res = calibrate_views(ours, IMAGE_SIZE)
    e = np.concatenate(pt_err)
    out = {"views_rendered": n_views, "render_s": render_s,
           "ours": {**scores(res.K, res.dist), "rms_px": res.rms_px, "k3": res.k3,
                    "views_used": res.views_used, "points": res.points_used,
                    "dropped_views": res.dropped_views, "dropped_points": res.dropped_points,
                    "point_err_rms_px": float(np.sqrt((e**2).mean())),
                    "point_err_p99_px": float(np.percentile(e, 99)),
                    "detect_cpu_ms_median": float(np.median(cpu_ms)),
                    "detect_cpu_ms_p90": float(np.percentile(cpu_ms, 90)),
                    "detect_cpu_ms_max": float(np.max(cpu_ms)),
                    "detect_wall_ms_median": float(np.median(wall_ms)),
                    "std": res.std}}
    plain = PlainSift(pattern)
    pv, p_cpu = [], []
    for img in frames:
        c0 = time.thread_time()
        r = plain.detect(img)
        p_cpu.append(1e3 * (time.thread_time() - c0))
        if r is not None and len(r[0]) >= 8:
            pv.append(r)
    rms, K, dist = opencv_calibrate(pv)
    out["plain_sift"] = {**scores(K, dist), "rms_px": rms, "views_used": len(pv),
                         "detect_cpu_ms_median": float(np.median(p_cpu))}
    return out


def chessboard_texture(cols_sq: int, rows_sq: int, sq_px: int, margin_px: int) -> np.ndarray:
    h, w = rows_sq * sq_px + 2 * margin_px, cols_sq * sq_px + 2 * margin_px
    tex = np.full((h, w), 255, np.uint8)
    for r in range(rows_sq):
        for c in range(cols_sq):
            if (r + c) % 2 == 0:
                y0, x0 = margin_px + r * sq_px, margin_px + c * sq_px
                tex[y0:y0 + sq_px, x0:x0 + sq_px] = 0
    return tex


def bench_chessboard(n_views: int, seed: int, square_m: float, depth_m: tuple[float, float]
                     ) -> dict:
    target = ChessboardTarget(9, 6, square_m)
    pitch = square_m / 50  # 50 texture pixels per square
    tex = chessboard_texture(10, 7, 50, 40)
    size_m = (tex.shape[1] * pitch, tex.shape[0] * pitch)
    poses = plane_poses(n_views, size_m, K_TRUE, IMAGE_SIZE, seed=seed + 1,
                        depth_m=depth_m, max_tilt_deg=45.0)
    frames = [render(tex, pitch, R, t, noise_std=1.0, seed=100 + i, background=128)
              for i, (R, t) in enumerate(poses)]
    plain, ours = [], []
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    for i, img in enumerate(frames):
        found, c = cv2.findChessboardCorners(img, (9, 6))
        if found:
            c = cv2.cornerSubPix(img, c, (11, 11), (-1, -1), crit)
            plain.append((np.column_stack([np.mgrid[0:9, 0:6].T.reshape(-1, 2) * square_m,
                                           np.zeros(54)]), c.reshape(-1, 2)))
        r = detect_chessboard(img, target)
        if r is not None:
            ours.append(View(r[0], r[1], f"view{i:02d}"))
    rms, K, dist = opencv_calibrate(plain)
    res = calibrate_views(ours, IMAGE_SIZE)
    sq_px = K_TRUE[0, 0] * square_m / np.array(depth_m)
    return {"views_rendered": n_views, "square_m": square_m, "depth_m": list(depth_m),
            "square_px_range": [float(sq_px[1]), float(sq_px[0])],
            "opencv_plain": {**scores(K, dist), "rms_px": rms, "views_used": len(plain)},
            "ours": {**scores(res.K, res.dist), "rms_px": res.rms_px,
                     "views_used": res.views_used, "k3": res.k3}}


def bench_real() -> dict:
    target = ChessboardTarget(9, 6, 1.0)
    views = []
    for f in sorted(glob.glob(str(DATA / "left*.jpg"))):
        r = detect_chessboard(cv2.imread(f), target)
        if r is not None:
            views.append(View(r[0], r[1], Path(f).name))
    res = calibrate_views(views, IMAGE_SIZE, k3=False)
    return {"views": len(views), "rms_px": res.rms_px, "fx": float(res.K[0, 0]),
            "fy": float(res.K[1, 1]), "cx": float(res.K[0, 2]), "cy": float(res.K[1, 2]),
            "fx_err_pct_vs_536.5": float(100 * abs(res.K[0, 0] / 536.5 - 1)),
            "dropped_views": res.dropped_views}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/intrinsics.json"))
    args = ap.parse_args()
    cv2.setNumThreads(1)  # per-view CPU cost, not what the neighbours leave us
    out = {"real_chessboard": bench_real()}
    print(json.dumps(out["real_chessboard"], indent=1), flush=True)
    out["pattern"] = bench_pattern(args.views, args.seed)
    print(json.dumps(out["pattern"], indent=1), flush=True)
    # Small squares (25 mm at 0.35-0.6 m: 22-37 px) and large ones (40 mm at 0.45-0.7 m).
    out["chessboard_render"] = bench_chessboard(args.views, args.seed, 0.025, (0.35, 0.6))
    print(json.dumps(out["chessboard_render"], indent=1), flush=True)
    out["chessboard_render_large"] = bench_chessboard(args.views, args.seed, 0.04, (0.45, 0.7))
    print(json.dumps(out["chessboard_render_large"], indent=1), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
