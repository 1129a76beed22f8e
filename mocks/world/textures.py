"""Seeded, feature-rich textures for the simulated room, and calibration targets.

Real rooms give SIFT corners and blobs at every scale (posters, furniture, cables, text). A
texture here is a low-contrast fractal-noise base with many random shapes (discs, boxes,
polygons, lines, letters) of log-uniform sizes on top, so features survive at any distance the
camera sees the surface from. The same seed always gives the same texture.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["chessboard_image", "feature_texture", "fractal_noise"]


def fractal_noise(size_px: tuple[int, int], rng: np.random.Generator,
                  octaves: int = 6) -> np.ndarray:
    """(h, w) float32 in about [-1, 1]: octaves of smoothly upsampled random grids."""
    w, h = size_px
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 2)
        gw, gh = max(2, w * cells // max(w, h)), max(2, h * cells // max(w, h))
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.6
    return out / total


def feature_texture(size_px: tuple[int, int], seed: int, *, colour: bool = True,
                    density: float = 1.0, base_bgr: tuple[int, int, int] = (150, 150, 150),
                    min_feature_px: float = 3.0, noise_amp: float = 35.0,
                    detail_amp: float = 0.0) -> np.ndarray:
    """A texture full of features at every scale.

    Parameters
    ----------
    size_px : (w, h) texels.
    seed : the texture is a pure function of its arguments.
    colour : BGR (3 channels) or grey.
    density : shapes per 1000 texels^2 of the smallest size, scaled down for larger shapes.
    base_bgr : mean colour of the background.
    min_feature_px : smallest shape size in texels.
    noise_amp : contrast of the colour fractal-noise background (grey levels).
    detail_amp : contrast of a fine grain laid over everything (grey levels).

    Returns
    -------
    (h, w, 3) or (h, w) uint8.
    """
    w, h = int(size_px[0]), int(size_px[1])
    rng = np.random.default_rng(seed)
    base = np.asarray(base_bgr, np.float32)
    octaves = max(6, int(np.log2(max(w, h))) - 1)    # detail down to a few texels
    noise = np.stack([fractal_noise((w, h), rng, octaves) for _ in range(3)], axis=2)
    tint = rng.uniform(-20, 20, 3).astype(np.float32)
    img = np.clip(base + tint + noise * noise_amp, 0, 255).astype(np.uint8)
    img = np.ascontiguousarray(img)
    max_size = max(8.0, min(w, h) / 6.0)
    area = w * h
    # Number of shapes per log-size band falls as size^-2 so every scale covers a similar area.
    n = int(density * area / 1000.0 * 6)
    sizes = np.exp(rng.uniform(np.log(min_feature_px), np.log(max_size), n))
    keep = rng.uniform(0, 1, n) < (min_feature_px / sizes) ** 0.9
    sizes = np.sort(sizes[keep])[::-1]          # big first, small on top
    for s in sizes:
        _shape(img, rng, float(s), w, h)
    if detail_amp > 0:
        # Fine grain over everything: flat-filled shapes would all look alike to a descriptor.
        grain = fractal_noise((w, h), rng, octaves)
        grain -= cv2.GaussianBlur(grain, (0, 0), 8.0)
        img = np.clip(img + grain[..., None] * (detail_amp * 3), 0, 255).astype(np.uint8)
    if not colour:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img


def _shape(img: np.ndarray, rng: np.random.Generator, s: float, w: int, h: int) -> None:
    c = tuple(int(v) for v in rng.integers(0, 256, 3))
    if rng.uniform() < 0.4:   # many dark/bright near-greys, like real rooms
        g = int(rng.choice([rng.integers(0, 60), rng.integers(190, 256)]))
        c = (g, g, g)
    x, y = int(rng.uniform(0, w)), int(rng.uniform(0, h))
    kind = rng.integers(0, 6)
    sh = 4    # fixed-point sub-pixel shapes (cv2 shift) for clean edges
    f = 1 << sh
    if kind == 0:
        cv2.circle(img, (x * f, y * f), max(1, int(s / 2 * f)), c, -1, cv2.LINE_AA, sh)
    elif kind == 1:
        ax = (max(1, int(s / 2 * f)), max(1, int(s / 2 * rng.uniform(0.3, 1) * f)))
        cv2.ellipse(img, (x * f, y * f), ax, float(rng.uniform(0, 180)), 0, 360, c, -1,
                    cv2.LINE_AA, sh)
    elif kind == 2:
        a = rng.uniform(0, np.pi)
        dx, dy = np.cos(a) * s / 2, np.sin(a) * s / 2 * rng.uniform(0.3, 1)
        pts = np.array([[x - dx + dy, y - dy - dx], [x + dx + dy, y + dy - dx],
                        [x + dx - dy, y + dy + dx], [x - dx - dy, y - dy + dx]])
        cv2.fillPoly(img, [np.int32(pts * f)], c, cv2.LINE_AA, sh)
    elif kind == 3:
        k = int(rng.integers(3, 7))
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        rad = rng.uniform(0.3, 1, k) * s / 2
        pts = np.stack([x + rad * np.cos(ang), y + rad * np.sin(ang)], axis=1)
        cv2.fillPoly(img, [np.int32(pts * f)], c, cv2.LINE_AA, sh)
    elif kind == 4:
        a = rng.uniform(0, np.pi)
        p0 = (int((x - np.cos(a) * s) * f), int((y - np.sin(a) * s) * f))
        p1 = (int((x + np.cos(a) * s) * f), int((y + np.sin(a) * s) * f))
        cv2.line(img, p0, p1, c, max(1, int(s / 8)), cv2.LINE_AA, sh)
    else:
        txt = "".join(rng.choice(list("ABCDEFGHKMNPRSTUVWXYZ2345789"), int(rng.integers(1, 4))))
        scale = max(0.3, s / 25.0)
        cv2.putText(img, txt, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, c,
                    max(1, int(scale * 2)), cv2.LINE_AA)


def chessboard_image(inner_cols: int, inner_rows: int, square_px: int,
                     margin_px: int | None = None) -> np.ndarray:
    """A chessboard with ``inner_cols x inner_rows`` inner corners (``cv2.findChessboardCorners``
    pattern size), white margin around it, grey uint8.

    Corner ``(r, c)`` (row-major as OpenCV lists them) lies at texture coordinates
    ``(margin_px + (c + 1) square_px, margin_px + (r + 1) square_px)`` (x, y in texels).
    """
    m = square_px if margin_px is None else margin_px
    cols, rows = inner_cols + 1, inner_rows + 1
    img = np.full((rows * square_px + 2 * m, cols * square_px + 2 * m), 255, np.uint8)
    for i in range(rows):
        for j in range(cols):
            if (i + j) % 2 == 0:
                img[m + i * square_px: m + (i + 1) * square_px,
                    m + j * square_px: m + (j + 1) * square_px] = 0
    return img
