"""Sub-pixel correspondences: affine Lucas-Kanade alignment of the warped pattern patch.

Hörster & Lienhart eq. 2-3 align a window of one image to the other under an affine warp
``x -> (D + I) x + d``. Here one side is the known pattern, so for each point we solve for the
image position ``v`` of the pattern point ``P`` and the local affine map between them, with a
gain and offset for the screen's brightness and contrast (the paper's patch normalisation):

    I(q) ~ a * T_L(P_L + B (q - v)) + b        for image pixels q in a window around v

``T_L`` is the pattern at the (third-octave, area-filtered) level whose pixels are closest to
0.75 image pixels (about as blurred as the camera sees the screen), sampled bilinearly;
``B`` (2, 2) maps image offsets to level-L pattern offsets. The image is only read at integer
pixels, so no interpolation bias enters the measurement; the known pattern is the one that is
resampled. Gauss-Newton over all points at once (vectorised), pixel centres as in OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["PatternPyramid", "RefineResult", "refine_points"]


class PatternPyramid:
    """A pattern at scales ``2**(-k / steps_per_octave)`` (float32, area-filtered) with gradients.

    Finer than octaves because the template must be about as blurred as the camera's pixels
    make the screen: a template half an octave too sharp or too blurred costs ~3x in point
    accuracy. Level ``k`` pixel ``i`` covers level-0 pixels ``[i f_k, (i + 1) f_k)``, so a
    level-0 coordinate ``c`` (pixel centres at integers) is ``(c + 0.5) / f_k - 0.5``.
    """

    def __init__(self, image: np.ndarray, octaves: int = 5, steps_per_octave: int = 3,
                 pixel_ratio: float = 0.75) -> None:
        img0 = image.astype(np.float32)
        h, w = img0.shape
        self.steps = steps_per_octave
        self.pixel_ratio = pixel_ratio
        self.levels: list[np.ndarray] = []
        self.gx: list[np.ndarray] = []
        self.gy: list[np.ndarray] = []
        self.factor: list[tuple[float, float]] = []
        for k in range(octaves * steps_per_octave + 1):
            f = 2.0 ** (k / steps_per_octave)
            lw, lh = max(8, round(w / f)), max(8, round(h / f))
            img = img0 if k == 0 else cv2.resize(img0, (lw, lh), interpolation=cv2.INTER_AREA)
            self.levels.append(img)
            self.gx.append(cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=1, scale=0.5))
            self.gy.append(cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=1, scale=0.5))
            self.factor.append((w / img.shape[1], h / img.shape[0]))
            if min(lw, lh) <= 16:
                break

    @property
    def size_px(self) -> tuple[int, int]:
        h, w = self.levels[0].shape
        return w, h

    def level_for_scale(self, image_px_per_pattern_px: np.ndarray) -> np.ndarray:
        """The level whose pixels are closest to ``pixel_ratio`` image pixels, per point."""
        s = np.maximum(np.asarray(image_px_per_pattern_px, np.float64), 1e-6)
        k = np.round(self.steps * np.log2(self.pixel_ratio / s))
        return np.clip(k, 0, len(self.levels) - 1).astype(int)

    def to_level(self, xy0: np.ndarray, k: int) -> np.ndarray:
        fx, fy = self.factor[k]
        return (np.asarray(xy0, np.float64) + 0.5) / np.array([fx, fy]) - 0.5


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
                  max_shift_px: float = 3.0, converge_px: float = 1e-2) -> RefineResult:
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
    fac = np.array(pyramid.factor)[levels]  # (N, 2) level-0 px per level px
    PL = (P0 + 0.5) / fac - 0.5
    # B: image offset -> level pattern offset (all points in one batch, whatever their level).
    B = np.linalg.inv(A) / fac[:, :, None]
    v = xy.copy()
    q0 = np.round(v)
    qx = (q0[:, 0, None] + np.tile(off, len(off))[None, :]).astype(np.float32)  # (N, K)
    qy = (q0[:, 1, None] + np.repeat(off, len(off))[None, :]).astype(np.float32)
    inside = (qx >= 0) & (qx <= w - 1) & (qy >= 0) & (qy <= h - 1)
    I = img[np.clip(qy, 0, h - 1).astype(int), np.clip(qx, 0, w - 1).astype(int)]
    Wt = (wgt[None, :] * inside).astype(np.float32)
    Wt /= Wt.sum(1, keepdims=True)
    good = np.ones(n, bool)
    act = np.arange(n)
    for _ in range(iterations):
        step = _gn_step(pyramid, levels[act], PL[act], v[act], B[act], qx[act], qy[act],
                        I[act], Wt[act])
        bad = ~np.isfinite(step).all(1)
        good[act[bad]] = False
        step[bad] = 0.0
        v[act] += step[:, :2]
        B[act] += step[:, 2:6].reshape(-1, 2, 2)
        act = act[np.abs(step[:, :2]).max(1) > converge_px]
        if len(act) == 0:
            break
    # Still moving after the last iteration: not converged, not to be trusted.
    good[act] = False
    # Final fit quality: weighted normalised cross-correlation at the solution.
    px, py = _warp(PL, v, B, qx, qy)
    t = _sample_levels(pyramid.levels, levels, px, py)
    ct = t - (Wt * t).sum(1, keepdims=True)
    ci = I - (Wt * I).sum(1, keepdims=True)
    c = (Wt * ct * ci).sum(1) / np.sqrt(
        np.maximum((Wt * ct * ct).sum(1) * (Wt * ci * ci).sum(1), 1e-12))
    dims = np.array([pyramid.levels[k].shape for k in range(len(pyramid.levels))])[levels]
    in_pattern = ((px.min(1) >= 0) & (py.min(1) >= 0) & (px.max(1) <= dims[:, 1] - 1)
                  & (py.max(1) <= dims[:, 0] - 1))
    shift = np.linalg.norm(v - xy, axis=1)
    good &= (np.isfinite(v).all(1) & (c >= min_ncc) & in_pattern & (shift <= max_shift_px)
             & inside.all(1) & (np.abs(np.linalg.det(B)) > 1e-12))
    Bf = np.where(good[:, None, None], B * fac[:, :, None], np.eye(2))
    A = np.where(good[:, None, None], np.linalg.inv(Bf), A)
    xy = v
    ncc = c
    ok = good
    return RefineResult(xy, A, ncc, ok)


def _warp(PL: np.ndarray, v: np.ndarray, B: np.ndarray, qx: np.ndarray,
          qy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Level-L pattern positions (m, K) of the window pixels under the current warp."""
    dx = qx - v[:, 0, None].astype(np.float32)
    dy = qy - v[:, 1, None].astype(np.float32)
    Bf = B.astype(np.float32)
    px = PL[:, 0, None].astype(np.float32) + Bf[:, 0, 0, None] * dx + Bf[:, 0, 1, None] * dy
    py = PL[:, 1, None].astype(np.float32) + Bf[:, 1, 0, None] * dx + Bf[:, 1, 1, None] * dy
    return px, py


def _sample_levels(images: list[np.ndarray], levels: np.ndarray, px: np.ndarray,
                   py: np.ndarray) -> np.ndarray:
    """Bilinear samples (m, K): row i from ``images[levels[i]]``."""
    out = np.empty(px.shape, np.float32)
    for L in np.unique(levels):
        m = levels == L
        out[m] = _sample(images[L], px[m], py[m])
    return out


def _gn_step(pyr: PatternPyramid, levels: np.ndarray, PL: np.ndarray, v: np.ndarray,
             B: np.ndarray, qx: np.ndarray, qy: np.ndarray, I: np.ndarray,
             Wt: np.ndarray) -> np.ndarray:
    """One Gauss-Newton step (m, 7) over (v, B, gain) with the offset eliminated."""
    m, K = qx.shape
    dx = qx - v[:, 0, None].astype(np.float32)
    dy = qy - v[:, 1, None].astype(np.float32)
    px, py = _warp(PL, v, B, qx, qy)
    t = _sample_levels(pyr.levels, levels, px, py)
    tx = _sample_levels(pyr.gx, levels, px, py)
    ty = _sample_levels(pyr.gy, levels, px, py)
    # Gain and offset in closed form (weighted LSQ); the offset drops out by centring.
    ct = t - (Wt * t).sum(1, keepdims=True)
    ci = I - (Wt * I).sum(1, keepdims=True)
    a = ((Wt * ct * ci).sum(1) / np.maximum((Wt * ct * ct).sum(1), 1e-9))[:, None]
    res = a * ct - ci
    gx, gy = a * tx, a * ty
    Bf = B.astype(np.float32)
    J = np.empty((m, 7, K), np.float32)
    # d res / d v = -(g^T B); d res / d B_jk = g_j * d_k; d res / d gain = centred template.
    J[:, 0] = -(gx * Bf[:, 0, 0, None] + gy * Bf[:, 1, 0, None])
    J[:, 1] = -(gx * Bf[:, 0, 1, None] + gy * Bf[:, 1, 1, None])
    J[:, 2] = gx * dx
    J[:, 3] = gx * dy
    J[:, 4] = gy * dx
    J[:, 5] = gy * dy
    J[:, 6] = ct
    JW = J * Wt[:, None, :]
    H = (JW @ J.transpose(0, 2, 1)).astype(np.float64) + 1e-6 * np.eye(7)
    g = (JW @ res[..., None])[..., 0].astype(np.float64)
    # The ridge keeps H invertible; a degenerate (textureless) window shows as a huge step,
    # caught by the caller's shift and correlation checks.
    return -np.linalg.solve(H, g[..., None])[..., 0]
