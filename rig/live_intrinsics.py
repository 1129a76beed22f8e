"""Live intrinsics: frames from a camera URL until fx, fy, cx, cy are known well enough.

Each frame is searched for the target; kept views feed :class:`calibrate.intrinsics.
LiveCalibration`, whose status (coverage, current standard deviations, what is missing) is
reported after every frame. With a :class:`rig.display.DisplayServer` showing the LCD pattern,
the pattern's scale follows the distance (paper §2.3: a far screen shows coarser texture).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calibrate.intrinsics import LiveCalibration, LiveStatus, View
from calibrate.pattern_features import PatternDetector
from drivers.camera import EndOfStream

__all__ = ["LiveResult", "run_live"]


@dataclass
class LiveResult:
    status: LiveStatus
    frames: int
    detected: int
    scales: list[int]


def run_live(camera, detect: Callable[[np.ndarray, str], View | None],
             live: LiveCalibration, *, max_frames: int = 2000, display=None,
             pattern_detector: PatternDetector | None = None,
             on_status: Callable[[LiveStatus], None] | None = None) -> LiveResult:
    """Grab frames from ``camera`` (a :class:`drivers.camera.Camera`) until ``live`` is done.

    ``display`` (optional) is told the pattern scale to show; it needs the pattern's
    ``pattern_detector`` (whose last homography gives the current image px per pattern px).
    """
    from rig.display import scale_for_view

    scale = 1
    scales = [scale]
    frames = detected = 0
    status = live.status()
    while frames < max_frames:
        try:
            frame = camera.grab()
        except EndOfStream:
            break
        frames += 1
        if pattern_detector is not None:
            d = pattern_detector.detect(frame.image)
            view = View(d.object_xyz, d.image_xy, str(frame.index)) if d.found else None
            if d.found and display is not None:
                # d.scale is per shown pattern pixel (k screen pixels): per screen pixel / k.
                new = scale_for_view(d.scale / scale)
                if new != scale:
                    scale = new
                    display.show_pattern(scale)
                    scales.append(scale)
        else:
            view = detect(frame.image, str(frame.index))
        if view is None:
            continue
        detected += 1
        status = live.add(view)
        if on_status is not None:
            on_status(status)
        if status.done:
            break
    return LiveResult(status, frames, detected, scales)
