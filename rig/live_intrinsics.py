"""Live intrinsics: frames from a camera URL until fx, fy, cx, cy are known well enough.

Each frame is searched for the target; kept views feed :class:`calibrate.intrinsics.
LiveCalibration`, whose status (coverage, current standard deviations, what is missing) is
reported after every frame. With a :class:`rig.display.DisplayServer` showing the LCD pattern,
the pattern's scale follows the distance (paper §2.3: a far screen shows coarser texture).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calibrate.intrinsics import LiveCalibration, LiveStatus, View
from calibrate.pattern_features import PatternDetection, PatternDetector
from calibrate.structured_light import decode, screen_map_points
from drivers.camera import EndOfStream

__all__ = ["LiveResult", "capture_sequence", "run_live"]


@dataclass
class LiveResult:
    status: LiveStatus
    frames: int
    detected: int
    scales: list[int]
    sequences: int = 0


def capture_sequence(camera, display, *, settle_s: float = 0.15, timeout_s: float = 3.0
                     ) -> list[np.ndarray] | None:
    """Show every structured-light frame and grab the camera's view of each.

    Each frame is grabbed only after the page reported showing it (and ``settle_s`` more, for
    the screen's response and the camera's exposure); one frame is discarded first, as a
    camera may hand over a frame exposed before the change. None when the page stops
    answering.
    """
    images = []
    for i in range(len(display.sequence.frames)):
        version = display.show_sequence_frame(i)
        if not display.wait_shown(version, timeout_s):
            return None
        if settle_s > 0:
            time.sleep(settle_s)
        camera.grab()
        images.append(camera.grab().image)
    return images


def _corners(d: PatternDetection, size_px: tuple[int, int]) -> np.ndarray:
    w, h = size_px
    c = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], float) @ d.H.T
    return c[:, :2] / c[:, 2:]


def run_live(camera, detect: Callable[[np.ndarray, str], View | None] | None,
             live: LiveCalibration, *, max_frames: int = 2000, display=None,
             pattern_detector: PatternDetector | None = None, sequences: bool = True,
             still_px: float = 0.5, settle_s: float = 0.15,
             on_status: Callable[[LiveStatus], None] | None = None) -> LiveResult:
    """Grab frames from ``camera`` (a :class:`drivers.camera.Camera`) until ``live`` is done.

    With a ``display`` (a :class:`rig.display.DisplayServer`) and the pattern's
    ``pattern_detector``: the shown pattern scale follows the distance, and when the screen
    is held still (the pattern moved less than ``still_px`` between two frames) the display
    plays the Gray-code/phase-shift sequence once; its dense map becomes a view when the screen
    was still throughout (checked again afterwards). ``detect`` serves other targets.
    """
    from rig.display import scale_for_view

    scale = 1
    scales = [scale]
    frames = detected = n_seq = 0
    status = live.status()
    last: np.ndarray | None = None
    armed = True  # one sequence per still period: re-armed when the screen moves
    while frames < max_frames:
        try:
            frame = camera.grab()
        except EndOfStream:
            break
        frames += 1
        seq_view = None
        if pattern_detector is not None:
            d = pattern_detector.detect(frame.image)
            view = View(d.object_xyz, d.image_xy, str(frame.index)) if d.found else None
            if d.found and display is not None:
                # d.scale is per shown pattern pixel (k screen pixels): per screen pixel / k.
                new = scale_for_view(d.scale / scale)
                corners = _corners(d, pattern_detector.pattern.size_px)
                moved = np.inf if last is None else float(np.abs(corners - last).max())
                last = corners
                if moved > 10 * still_px:
                    armed = True
                if new != scale:
                    scale = new
                    display.show_pattern(scale)
                    scales.append(scale)
                    last = None
                elif sequences and armed and moved < still_px:
                    armed = False
                    seq_view = _sequence_view(camera, display, pattern_detector, scale, corners,
                                              still_px, settle_s, f"seq{frame.index}")
                    n_seq += seq_view is not None
                    last = None
        else:
            view = detect(frame.image, str(frame.index))
        for v in (view, seq_view):
            if v is None:
                continue
            detected += 1
            status = live.add(v)
            if on_status is not None:
                on_status(status)
        if status.done:
            break
    return LiveResult(status, frames, detected, scales, n_seq)


def _sequence_view(camera, display, detector: PatternDetector, scale: int,
                   corners: np.ndarray, still_px: float, settle_s: float,
                   name: str) -> View | None:
    images = capture_sequence(camera, display, settle_s=settle_s)
    display.show_pattern(scale)
    if images is None:
        return None
    version = display.show_pattern(scale)
    display.wait_shown(version, 3.0)
    if settle_s > 0:
        time.sleep(settle_s)
    camera.grab()
    after = detector.detect(camera.grab().image)
    # The screen must not have moved while the sequence played: a moved screen mixes views.
    if not after.found or np.abs(_corners(after, detector.pattern.size_px) - corners).max() > \
            still_px:
        return None
    obj, img = screen_map_points(decode(images, display.sequence), detector.pattern.pixel_pitch_m)
    return View(obj, img, name) if len(img) >= 20 else None
