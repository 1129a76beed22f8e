"""Marker detection gated by change against a static background.

A colour threshold alone also fires on anything in the room that has the marker's colour (a
red poster, a red pattern in a texture). The cameras are static while the marker is tracked, so
the per-pixel median of frames spread over the run is the empty room: only pixels that differ
from it (the marker, people) are searched for the marker's colour.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from track.marker import MarkerSpec, detect_marker

__all__ = ["BORDER_PX", "ChangeGatedMarker", "background_picks", "clear_of_border"]

RED = MarkerSpec()
BORDER_PX = 12      # a marker closer than this to the image border may be cut: not used
BACKGROUND_FRAMES = 9


def background_picks(n_frames: int, n: int = BACKGROUND_FRAMES) -> np.ndarray:
    """Indices of up to ``n`` frames spread evenly over a walk of ``n_frames``: the marker is
    elsewhere in most of them, so their median is the empty room."""
    return np.unique(np.linspace(0, n_frames - 1, min(n_frames, n)).round().astype(int))


def clear_of_border(uv: np.ndarray, shape: tuple[int, ...], border_px: int = BORDER_PX) -> bool:
    """A marker cut by the image border has a biased centroid: True if ``uv`` is clear of it
    (``shape`` the image's (H, W, ...))."""
    h, w = shape[:2]
    return bool(border_px <= uv[0] <= w - 1 - border_px
                and border_px <= uv[1] <= h - 1 - border_px)


class ChangeGatedMarker:
    """``detect(image)`` as :func:`track.marker.detect_marker`, on changed pixels only.

    Parameters
    ----------
    background : (H, W, 3) uint8 BGR, the empty scene.
    spec : the marker's colour.
    min_change : grey-level difference (any channel) that counts as change.
    """

    def __init__(self, background: np.ndarray, spec: MarkerSpec = RED, *,
                 min_change: int = 30) -> None:
        self.background = np.asarray(background, np.uint8)
        self.spec = spec
        self.min_change = min_change

    @classmethod
    def from_frames(cls, frames: Sequence[np.ndarray], spec: MarkerSpec = RED,
                    **kw) -> ChangeGatedMarker:
        """The background is the per-pixel median of ``frames`` (3 or more, the marker in a
        different place in most of them)."""
        if len(frames) < 3:
            raise ValueError(f"a background needs 3 or more frames, got {len(frames)}")
        return cls(np.median(np.stack(frames), axis=0).astype(np.uint8), spec, **kw)

    @classmethod
    def from_walk(cls, frames: Sequence, spec: MarkerSpec = RED, read=None,
                  **kw) -> ChangeGatedMarker:
        """The background of a walk: the median of up to 9 of its ``frames`` spread evenly over
        it (:func:`background_picks`); ``read`` turns an item of ``frames`` into its image, for
        frames not decoded yet (only the picked ones are)."""
        pick = [frames[j] for j in background_picks(len(frames))]
        return cls.from_frames([read(f) for f in pick] if read is not None else pick, spec,
                               **kw)

    def detect(self, image: np.ndarray) -> np.ndarray | None:
        """Pixel (2,) of the marker's centre, or None."""
        if image.shape != self.background.shape:
            raise ValueError(f"frame {image.shape} does not match the background "
                             f"{self.background.shape}")
        diff = cv2.absdiff(image, self.background).max(axis=2)
        changed = cv2.dilate((diff > self.min_change).astype(np.uint8), np.ones((3, 3), np.uint8))
        return detect_marker(image * changed[:, :, None], self.spec)
