"""Shared fixtures for the camera and recording tests: a fake cv2.VideoCapture, synthetic
frames and small recordings (the CLI runner is conftest.run_rig)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np

from drivers.camera import Frame
from drivers.recording import RecordingWriter

ROOT = Path(__file__).resolve().parents[1]
CHESSBOARD = Path("/work/shared/data/opencv-stereo-chessboard")


class FakeDevice:
    """The state of one fake V4L2 device, shared by every FakeCapture opened on its path.

    ``clamp`` maps a CAP_PROP to a function turning the asked value into what the device
    keeps (a device that cannot do 60 fps keeps 30). ``plugged`` False makes reads fail and
    reopening fail, as an unplugged USB camera does. ``jpeg`` makes frames MJPG buffers.
    """

    def __init__(self, *, width: int = 64, height: int = 48, fps: float = 100.0,
                 clamp: dict | None = None, jpeg: bool = False,
                 driver_stamps: bool = True) -> None:
        self.props: dict[int, float] = {
            cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter_fourcc(*"YUYV")),
            cv2.CAP_PROP_FRAME_WIDTH: width, cv2.CAP_PROP_FRAME_HEIGHT: height,
            cv2.CAP_PROP_FPS: fps, cv2.CAP_PROP_AUTO_EXPOSURE: 3, cv2.CAP_PROP_EXPOSURE: 156,
            cv2.CAP_PROP_GAIN: 0, cv2.CAP_PROP_AUTOFOCUS: 1, cv2.CAP_PROP_FOCUS: 0,
            cv2.CAP_PROP_AUTO_WB: 1, cv2.CAP_PROP_WB_TEMPERATURE: 4600,
            cv2.CAP_PROP_CONVERT_RGB: 1,
        }
        self.clamp = clamp or {}
        self.jpeg = jpeg
        self.driver_stamps = driver_stamps
        self.plugged = True
        self.set_log: list[tuple[int, float]] = []
        self.opens = 0
        self.frame_no = 0
        self.skip_next = 0          # driver-level drops: the next stamp jumps ahead
        self.raise_on_grab = False  # the backend throws (cv2.error) instead of returning False
        self.lock = threading.Lock()

    def image(self, n: int) -> np.ndarray:
        h = int(self.props[cv2.CAP_PROP_FRAME_HEIGHT])
        w = int(self.props[cv2.CAP_PROP_FRAME_WIDTH])
        img = np.full((h, w, 3), n % 256, np.uint8)
        img[0, 0] = (n // 256) % 256
        return img

    def factory(self, path: str) -> FakeCapture:
        self.opens += 1
        return FakeCapture(self, path)


class FakeCapture:
    """The cv2.VideoCapture surface the V4L2 driver uses: set/get/grab/retrieve/release."""

    def __init__(self, device: FakeDevice, path: str) -> None:
        self.dev = device
        self.path = path
        self.opened = device.plugged
        self._grabbed: int | None = None
        self._t0 = time.monotonic_ns()

    def isOpened(self) -> bool:
        return self.opened

    def set(self, prop: int, value: float) -> bool:
        self.dev.set_log.append((prop, value))
        f = self.dev.clamp.get(prop)
        self.dev.props[prop] = f(value) if f else value
        return True

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            if not self.dev.driver_stamps or self._grabbed is None:
                return 0.0
            return self._stamp_ms
        return float(self.dev.props.get(prop, 0.0))

    def grab(self) -> bool:
        time.sleep(1.0 / self.dev.props[cv2.CAP_PROP_FPS])
        if self.dev.raise_on_grab:
            raise cv2.error("simulated backend failure")
        if not (self.opened and self.dev.plugged):
            return False
        with self.dev.lock:
            self.dev.frame_no += 1 + self.dev.skip_next
            self.dev.skip_next = 0
            self._grabbed = self.dev.frame_no
        period_ms = 1000.0 / self.dev.props[cv2.CAP_PROP_FPS]
        self._stamp_ms = self._t0 / 1e6 + self._grabbed * period_ms
        return True

    def retrieve(self) -> tuple[bool, np.ndarray | None]:
        if self._grabbed is None:
            return False, None
        img = self.dev.image(self._grabbed)
        if self.dev.jpeg and self.dev.props[cv2.CAP_PROP_CONVERT_RGB] == 0:
            _ok, buf = cv2.imencode(".jpg", img)
            return True, buf.reshape(1, -1)
        return True, img

    def release(self) -> None:
        self.opened = False


def synthetic_frames(n: int, *, camera: str = "cam0", shape=(48, 64, 3), seed: int = 0,
                     t0_ns: int = 1_000_000_000, period_ns: int = 33_333_333) -> list[Frame]:
    """``n`` random frames with increasing indices and timestamps (fixed seed)."""
    rng = np.random.default_rng(seed)
    return [Frame(rng.integers(0, 256, shape, dtype=np.uint8), t0_ns + i * period_ns, i, camera)
            for i in range(n)]


def make_recording(path: Path, cameras=("cam0", "cam1"), n: int = 5, *, heads: bool = False,
                   image_format: str = "png") -> dict[str, list[Frame]]:
    """A small recording of synthetic frames (PNG by default, so lossless)."""
    out = {}
    with RecordingWriter(path, image_format=image_format, meta={"source": "test"}) as w:
        for k, cam in enumerate(cameras):
            shape = (48, 64, 3) if k % 2 == 0 else (40, 56)
            out[cam] = synthetic_frames(n, camera=cam, shape=shape, seed=k)
            for f in out[cam]:
                w.write(f)
        if heads:
            for i in range(n):
                w.write_head(1_000_000_000 + i * 10_000_000, "head0", 1.5 * i, -0.25 * i)
    return out
