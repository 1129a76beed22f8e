"""Sub-pixel correspondences: affine Lucas-Kanade alignment of the warped pattern patch.

Hörster & Lienhart eq. 2-3 align a window of one image to the other under an affine warp
``x -> (D + I) x + d``. Here one side is the known pattern, so for each point we solve for the
image position ``v`` of the pattern point ``P`` and the local affine map between them, with a
gain and offset for the screen's brightness and contrast (the paper's patch normalisation):

    I(q) ~ a * T_L(P_L + B (q - v)) + b        for image pixels q in a window around v

``T_L`` is the pattern at the pyramid level whose pixels are about one image pixel (a blurred
template sampled at sub-pixel positions), ``B`` (2, 2) maps image offsets to level-L pattern
offsets. The image is only read at integer pixels, so no interpolation bias enters the
measurement; the known pattern is the one that is resampled. Gauss-Newton over all points at
once (vectorised), pixel centres as in OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["PatternPyramid", "RefineResult", "refine_points"]


class PatternPyramid:
    """A pattern's Gaussian pyramid (float32) with central-difference gradients per level."""

    def __init__(self, image: np.ndarray, levels: int = 6) -> None:
        img = image.astype(np.float32)
        self.levels: list[np.ndarray] = []
        self.gx: list[np.ndarray] = []
        self.gy: list[np.ndarray] = []
        for _ in range(levels):
            self.levels.append(img)
            self.gx.append(cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=1, scale=0.5))
            self.gy.append(cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=1, scale=0.5))
            if min(img.shape) < 32:
                break
            img = cv2.pyrDown(img)

    @property
    def size_px(self) -> tuple[int, int]:
        h, w = self.levels[0].shape
        return w, h

    def level_for_scale(self, image_px_per_pattern_px: np.ndarray) -> np.ndarray:
        """The level whose pixels are closest to one image pixel, per point (N,) int."""
        s = np.maximum(np.asarray(image_px_per_pattern_px, np.float64), 1e-6)
        return np.clip(np.round(-np.log2(s)), 0, len(self.levels) - 1).astype(int)


@dataclass
class RefineResult:
    """Refined image positions ``xy`` (N, 2), local affine ``A`` (N, 2, 2) image px per pattern
    px, normalised cross-correlation ``ncc`` (N,) and ``ok`` (N,) bool (converged, good fit)."""

    xy: np.ndarray
    A: np.ndarray
    ncc: np.ndarray
    ok: np.ndarray


def _sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # Bilinear sampling of a (rows, cols) grid of positions; cv2.remap is the fast path.
    shp = x.shape
    out = cv2.remap(img, x.reshape(-1, shp[-1]).astype(np.float32),
                    y.reshape(-1, shp[-1]).astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(shp)


def refine_points(image: np.ndarray, pyramid: PatternPyramid, pattern_xy: np.ndarray,
                  init_xy: np.ndarray, init_A: np.ndarray, *, half_window: int = 7,
                  iterations: int = 12, min_ncc: float = 0.85,
                  max_shift_px: float = 3.0) -> RefineResult:
    """Refine the image positions of pattern points by affine LK (see the module docstring).

    Parameters
    ----------
    image : (h, w) grey frame (any dtype).
    pyramid : the pattern's :class:`PatternPyramid`.
    pattern_xy : (N, 2) pattern points, level-0 pattern pixels.
    init_xy : (N, 2) initial image positions (within ~2 px).
    init_A : (N, 2, 2) initial local affine, image px per level-0 pattern px.
    """
    img = np.asarray(image, np.float32)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    P0 = np.asarray(pattern_xy, np.float64).reshape(-1, 2)
    n = len(P0)
    xy = np.asarray(init_xy, np.float64).reshape(-1, 2).copy()
    A = np.asarray(init_A, np.float64).reshape(-1, 2, 2).copy()
    ncc = np.zeros(n)
    ok = np.zeros(n, bool)
    if n == 0:
        return RefineResult(xy, A, ncc, ok)
    scale = np.sqrt(np.abs(np.linalg.det(A)))
    levels = pyramid.level_for_scale(scale)
    h, w = img.shape
    r = half_window
    off = np.arange(-r, r + 1, dtype=np.float64)
    # A Gaussian window: less weight on the rim, where the affine model is least true.
    wgt = np.exp(-(off[:, None] ** 2 + off[None, :] ** 2) / (2 * (0.6 * r) ** 2)).ravel()
    for L in np.unique(levels):
        idx = np.flatnonzero(levels == L)
        f = 2.0**L
        T, Tx, Ty = pyramid.levels[L], pyramid.gx[L], pyramid.gy[L]
        PL = (P0[idx] + 0.5) / f - 0.5
        v = xy[idx].copy()
        # B: image offset -> level-L pattern offset.
        B = np.linalg.inv(A[idx]) / f
        q0 = np.round(v)
        qx = q0[:, 0, None] + np.tile(off, len(off))[None, :]  # (m, K)
        qy = q0[:, 1, None] + np.repeat(off, len(off))[None, :]
        inside = (qx >= 0) & (qx <= w - 1) & (qy >= 0) & (qy <= h - 1)
        I = img[np.clip(qy, 0, h - 1).astype(int), np.clip(qx, 0, w - 1).astype(int)]
        Wt = wgt[None, :] * inside
        good = np.ones(len(idx), bool)
        for _ in range(iterations):
            dx, dy = qx - v[:, 0, None], qy - v[:, 1, None]
            px = PL[:, 0, None] + B[:, 0, 0, None] * dx + B[:, 0, 1, None] * dy
            py = PL[:, 1, None] + B[:, 1, 0, None] * dx + B[:, 1, 1, None] * dy
            t, tx, ty = _sample(T, px, py), _sample(Tx, px, py), _sample(Ty, px, py)
            # Photometric gain/offset in closed form (weighted LSQ), then geometry by GN.
            sw = Wt.sum(1)
            mt = (Wt * t).sum(1) / sw
            mi = (Wt * I).sum(1) / sw
            ct = t - mt[:, None]
            ci = I - mi[:, None]
            a = (Wt * ct * ci).sum(1) / np.maximum((Wt * ct * ct).sum(1), 1e-9)
            res = a[:, None] * ct - ci
            gx, gy = a[:, None] * tx, a[:, None] * ty
            # d res / d v = -(g^T B); d res / d B_jk = g_j * d_k.
            jv_x = -(gx * B[:, 0, 0, None] + gy * B[:, 1, 0, None])
            jv_y = -(gx * B[:, 0, 1, None] + gy * B[:, 1, 1, None])
            J = np.stack([jv_x, jv_y, gx * dx, gx * dy, gy * dx, gy * dy, ct], axis=-1)
            JW = J * Wt[..., None]
            H = np.einsum("mki,mkj->mij", JW, J) + 1e-6 * np.eye(7)
            g = np.einsum("mki,mk->mi", JW, res)
            try:
                step = -np.linalg.solve(H, g[..., None])[..., 0]
            except np.linalg.LinAlgError:
                good[:] = False
                break
            v += step[:, :2]
            B = B + step[:, 2:6].reshape(-1, 2, 2)
            if np.max(np.abs(step[:, :2])) < 1e-3:
                break
        # Final fit quality: weighted normalised cross-correlation at the solution.
        dx, dy = qx - v[:, 0, None], qy - v[:, 1, None]
        px = PL[:, 0, None] + B[:, 0, 0, None] * dx + B[:, 0, 1, None] * dy
        py = PL[:, 1, None] + B[:, 1, 0, None] * dx + B[:, 1, 1, None] * dy
        t = _sample(T, px, py)
        sw = Wt.sum(1)
        ct = t - ((Wt * t).sum(1) / sw)[:, None]
        ci = I - ((Wt * I).sum(1) / sw)[:, None]
        c = (Wt * ct * ci).sum(1) / np.sqrt(
            np.maximum((Wt * ct * ct).sum(1) * (Wt * ci * ci).sum(1), 1e-12))
        ph, pw = T.shape
        in_pattern = ((px.min(1) >= 0) & (py.min(1) >= 0) & (px.max(1) <= pw - 1)
                      & (py.max(1) <= ph - 1))
        shift = np.linalg.norm(v - xy[idx], axis=1)
        good &= (np.isfinite(v).all(1) & (c >= min_ncc) & in_pattern & (shift <= max_shift_px)
                 & inside.all(1))
        xy[idx] = v
        A[idx] = np.linalg.inv(B * f) if np.all(np.isfinite(B)) else A[idx]
        ncc[idx] = c
        ok[idx] = good
    return RefineResult(xy, A, ncc, ok)
