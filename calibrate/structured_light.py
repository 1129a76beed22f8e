"""Dense, exact camera-pixel -> screen-pixel maps from Gray code and phase-shift sequences.

While the screen is held still, the display shows a sequence instead of the pattern: white and
black (the per-pixel range), Gray-code stripes (each with its inverse, so every bit is decided
by comparing two frames rather than by a threshold), then ``steps`` phase-shifted sinusoids of
period ``period_px``. For every camera pixel the phase gives the screen coordinate modulo the
period to a small fraction of a pixel — a blurred sinusoid keeps its phase, so defocus and the
camera's pixel footprint do not bias it — and the Gray code says which period it is in.
Both axes are coded. Screen pixel centres are at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ScreenMap", "Sequence", "decode", "dense_correspondences", "make_sequence",
           "screen_map_points"]


@dataclass
class Sequence:
    """The frames to show (``frames``: list of (H, W) uint8) and how they were made."""

    frames: list[np.ndarray]
    names: list[str]
    width_px: int
    height_px: int
    period_px: int
    steps: int
    gray_bits: tuple[int, int]


def _gray_bits(size: int, unit: int) -> int:
    return max(1, int(np.ceil(np.log2(max(2, int(np.ceil(size / unit)))))))


def make_sequence(width_px: int, height_px: int, *, period_px: int = 16,
                  steps: int = 6) -> Sequence:
    """White, black, Gray code (x then y, each bit with its inverse), phase shifts (x then y).

    The Gray code counts stripes of ``period_px / 4`` pixels: fine enough to unwrap the phase
    with a quarter-period margin on either side, coarse enough to survive blur.
    """
    if period_px < 4 or period_px % 4:
        raise ValueError(f"period_px must be a multiple of 4 (>= 4), got {period_px}")
    if steps < 3:
        raise ValueError(f"steps must be >= 3, got {steps}")
    unit = period_px // 4
    x = np.arange(width_px)[None, :].repeat(height_px, 0)
    y = np.arange(height_px)[:, None].repeat(width_px, 1)
    frames = [np.full((height_px, width_px), 255, np.uint8),
              np.zeros((height_px, width_px), np.uint8)]
    names = ["white", "black"]
    bits = (_gray_bits(width_px, unit), _gray_bits(height_px, unit))
    for axis, coord, nb in (("x", x, bits[0]), ("y", y, bits[1])):
        idx = coord // unit
        gray = idx ^ (idx >> 1)
        for b in range(nb - 1, -1, -1):
            on = ((gray >> b) & 1).astype(bool)
            frames += [np.where(on, 255, 0).astype(np.uint8),
                       np.where(on, 0, 255).astype(np.uint8)]
            names += [f"gray_{axis}{b}", f"gray_{axis}{b}_inv"]
    for axis, coord in (("x", x), ("y", y)):
        for k in range(steps):
            ph = 2 * np.pi * coord / period_px - 2 * np.pi * k / steps
            frames.append(np.round(127.5 + 127.0 * np.cos(ph)).astype(np.uint8))
            names.append(f"phase_{axis}{k}")
    return Sequence(frames, names, width_px, height_px, period_px, steps, bits)


@dataclass
class ScreenMap:
    """Per camera pixel: screen ``x``, ``y`` (h, w) float (NaN where invalid), ``valid`` (h, w)
    bool, and the sinusoid ``modulation`` (h, w) in grey levels."""

    x: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    modulation: np.ndarray


def _decode_axis(frames: dict[str, np.ndarray], seq: Sequence, axis: str, nb: int,
                 rng: np.ndarray, min_margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    unit = seq.period_px // 4
    gray = np.zeros(rng.shape, np.int64)
    margin = np.full(rng.shape, np.inf)
    for b in range(nb - 1, -1, -1):
        d = frames[f"gray_{axis}{b}"] - frames[f"gray_{axis}{b}_inv"]
        gray |= (d > 0).astype(np.int64) << b
        if b >= 2:
            # Bits that pick the period must be clear-cut: an error there shifts by whole
            # periods, which the phase cannot notice. Errors in bits 0-1 (stripes finer than a
            # period) shift by a fraction of a period, and the agreement test below sees them.
            margin = np.minimum(margin, np.abs(d) / np.maximum(rng, 1e-9))
    idx = gray.copy()
    shift = gray >> 1
    while np.any(shift):
        idx ^= shift
        shift >>= 1
    coarse = (idx + 0.5) * unit - 0.5  # centre of the stripe, screen px
    s = np.zeros(rng.shape)
    c = np.zeros(rng.shape)
    for k in range(seq.steps):
        a = 2 * np.pi * k / seq.steps
        img = frames[f"phase_{axis}{k}"]
        s += img * np.sin(a)
        c += img * np.cos(a)
    phase = np.arctan2(s, c)  # = 2 pi x / period
    mod = 2.0 * np.hypot(s, c) / seq.steps
    fine = np.mod(phase, 2 * np.pi) / (2 * np.pi) * seq.period_px
    coord = fine + seq.period_px * np.round((coarse - fine) / seq.period_px)
    # The Gray stripe and the phase must agree (within the stripe): else a bit flipped.
    agree = np.abs(coord - coarse) <= 0.5 * unit + 1.0
    return coord, mod, agree & (margin > min_margin)


def decode(images: list[np.ndarray], seq: Sequence, *, min_range: float = 30.0,
           min_modulation: float = 10.0, min_margin: float = 0.1) -> ScreenMap:
    """Decode the camera's frames of ``seq`` (same order) into a :class:`ScreenMap`.

    A pixel is valid when white and black differ by ``min_range`` grey levels, the sinusoids'
    amplitude exceeds ``min_modulation``, every period-picking Gray bit differs from its
    inverse by ``min_margin`` of that range, and Gray code and phase agree.
    """
    if len(images) != len(seq.frames):
        raise ValueError(f"expected {len(seq.frames)} frames of the sequence, got {len(images)}")
    f = {n: np.asarray(im, np.float64) if np.ndim(im) == 2 else
         np.asarray(im, np.float64).mean(axis=2) for n, im in zip(seq.names, images)}
    rng = f["white"] - f["black"]
    ok = rng > min_range
    x, mx, okx = _decode_axis(f, seq, "x", seq.gray_bits[0], rng, min_margin)
    y, my, oky = _decode_axis(f, seq, "y", seq.gray_bits[1], rng, min_margin)
    mod = np.minimum(mx, my)
    valid = (ok & okx & oky & (mod > min_modulation) & (x >= -0.5) & (x <= seq.width_px - 0.5)
             & (y >= -0.5) & (y <= seq.height_px - 0.5))
    return ScreenMap(np.where(valid, x, np.nan), np.where(valid, y, np.nan), valid, mod)


def dense_correspondences(m: ScreenMap, step_px: int = 8, border_px: int = 2
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Camera pixels (N, 2) on a grid and their screen coordinates (N, 2), valid ones only.

    Pixels next to an invalid one are dropped (the screen's edge, a flipped bit).
    """
    v = m.valid.copy()
    for _ in range(border_px):
        v[1:, :] &= v[:-1, :]
        v[:-1, :] &= v[1:, :]
        v[:, 1:] &= v[:, :-1]
        v[:, :-1] &= v[:, 1:]
    ys, xs = np.mgrid[0:v.shape[0]:step_px, 0:v.shape[1]:step_px]
    keep = v[ys, xs]
    cam = np.column_stack([xs[keep], ys[keep]]).astype(np.float64)
    scr = np.column_stack([m.x[ys, xs][keep], m.y[ys, xs][keep]])
    return cam, scr


def screen_map_points(m: ScreenMap, pixel_pitch_m: float, step_px: int = 8
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Object points (N, 3) on the screen plane (the pattern's frame: pixel centre (x, y) at
    ``((x + 0.5) p, (y + 0.5) p, 0)``) and their camera pixels (N, 2), for calibration."""
    cam, scr = dense_correspondences(m, step_px)
    obj = np.column_stack([(scr + 0.5) * pixel_pitch_m, np.zeros(len(scr))])
    return obj, cam
