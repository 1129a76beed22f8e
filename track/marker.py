"""Detecting the coloured marker in a frame (the paper's "standard image processing").

HSV colour threshold (hue may wrap through 0, as red does), morphological opening against
speckle, connected components, the largest blob above ``min_area_px``; its sub-pixel
position is the centroid of the blob weighted by how saturated each pixel is. No blob: the
marker is absent (None), which is an ordinary outcome, not an error.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["MarkerSpec", "detect_marker"]


@dataclass(frozen=True)
class MarkerSpec:
    """Colour range in OpenCV HSV (hue 0-179). hue_lo > hue_hi wraps through 0 (red)."""

    hue_lo: int = 170
    hue_hi: int = 10
    sat_min: int = 120
    val_min: int = 80
    min_area_px: int = 6

    @classmethod
    def parse(cls, text: str) -> MarkerSpec:
        """'HLO-HHI' or 'HLO-HHI:SMIN:VMIN', e.g. '170-10' (red) or '50-70:100:60' (green)."""
        try:
            parts = text.split(":")
            lo, hi = (int(v) for v in parts[0].split("-"))
            s = int(parts[1]) if len(parts) > 1 else cls.sat_min
            v = int(parts[2]) if len(parts) > 2 else cls.val_min
        except ValueError:
            raise ValueError(f"expected HLO-HHI[:SMIN[:VMIN]], got {text!r}") from None
        if not (0 <= lo <= 179 and 0 <= hi <= 179 and 0 <= s <= 255 and 0 <= v <= 255):
            raise ValueError(f"hue must be 0-179, saturation/value 0-255, got {text!r}")
        return cls(lo, hi, s, v)

    @property
    def hue_mid(self) -> int:
        """The hue in the middle of the range (through 0 when it wraps), OpenCV units."""
        hi = self.hue_hi + (180 if self.hue_lo > self.hue_hi else 0)
        return (self.hue_lo + hi) // 2 % 180

    def display_bgr(self) -> tuple[int, int, int]:
        """The colour to show on a screen carried as the marker: this range's middle hue at
        full saturation and value, as far from every threshold as a screen can be."""
        hsv = np.array([[[self.hue_mid, 255, 255]]], np.uint8)
        b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
        return int(b), int(g), int(r)


def detect_marker(image: np.ndarray, spec: MarkerSpec = MarkerSpec()) -> np.ndarray | None:
    """Pixel (2,) of the marker's centre in a BGR (or grey: always None) image, or None."""
    if image.ndim != 3 or image.shape[2] < 3:
        return None
    hsv = cv2.cvtColor(image[:, :, :3], cv2.COLOR_BGR2HSV)
    lo = np.array([spec.hue_lo, spec.sat_min, spec.val_min], np.uint8)
    if spec.hue_lo <= spec.hue_hi:
        mask = cv2.inRange(hsv, lo, np.array([spec.hue_hi, 255, 255], np.uint8))
    else:
        mask = (cv2.inRange(hsv, lo, np.array([179, 255, 255], np.uint8))
                | cv2.inRange(hsv, np.array([0, spec.sat_min, spec.val_min], np.uint8),
                              np.array([spec.hue_hi, 255, 255], np.uint8)))
    # a symmetric (3x3 cross) kernel: an even one would shift the blob by half a pixel
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cross)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < spec.min_area_px:
        return None
    x, y, w, h = (stats[k, i] for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                        cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
    x0, y0 = max(x - 1, 0), max(y - 1, 0)
    win = (labels[y0:y + h + 1, x0:x + w + 1] == k).astype(float)
    win *= hsv[y0:y + h + 1, x0:x + w + 1, 1].astype(float)   # saturation weights
    ys, xs = np.mgrid[y0:y0 + win.shape[0], x0:x0 + win.shape[1]]
    tot = win.sum()
    return np.array([(xs * win).sum() / tot, (ys * win).sum() / tot])
