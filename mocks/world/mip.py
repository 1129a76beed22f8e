"""Textures as mip pyramids, sampled trilinearly (GPU-style filtering that does not alias)."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["Mip"]


class Mip:
    """A texture and its box-filtered pyramid, sampled trilinearly.

    Parameters
    ----------
    texture : (H, W) or (H, W, 3) uint8.
    exact : bilinear weights in float (default); False uses ``cv2.remap``, ~5x faster but with
        OpenCV's fixed-point weights (1/32 texel steps): fine for scenery, not for targets
        whose geometry is measured.

    Level ``L`` texel ``k`` averages level-0 texels ``[k 2^L, (k+1) 2^L)``, so a level-0
    coordinate ``c`` (texel centres at integers) is ``(c + 0.5) / 2^L - 0.5`` on level ``L``.
    """

    def __init__(self, texture: np.ndarray, *, exact: bool = True) -> None:
        self.exact = exact
        tex = np.asarray(texture)
        if tex.dtype != np.uint8 or tex.ndim not in (2, 3) or (tex.ndim == 3 and tex.shape[2] != 3):
            raise ValueError(f"texture must be (H, W) or (H, W, 3) uint8, got {tex.shape} "
                             f"{tex.dtype}")
        tex = tex.reshape(tex.shape[0], tex.shape[1], -1)
        self.channels = tex.shape[2]
        self.height, self.width = tex.shape[:2]
        self.levels = [tex]
        while max(tex.shape[:2]) > 1:
            h, w = tex.shape[:2]
            # Replicate the last row/column of an odd size so 2x2 averaging stays aligned.
            t = np.pad(tex, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge").astype(np.float32)
            t = (t[0::2, 0::2] + t[1::2, 0::2] + t[0::2, 1::2] + t[1::2, 1::2]) * 0.25
            tex = np.round(t).astype(np.uint8)
            self.levels.append(tex)

    def sample(self, col: np.ndarray, row: np.ndarray, lod: np.ndarray) -> np.ndarray:
        """Trilinear lookup.

        Parameters
        ----------
        col, row : (M,) level-0 texel coordinates (texel (i, j) centre at col j, row i).
        lod : (M,) level of detail, log2 of the sample footprint in level-0 texels.

        Returns
        -------
        (M, C) float32 in 0..255.
        """
        lod = np.clip(lod, 0.0, len(self.levels) - 1.0)
        base = np.floor(lod).astype(np.int32)
        frac = (lod - base).astype(np.float32)
        out = np.empty((len(col), self.channels), np.float32)
        for L in np.unique(base):
            m = base == L
            lo = self._bilinear(int(L), col[m], row[m])
            if int(L) + 1 < len(self.levels):
                hi = self._bilinear(int(L) + 1, col[m], row[m])
                f = frac[m, None]
                out[m] = lo * (1 - f) + hi * f
            else:
                out[m] = lo
        return out

    def _bilinear(self, level: int, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        if not self.exact:
            return self._remap(level, col, row)
        tex = self.levels[level]
        h, w = tex.shape[:2]
        scale = 0.5 ** level
        c = (col + 0.5) * scale - 0.5
        r = (row + 0.5) * scale - 0.5
        c0 = np.floor(c)
        r0 = np.floor(r)
        fc = (c - c0).astype(np.float32)[:, None]
        fr = (r - r0).astype(np.float32)[:, None]
        c0 = c0.astype(np.int64)
        r0 = r0.astype(np.int64)
        c1 = np.clip(c0 + 1, 0, w - 1)
        r1 = np.clip(r0 + 1, 0, h - 1)
        c0 = np.clip(c0, 0, w - 1)
        r0 = np.clip(r0, 0, h - 1)
        flat = tex.reshape(-1, tex.shape[2])
        a = flat[r0 * w + c0].astype(np.float32)
        b = flat[r0 * w + c1].astype(np.float32)
        c_ = flat[r1 * w + c0].astype(np.float32)
        d = flat[r1 * w + c1].astype(np.float32)
        top = a + (b - a) * fc
        bot = c_ + (d - c_) * fc
        return top + (bot - top) * fr

    def _remap(self, level: int, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        scale = 0.5 ** level
        n = len(col)
        width = 1024        # remap wants a 2-D map of moderate width
        rows = -(-n // width)
        mx = np.zeros(rows * width, np.float32)
        my = np.zeros(rows * width, np.float32)
        mx[:n] = (col + 0.5) * scale - 0.5
        my[:n] = (row + 0.5) * scale - 0.5
        out = cv2.remap(self.levels[level], mx.reshape(rows, width), my.reshape(rows, width),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(rows * width, -1)[:n].astype(np.float32)

