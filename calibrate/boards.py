"""Printed boards users already own: chessboards and ChArUco boards, with sub-pixel corners."""

from __future__ import annotations

import cv2
import numpy as np

from calibrate.targets import CharucoTarget, ChessboardTarget

__all__ = ["BoardDetector", "chessboard_object_points", "detect_charuco", "detect_chessboard"]

_SUBPIX = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-3)


def _grey(image: np.ndarray) -> np.ndarray:
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return g if g.dtype == np.uint8 else np.clip(g, 0, 255).astype(np.uint8)


def chessboard_object_points(target: ChessboardTarget) -> np.ndarray:
    """Inner corners (cols * rows, 3) on z = 0, in ``cv2.findChessboardCorners`` order."""
    g = np.mgrid[0:target.cols, 0:target.rows].T.reshape(-1, 2)
    return np.column_stack([g * target.square_m, np.zeros(len(g))])


def _subpix_window(corners: np.ndarray, cols: int) -> int:
    # Half-window below half the smallest square seen, so the window never spans two corners;
    # at most 5 (OpenCV samples use 11x11 windows, i.e. half-window 5).
    c = corners.reshape(-1, cols, 2)
    d = min(np.linalg.norm(np.diff(c, axis=1), axis=2).min(),
            np.linalg.norm(np.diff(c, axis=0), axis=2).min() if c.shape[0] > 1 else np.inf)
    return int(np.clip(np.floor(0.5 * d) - 1, 2, 5))


def detect_chessboard(image: np.ndarray, target: ChessboardTarget
                      ) -> tuple[np.ndarray, np.ndarray] | None:
    """Object points (N, 3) and sub-pixel image corners (N, 2), or None if not found whole."""
    g = _grey(image)
    size = (target.cols, target.rows)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(g, size, flags=flags)
    if not found:
        return None
    r = _subpix_window(corners, target.cols)
    corners = cv2.cornerSubPix(g, corners.astype(np.float32), (r, r), (-1, -1), _SUBPIX)
    return chessboard_object_points(target), corners.reshape(-1, 2).astype(np.float64)


class BoardDetector:
    """A ChArUco detector built once per target."""

    def __init__(self, target: CharucoTarget) -> None:
        self.target = target
        self.board = target.board()
        self.detector = cv2.aruco.CharucoDetector(self.board)
        self.corners3d = np.asarray(self.board.getChessboardCorners(), np.float64)

    def detect(self, image: np.ndarray, min_corners: int = 6
               ) -> tuple[np.ndarray, np.ndarray] | None:
        """Object points (N, 3) and sub-pixel corners (N, 2) of the visible corners, or None."""
        g = _grey(image)
        corners, ids, _mc, _mi = self.detector.detectBoard(g)
        if corners is None or ids is None or len(ids) < min_corners:
            return None
        corners = cv2.cornerSubPix(g, corners.astype(np.float32), (3, 3), (-1, -1), _SUBPIX)
        return self.corners3d[ids.ravel()], corners.reshape(-1, 2).astype(np.float64)


def detect_charuco(image: np.ndarray, target: CharucoTarget
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """One-shot :meth:`BoardDetector.detect`."""
    return BoardDetector(target).detect(image)
