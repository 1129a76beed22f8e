"""Axis-aligned box obstacles: which points are inside one, which lines of sight they block.

The paper (Hörster & Lienhart §3.1) ignores occlusion; a room with furniture is not convex, so a
point counts for a camera only when the open segment from the camera centre to the point misses
the interior of every box. Touching a face, an edge or a corner does not block (a point lying on
a table top is visible from above), and a point strictly inside a box is left out of the total.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["boxes_array", "inside_any", "line_of_sight"]

Box = tuple[np.ndarray, np.ndarray]


def boxes_array(boxes: Sequence[Box]) -> tuple[np.ndarray, np.ndarray]:
    """(B, 3) minima and (B, 3) maxima of ``boxes`` (a list of (min, max) pairs)."""
    if not boxes:
        return np.zeros((0, 3)), np.zeros((0, 3))
    lo = np.array([np.asarray(b[0], dtype=float) for b in boxes]).reshape(-1, 3)
    hi = np.array([np.asarray(b[1], dtype=float) for b in boxes]).reshape(-1, 3)
    return lo, hi


def inside_any(points: np.ndarray, boxes: Sequence[Box]) -> np.ndarray:
    """(P,) bool: the point is strictly inside at least one box.

    Parameters
    ----------
    points : (P, 3) world points.
    boxes : (min (3,), max (3,)) pairs.
    """
    pts = np.asarray(points, dtype=float)
    out = np.zeros(pts.shape[0], dtype=bool)
    lo, hi = boxes_array(boxes)
    for b in range(lo.shape[0]):
        out |= np.all((pts > lo[b]) & (pts < hi[b]), axis=1)
    return out


def line_of_sight(origin: np.ndarray, points: np.ndarray, boxes: Sequence[Box],
                  chunk: int = 65536) -> np.ndarray:
    """(P,) bool: the open segment ``origin`` -> point misses the interior of every box.

    The slab test, vectorised over points (and boxes within a chunk of points): along the
    segment ``origin + t d``, t in (0, 1), each axis k keeps t inside the open interval where
    ``min_k < x_k(t) < max_k``; the segment crosses the box iff the intersection of the three
    intervals with (0, 1) is not empty.

    Parameters
    ----------
    origin : (3,) camera centre, world.
    points : (P, 3) world points.
    boxes : (min (3,), max (3,)) pairs.
    """
    pts = np.asarray(points, dtype=float)
    c = np.asarray(origin, dtype=float).reshape(3)
    lo, hi = boxes_array(boxes)
    clear = np.ones(pts.shape[0], dtype=bool)
    if lo.shape[0] == 0:
        return clear
    # Boxes the camera sits strictly inside block everything; boxes fully behind no point
    # are not worth skipping here (the test is cheap).
    step = max(1, chunk // max(1, lo.shape[0]))
    for s in range(0, pts.shape[0], step):
        d = pts[s:s + step] - c                                   # (p, 3)
        t_in = np.zeros((d.shape[0], lo.shape[0]))
        t_out = np.ones((d.shape[0], lo.shape[0]))
        for k in range(3):
            dk = d[:, k:k + 1]                                    # (p, 1)
            moving = dk != 0
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (lo[None, :, k] - c[k]) / dk                 # (p, B)
                t2 = (hi[None, :, k] - c[k]) / dk
            a = np.where(moving, np.minimum(t1, t2), -np.inf)
            b = np.where(moving, np.maximum(t1, t2), np.inf)
            # A segment parallel to the slab is inside it for all t or for none.
            still_in = (lo[None, :, k] < c[k]) & (c[k] < hi[None, :, k])
            a = np.where(~moving & ~still_in, np.inf, a)
            b = np.where(~moving & ~still_in, -np.inf, b)
            np.maximum(t_in, a, out=t_in)
            np.minimum(t_out, b, out=t_out)
        clear[s:s + step] = ~np.any(t_in < t_out, axis=1)
    return clear
