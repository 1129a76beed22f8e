"""The rays of a camera: every sample of the supersampled pixel grid, undistorted exactly
(:func:`mocks.world.optics.undistort_pixels`), grouped in tiles for culling, cached."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from mocks.world.optics import check_dist, pixel_grid, undistort_pixels

__all__ = ["TILE_PX", "Rays", "camera_rays"]

TILE_PX = 16   # rays are grouped in square tiles so primitives can be culled per tile


@dataclass(frozen=True)
class Rays:
    """The rays of one camera, grouped in tiles of ``TILE_PX`` pixels (all samples inside).

    Attributes
    ----------
    d_soa : (3, N) unit directions in the camera frame, tile-major order, one contiguous row
        per component (fast scaled sums; numpy's small (N, 3) @ (3, 3) products are slow).
    valid : (N,) bool, False where the lens model has no exact inverse.
    omega : (N,) angular size of a sample (rad), for texture filtering.
    order : (N,) index of each ray in the row-major (h*s, w*s) sample grid.
    starts : (T + 1,) the tile ``k`` holds rays ``starts[k]:starts[k + 1]``.
    axis : (T, 3) unit axis of each tile's bounding cone; half_angle : (T,) its half angle.
    """

    d_soa: np.ndarray
    valid: np.ndarray
    omega: np.ndarray
    order: np.ndarray
    starts: np.ndarray
    axis: np.ndarray
    half_angle: np.ndarray


@functools.lru_cache(maxsize=8)   # a 1280x720 camera at 3x3 samples holds ~350 MB
def _rays_cached(key: tuple) -> Rays:
    K = np.array(key[0]).reshape(3, 3)
    dist = np.array(key[1])
    (w, h), s = key[2], key[3]
    uv = pixel_grid((w, h), s).reshape(-1, 2)
    xy, valid = undistort_pixels(uv, K, dist)
    d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # Angular size of one sample: the larger of the distances to the next sample on each axis.
    grid = d.reshape(h * s, w * s, 3)
    gx = np.linalg.norm(np.gradient(grid, axis=1), axis=2)
    gy = np.linalg.norm(np.gradient(grid, axis=0), axis=2)
    omega = np.maximum(gx, gy).reshape(-1)
    # Tile-major order: sort samples by (tile row, tile column).
    ts = TILE_PX * s
    rr, cc = np.divmod(np.arange(h * s * w * s), w * s)
    ntx = -(-w * s // ts)
    tile = (rr // ts) * ntx + cc // ts
    order = np.argsort(tile, kind="stable")
    counts = np.bincount(tile, minlength=int(tile.max()) + 1)
    starts = np.concatenate([[0], np.cumsum(counts)])
    d, valid, omega = d[order], valid[order], omega[order]
    axis = np.add.reduceat(d, starts[:-1], axis=0)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    cosang = np.einsum("ij,ij->i", d, np.repeat(axis, counts, axis=0))
    half = np.arccos(np.clip(np.minimum.reduceat(cosang, starts[:-1]), -1, 1))
    rays = Rays(np.ascontiguousarray(d.T), valid, omega, order, starts, axis,
                half + omega.max())
    for arr in (rays.d_soa, valid, omega, order, starts, axis):
        arr.setflags(write=False)
    return rays


def camera_rays(
    K: np.ndarray, dist: np.ndarray | list | None, image_size: tuple[int, int],
    supersample: int = 1,
) -> Rays:
    """The rays of every sample of the supersampled pixel grid (cached per camera)."""
    key = (tuple(np.asarray(K, float).ravel().tolist()), tuple(check_dist(dist).tolist()),
           (int(image_size[0]), int(image_size[1])), int(supersample))
    return _rays_cached(key)
