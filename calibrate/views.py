"""One call per frame, whatever the target: correspondences for :mod:`calibrate.intrinsics`."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from calibrate.boards import BoardDetector, detect_chessboard
from calibrate.intrinsics import View
from calibrate.pattern import read_pattern
from calibrate.pattern_features import PatternDetector
from calibrate.targets import ChessboardTarget, PatternTarget, Target

__all__ = ["detector_for"]


def detector_for(target: Target) -> Callable[[np.ndarray, str], View | None]:
    """A function ``(image, name) -> View | None`` detecting ``target`` in a frame."""
    if isinstance(target, PatternTarget):
        det = PatternDetector(read_pattern(target.path))

        def pattern_view(image: np.ndarray, name: str = "") -> View | None:
            d = det.detect(image)
            return View(d.object_xyz, d.image_xy, name) if d.found else None

        return pattern_view
    if isinstance(target, ChessboardTarget):
        def chessboard_view(image: np.ndarray, name: str = "") -> View | None:
            r = detect_chessboard(image, target)
            return View(r[0], r[1], name) if r is not None else None

        return chessboard_view
    board = BoardDetector(target)

    def charuco_view(image: np.ndarray, name: str = "") -> View | None:
        r = board.detect(image)
        return View(r[0], r[1], name) if r is not None else None

    return charuco_view
