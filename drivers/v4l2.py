"""V4L2 cameras through OpenCV: ``v4l2:///dev/v4l/by-id/...?fourcc=MJPG&width=1280&...``.

URL parameters (all optional): ``fourcc`` (``MJPG``, ``YUYV``, ...), ``width``, ``height``,
``fps``, ``exposure_us`` (switches auto exposure off), ``gain``, ``focus`` (switches autofocus
off), ``wb_k`` (white-balance temperature in kelvin; switches auto white balance off),
``raw`` (``1`` default for MJPG: hand over the JPEG bytes as they came), ``name``.

Order matters to V4L2 drivers: the pixel format is set before the size (a size is only valid
for a format), the size before the frame rate (rates are listed per size), and each manual
control after switching its "auto" off. Every setting is read back; a value the device
changed is reported as a warning naming the setting, and :meth:`V4L2Camera.settings`
returns what the device actually runs at.

A grab thread reads frames as fast as the device delivers them and keeps only the newest, so
a slow consumer gets fresh frames and the skipped ones show as gaps in ``Frame.index``
(dropped frames). Gaps in the driver's timestamps longer than 1.5 frame periods count as
dropped too. Timestamps: the driver's buffer timestamp (``CAP_PROP_POS_MSEC``, CLOCK_MONOTONIC
on Linux), host ``time.monotonic_ns()`` where the driver gives none. When the device vanishes
(unplugged), the thread closes it and reopens the same path until it comes back (stable
``/dev/v4l/by-id`` names make that the same camera), then applies the settings again.

The cv2 boundary is one callable, ``capture_factory(path) -> cv2.VideoCapture``-like, so tests
drive every code path with a fake capture object.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from drivers.camera import Camera
from drivers.errors import DeviceNotFound, DeviceTimeout, UsageError
from drivers.registry import DeviceUrl

__all__ = ["V4L2Camera", "V4L2Settings", "fourcc_str", "open_url"]

log = logging.getLogger(__name__)

#: V4L2_CID_EXPOSURE_ABSOLUTE, which OpenCV's CAP_PROP_EXPOSURE maps to, counts 100 µs units.
EXPOSURE_UNIT_US = 100.0
#: V4L2_CID_EXPOSURE_AUTO values (V4L2_EXPOSURE_MANUAL, V4L2_EXPOSURE_APERTURE_PRIORITY).
AUTO_EXPOSURE_MANUAL, AUTO_EXPOSURE_AUTO = 1, 3
#: consecutive failed reads after which the device is considered gone
FAILED_READS_TO_RECONNECT = 3


def _default_capture(path: str) -> Any:
    # An absent node (unplugged) is not worth OpenCV's warning on every reconnect attempt.
    if not os.path.exists(path):
        return None
    return cv2.VideoCapture(path, cv2.CAP_V4L2)


def fourcc_str(value: float) -> str:
    """The 4-character code of a CAP_PROP_FOURCC value (``"MJPG"``)."""
    v = int(value)
    return "".join(chr((v >> (8 * i)) & 0xFF) for i in range(4)).rstrip("\x00")


@dataclass(frozen=True)
class V4L2Settings:
    """What to ask the device for; ``None`` leaves the device's current value."""

    fourcc: str | None = None
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    exposure_us: float | None = None
    gain: float | None = None
    focus: float | None = None
    wb_k: float | None = None
    raw: bool | None = None   # None: raw JPEG bytes when the format is MJPG


def _flag(s: str) -> bool:
    if s.lower() in ("1", "true", "yes", "on"):
        return True
    if s.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(s)


_flag.__name__ = "flag (0/1)"


def open_url(url: DeviceUrl) -> V4L2Camera:
    """Open ``v4l2:///dev/...?fourcc=MJPG&width=..&height=..&fps=..&exposure_us=..``."""
    url.check_keys({"fourcc", "width", "height", "fps", "exposure_us", "gain", "focus", "wb_k",
                    "raw", "name"})
    if not url.path:
        raise UsageError("expected v4l2:///dev/v4l/by-id/NAME or v4l2:///dev/videoN",
                         where=url.raw)
    fourcc = url.get("fourcc")
    if fourcc is not None and len(fourcc) != 4:
        raise UsageError(f"fourcc must have 4 characters (e.g. MJPG, YUYV), got {fourcc!r}",
                         where=url.raw)
    settings = V4L2Settings(
        fourcc=fourcc, width=url.get("width", None, int), height=url.get("height", None, int),
        fps=url.get("fps", None, float), exposure_us=url.get("exposure_us", None, float),
        gain=url.get("gain", None, float), focus=url.get("focus", None, float),
        wb_k=url.get("wb_k", None, float), raw=url.get("raw", None, _flag))
    name = url.get("name") or url.fragment or url.path.rsplit("/", 1)[-1]
    return V4L2Camera(name, url.raw, url.path, settings)


class V4L2Camera(Camera):
    """One V4L2 device, configured, read by a background thread, reconnected when replugged.

    Parameters
    ----------
    name, url : see :class:`~drivers.camera.Camera`.
    path : the device node (``/dev/v4l/by-id/...`` keeps its name across replugging).
    settings : what to ask the device for.
    capture_factory : ``path -> VideoCapture``-like (tests pass a fake).
    reconnect_interval_s : pause between reopen attempts while the device is gone.
    """

    def __init__(self, name: str, url: str, path: str, settings: V4L2Settings | None = None, *,
                 capture_factory: Callable[[str], Any] | None = None,
                 reconnect_interval_s: float = 0.5) -> None:
        super().__init__(name, url)
        self.path = path
        self.asked = settings or V4L2Settings()
        self._factory = capture_factory or _default_capture
        self._reconnect_interval_s = reconnect_interval_s
        self.actual: dict[str, Any] = {}
        self.mismatches: dict[str, tuple[Any, Any]] = {}
        self.reconnects = 0
        self.connected = False
        self._cond = threading.Condition()
        self._newest: tuple[np.ndarray | None, int | None, bytes | None, int] | None = None
        self._seq = 0            # frames the grab thread has seen (incl. driver gaps)
        self._consumed = 0
        self._last_driver_ns: int | None = None
        self._stop = threading.Event()
        self._cap = self._connect()
        if self._cap is None:
            raise DeviceNotFound("cannot open the camera (unplugged, busy, or not a V4L2 "
                                 "capture device?)", device=url)
        self._thread = threading.Thread(target=self._run, name=f"v4l2-{name}", daemon=True)
        self._thread.start()

    # -- configuration ---------------------------------------------------------------------
    def _connect(self) -> Any:
        cap = self._factory(self.path)
        if cap is None or not cap.isOpened():
            if cap is not None:
                cap.release()
            return None
        self._configure(cap)
        self.connected = True
        return cap

    def _configure(self, cap: Any) -> None:
        a = self.asked
        steps: list[tuple[str, int, float, Any]] = []   # (setting, prop, value set, asked)
        if a.fourcc is not None:
            steps.append(("fourcc", cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*a.fourcc),
                          a.fourcc))
        if a.width is not None:
            steps.append(("width", cv2.CAP_PROP_FRAME_WIDTH, a.width, a.width))
        if a.height is not None:
            steps.append(("height", cv2.CAP_PROP_FRAME_HEIGHT, a.height, a.height))
        if a.fps is not None:
            steps.append(("fps", cv2.CAP_PROP_FPS, a.fps, a.fps))
        if a.exposure_us is not None:
            steps.append(("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, AUTO_EXPOSURE_MANUAL,
                          AUTO_EXPOSURE_MANUAL))
            steps.append(("exposure_us", cv2.CAP_PROP_EXPOSURE,
                          a.exposure_us / EXPOSURE_UNIT_US, a.exposure_us))
        if a.gain is not None:
            steps.append(("gain", cv2.CAP_PROP_GAIN, a.gain, a.gain))
        if a.focus is not None:
            steps.append(("autofocus", cv2.CAP_PROP_AUTOFOCUS, 0, 0))
            steps.append(("focus", cv2.CAP_PROP_FOCUS, a.focus, a.focus))
        if a.wb_k is not None:
            steps.append(("auto_wb", cv2.CAP_PROP_AUTO_WB, 0, 0))
            steps.append(("wb_k", cv2.CAP_PROP_WB_TEMPERATURE, a.wb_k, a.wb_k))
        for setting, prop, value, _asked in steps:
            if not cap.set(prop, float(value)):
                log.warning("%s: the device refused %s=%s", self.name, setting, _asked)
        # Compressed bytes only for a device that really runs MJPG (raw YUYV is no image file).
        is_mjpg = fourcc_str(cap.get(cv2.CAP_PROP_FOURCC)).upper() == "MJPG"
        raw = self._raw_for(a) and is_mjpg
        if a.raw and not is_mjpg:
            log.warning("%s: raw: only MJPG frames can be handed over as bytes; decoding "
                        "instead", self.name)
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0.0 if raw else 1.0)
        self.actual = self._read_back(cap)
        self.mismatches = {}
        for setting, _prop, _value, asked in steps:
            got = self.actual.get(setting)
            if not _same(setting, asked, got):
                self.mismatches[setting] = (asked, got)
                log.warning("%s: %s: asked %s, the device gave %s", self.name, setting, asked,
                            got)

    def _raw_for(self, a: V4L2Settings) -> bool:
        if a.raw is not None:
            return a.raw
        return (a.fourcc or "").upper() == "MJPG"

    def _read_back(self, cap: Any) -> dict[str, Any]:
        got = {
            "fourcc": fourcc_str(cap.get(cv2.CAP_PROP_FOURCC)),
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": float(cap.get(cv2.CAP_PROP_FPS)),
            "auto_exposure": int(cap.get(cv2.CAP_PROP_AUTO_EXPOSURE)),
            "exposure_us": float(cap.get(cv2.CAP_PROP_EXPOSURE)) * EXPOSURE_UNIT_US,
            "gain": float(cap.get(cv2.CAP_PROP_GAIN)),
            "autofocus": int(cap.get(cv2.CAP_PROP_AUTOFOCUS)),
            "focus": float(cap.get(cv2.CAP_PROP_FOCUS)),
            "auto_wb": int(cap.get(cv2.CAP_PROP_AUTO_WB)),
            "wb_k": float(cap.get(cv2.CAP_PROP_WB_TEMPERATURE)),
        }
        got["raw_jpeg"] = self._raw_for(self.asked) and got["fourcc"].upper() == "MJPG"
        return got

    # -- grab thread -------------------------------------------------------------------------
    def _run(self) -> None:
        failed = 0
        while not self._stop.is_set():
            cap = self._cap
            if cap is None:
                self._reconnect()
                failed = 0
                continue
            try:
                ok = cap.grab()
                host_ns = time.monotonic_ns()
                img = None
                if ok:
                    ok, img = cap.retrieve()
            except Exception as exc:   # cv2.error from the backend: count as a failed read
                log.debug("%s: read failed: %s", self.name, exc)
                ok, img, host_ns = False, None, time.monotonic_ns()
            if not ok or img is None:
                failed += 1
                if failed >= FAILED_READS_TO_RECONNECT:
                    self._disconnect("no frames from the device (unplugged?); reconnecting")
                continue
            failed = 0
            stamp_ns = self._driver_stamp(cap, host_ns)
            self._publish(img, stamp_ns, host_ns)

    def _driver_stamp(self, cap: Any, host_ns: int) -> int | None:
        msec = float(cap.get(cv2.CAP_PROP_POS_MSEC))
        if msec <= 0:
            return None
        ns = round(msec * 1e6)
        # A stamp far from host monotonic time is on another clock: not comparable with the
        # other cameras and the heads, so fall back to host time.
        if abs(ns - host_ns) > 5_000_000_000:
            return None
        return ns

    def _publish(self, img: np.ndarray, stamp_ns: int | None, host_ns: int) -> None:
        encoded = None
        image: np.ndarray | None = img
        if self.actual.get("raw_jpeg") and (img.ndim == 1 or img.shape[0] == 1):
            encoded = np.ascontiguousarray(img).reshape(-1).tobytes()
            image = None
        step = 1
        fps = self.actual.get("fps") or 0.0
        t = stamp_ns if stamp_ns is not None else None
        if t is not None and self._last_driver_ns is not None and fps > 0:
            periods = (t - self._last_driver_ns) * fps / 1e9
            if periods > 1.5:   # the driver skipped frames (bus bandwidth, exposure too long)
                step = round(periods)
        if t is not None:
            self._last_driver_ns = t
        with self._cond:
            self._seq += step
            self._newest = (image, stamp_ns, encoded, self._seq)
            self._cond.notify_all()

    def _disconnect(self, why: str) -> None:
        log.warning("%s: %s", self.name, why)
        cap, self._cap = self._cap, None
        self.connected = False
        self._last_driver_ns = None
        if cap is not None:
            cap.release()

    def _reconnect(self) -> None:
        while not self._stop.wait(self._reconnect_interval_s):
            try:
                cap = self._connect()
            except Exception as exc:   # a half-enumerated device: try again later
                log.debug("%s: reopen failed: %s", self.name, exc)
                continue
            if cap is not None:
                self._cap = cap
                self.reconnects += 1
                log.warning("%s: reconnected (%d)", self.name, self.reconnects)
                return

    # -- Camera hooks ------------------------------------------------------------------------
    def _grab(self, timeout_s: float) -> tuple[np.ndarray | None, int | None, bytes | None]:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._newest is None or self._newest[3] <= self._consumed:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    state = "" if self.connected else " (device disconnected; reconnecting)"
                    raise DeviceTimeout(f"no frame within {timeout_s:g} s{state}",
                                        device=self.url)
                self._cond.wait(left)
            image, stamp_ns, encoded, seq = self._newest
            self._consumed = seq
        self._next_index = seq - 1
        return image, stamp_ns, encoded

    def _size(self) -> tuple[int, int] | None:
        w, h = self.actual.get("width"), self.actual.get("height")
        return (w, h) if w and h else None

    def _settings(self) -> dict:
        return {"path": self.path, "asked": {k: v for k, v in asdict(self.asked).items()
                                             if v is not None},
                **self.actual, "mismatches": {k: {"asked": a, "got": g}
                                              for k, (a, g) in self.mismatches.items()},
                "reconnects": self.reconnects, "connected": self.connected}

    def _close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=5.0)
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()


def _same(setting: str, asked: Any, got: Any) -> bool:
    if got is None:
        return False
    if setting == "fourcc":
        return str(asked).upper() == str(got).upper()
    try:
        a, g = float(asked), float(got)
    except (TypeError, ValueError):
        return asked == got
    if setting == "exposure_us":   # the device rounds to its 100 µs unit
        return abs(a - g) <= EXPOSURE_UNIT_US / 2
    return abs(a - g) <= max(1e-6, 1e-3 * abs(a))
