"""Frames per second of the simulated world's renderer (mocks.world).

Renders the embedded default scene (room, boxes, LCD, marker; 6 cameras) at 640x480 and
1280x720 with 1 and 2 samples per pixel axis, and the flat-plane renderer used by the
intrinsics benchmarks. The first frame of a camera also computes its rays (exact inverse of the
lens model), which is cached; it is reported separately.

Run: .venv/bin/python bench/render.py [--frames N]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import numpy as np

from mocks.world.render import render_plane_view
from mocks.world.scene import load_scene
from mocks.world.simulator import World
from mocks.world.textures import chessboard_image


def scene_at(width: int, height: int):
    scene = load_scene("default")
    cams = {}
    for name, c in scene.cameras.items():
        s = width / c.image_size[0]
        K = c.K.copy()
        K[0, 0] *= s
        K[1, 1] *= s
        K[0, 2] = (K[0, 2] + 0.5) * s - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * s - 0.5
        cams[name] = dataclasses.replace(c, K=K, image_size=(width, height))
    scene.cameras = cams
    return scene


def bench_scene(width: int, height: int, ss: int, frames: int) -> dict:
    world = World(scene_at(width, height))
    cams = world.cameras
    t0 = time.perf_counter()
    for c in cams:
        world.render(c, supersample=ss)
    first = (time.perf_counter() - t0) / len(cams)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(frames):
        world.render(cams[k % len(cams)], supersample=ss)
        world.advance()
    dt = (time.perf_counter() - t0) / frames
    cpu = (time.process_time() - c0) / frames
    return {"size": f"{width}x{height}", "supersample": ss, "first_frame_s": first,
            "frame_s": dt, "cpu_s": cpu, "fps": 1.0 / dt}


def bench_plane(width: int, height: int, ss: int, frames: int) -> dict:
    K = np.array([[0.9 * width, 0, width / 2 - 0.5], [0, 0.9 * width, height / 2 - 0.5],
                  [0, 0, 1]])
    dist = np.array([-0.2, 0.05, 0.001, -0.001, 0.0])
    tex = chessboard_image(9, 6, 40)
    R = np.eye(3)
    t = np.array([-0.2, -0.14, 0.7])
    t0 = time.perf_counter()
    render_plane_view(tex, 0.001, R, t, K, dist, (width, height), supersample=ss)
    first = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(frames):
        render_plane_view(tex, 0.001, R, t + np.array([0.001 * k, 0, 0]), K, dist, (width, height),
                          supersample=ss, noise_std=1.0, blur_px=0.7, seed=k)
    dt = (time.perf_counter() - t0) / frames
    cpu = (time.process_time() - c0) / frames
    return {"size": f"{width}x{height}", "supersample": ss, "first_frame_s": first,
            "frame_s": dt, "cpu_s": cpu, "fps": 1.0 / dt}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    args = ap.parse_args()
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} at start")
    print("| what | size | samples/px | first frame (s) | frame (s) | CPU per frame (s) | fps |")
    print("|---|---|---|---|---|---|---|")
    rows = [("default scene", bench_scene(w, h, ss, args.frames))
            for (w, h) in ((640, 480), (1280, 720)) for ss in (1, 2)]
    rows += [("plane view (chessboard)", bench_plane(w, h, 3, max(3, args.frames // 3)))
             for (w, h) in ((640, 480), (1280, 720))]
    print(f"# load average {os.getloadavg()[0]:.1f} at the end; fps = 1 / frame (wall clock), "
          "CPU per frame = process CPU time (all threads)")
    for what, r in rows:
        print(f"| {what} | {r['size']} | {r['supersample']}x{r['supersample']} | "
              f"{r['first_frame_s']:.2f} | {r['frame_s']:.3f} | {r['cpu_s']:.3f} | "
              f"{r['fps']:.1f} |")


if __name__ == "__main__":
    main()
