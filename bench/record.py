"""Recording throughput: 4 cameras at 1280x720 through the real writer (PNG, JPEG, MJPG).

Each camera is a synthetic live source: frames "arrive" at 30 fps by the wall clock and only
the newest is kept (like the V4L2 grab thread), so a recorder that falls behind shows
dropped frames. One recording thread per camera grabs and writes (as ``rig record`` does).
Frames are a real chessboard photo scaled to 1280x720 with sensor-like noise (sigma 2), one
of 8 variants per frame, so PNG/JPEG do realistic work. Modes:

- ``png``:  decoded frames encoded as PNG (lossless) by the writer's pool;
- ``jpeg``: decoded frames encoded as JPEG quality 95;
- ``mjpg``: the camera hands over JPEG bytes (MJPG as it comes), stored unchanged;
- ``mjpg`` into sink ``none``: grabbing only, no writer: the drops the machine's load alone
  causes (the reference for the others).

Also measured: the encoder alone (frames per second per core) for scale.

Run: .venv/bin/python bench/record.py [--seconds 10] [--cameras 4] [--fps 30]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.camera import Camera
from drivers.mcap_io import McapRecordingWriter
from drivers.recording import Recording, RecordingWriter, encode_image

SRC = Path("/work/shared/data/opencv-stereo-chessboard/left01.jpg")
W, H = 1280, 720


def make_images(n: int = 8, seed: int = 0) -> list[np.ndarray]:
    base = cv2.imread(str(SRC), cv2.IMREAD_COLOR)
    if base is None:
        base = np.zeros((480, 640, 3), np.uint8)
        cv2.putText(base, "rig", (50, 300), cv2.FONT_HERSHEY_SIMPLEX, 8, (255, 255, 255), 20)
    base = cv2.resize(base, (W, H), interpolation=cv2.INTER_LINEAR).astype(np.int16)
    rng = np.random.default_rng(seed)
    return [np.clip(base + rng.normal(0, 2, base.shape), 0, 255).astype(np.uint8)
            for _ in range(n)]


class SyntheticLiveCamera(Camera):
    """Frames due every 1/fps s by the wall clock; a late consumer skips to the newest."""

    def __init__(self, name: str, images: list[np.ndarray], fps: float, jpegs=None) -> None:
        super().__init__(name, f"bench://{name}")
        self.images, self.jpegs, self.fps = images, jpegs, fps
        self.t0 = time.monotonic_ns()
        self.last = -1

    def _grab(self, timeout_s: float):
        period = 1e9 / self.fps
        while True:
            k = int((time.monotonic_ns() - self.t0) // period)
            if k > self.last:
                break
            time.sleep(max(0.0, (self.t0 + (self.last + 1) * period - time.monotonic_ns()))
                       / 1e9)
        self.last = k
        self._next_index = k
        stamp = int(self.t0 + k * period)
        if self.jpegs is not None:
            return None, stamp, self.jpegs[k % len(self.jpegs)]
        return self.images[k % len(self.images)], stamp, None


def run_live(mode: str, out: Path, images, jpegs, cameras: int, fps: float, seconds: float,
             workers: int, sink: str = "folder") -> dict:
    cams = [SyntheticLiveCamera(f"cam{i}", images, fps, jpegs if mode == "mjpg" else None)
            for i in range(cameras)]
    fmt = "jpeg" if mode == "jpeg" else "png"
    if sink == "none":     # control: grab only, to see the drops the machine's load causes
        writer = _NullWriter()
    else:
        cls = McapRecordingWriter if sink == "mcap" else RecordingWriter
        writer = cls(out, image_format=fmt, workers=workers, max_pending=4 * cameras)
    stop = threading.Event()
    counts = dict.fromkeys(range(cameras), 0)

    def loop(i: int) -> None:
        cam = cams[i]
        while not stop.is_set():
            writer.write(cam.grab())
            counts[i] += 1

    cpu0 = os.times()
    t0 = time.monotonic()
    threads = [threading.Thread(target=loop, args=(i,), daemon=True) for i in range(cameras)]
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join()
    writer.close()
    wall = time.monotonic() - t0
    cpu1 = os.times()
    frames = sum(counts.values())
    dropped = sum(c.frames_dropped for c in cams)
    if sink == "folder":
        rec = Recording(out)
        assert sum(len(rec.frames(c)) for c in rec.cameras) == frames
    size = 0
    if Path(out).is_dir():
        size = sum(f.stat().st_size for f in Path(out).rglob("*") if f.is_file())
    elif Path(out).is_file():
        size = Path(out).stat().st_size
    return {"mode": mode, "sink": sink, "cameras": cameras, "asked_fps": fps,
            "seconds": round(wall, 2), "frames": frames,
            "fps_per_camera": round(frames / wall / cameras, 1),
            "dropped": dropped, "drop_pct": round(100 * dropped / max(1, frames + dropped), 1),
            "cpu_s_per_s": round(((cpu1.user - cpu0.user) + (cpu1.system - cpu0.system))
                                 / wall, 2),
            "mb_per_s": round(size / wall / 1e6, 1)}


class _NullWriter:
    def write(self, frame) -> None:
        pass

    def close(self) -> None:
        pass


def encoder_alone(images, fmt: str, seconds: float = 3.0) -> float:
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        encode_image(images[n % len(images)], fmt)
        n += 1
    return n / (time.monotonic() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None, help="scratch folder (default: a temp dir)")
    a = ap.parse_args()
    images = make_images()
    jpegs = [encode_image(im, "jpeg", jpeg_quality=90) for im in images]
    print(f"machine: {os.cpu_count()} cores, OpenCV {cv2.__version__}, "
          f"{cv2.getNumThreads()} OpenCV threads", flush=True)
    scale = {"png_encode_per_s_one_thread": round(encoder_alone(images, "png"), 1),
             "jpeg_encode_per_s_one_thread": round(encoder_alone(images, "jpeg"), 1)}
    print(json.dumps(scale), flush=True)
    scratch = Path(a.out or tempfile.mkdtemp(prefix="bench-record-"))
    results = []
    try:
        for mode, sink in (("mjpg", "none"), ("png", "folder"), ("jpeg", "folder"),
                           ("mjpg", "folder"), ("mjpg", "mcap")):
            out = scratch / f"{mode}-{sink}" if sink == "folder" else \
                scratch / f"{mode}.mcap"
            r = run_live(mode, out, images, jpegs, a.cameras, a.fps, a.seconds, a.workers,
                         sink)
            results.append(r)
            print(json.dumps(r), flush=True)
            if out.is_dir():
                shutil.rmtree(out, ignore_errors=True)
            elif out.exists():
                out.unlink()
    finally:
        if a.out is None:
            shutil.rmtree(scratch, ignore_errors=True)
    print(f"\n| mode | sink | fps/camera (asked {a.fps:g}) | dropped | CPU s/s | MB/s |")
    print("|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['mode']} | {r['sink']} | {r['fps_per_camera']} | {r['dropped']} "
              f"({r['drop_pct']} %) | {r['cpu_s_per_s']} | {r['mb_per_s']} |")


if __name__ == "__main__":
    main()
