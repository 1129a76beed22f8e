"""Multi-view tracks: pairwise matches joined into one id per scene point (graph components).

A track that would hold two different keypoints of one camera is a contradiction (a wrong match
somewhere along it) and is dropped whole.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

__all__ = ["Tracks", "build_tracks", "normalise"]


@dataclass
class Tracks:
    """Observations of scene points: ``cam[m]`` saw track ``track[m]`` at ``xy_px[m]``.

    ``xy_n`` are the undistorted normalised coordinates (``K^-1 x``); ``focal_px`` (C,) the
    cameras' mean focal lengths, used to state residuals in pixels.
    """

    cameras: list[str]
    cam: np.ndarray      # (M,) int
    track: np.ndarray    # (M,) int
    xy_px: np.ndarray    # (M, 2)
    xy_n: np.ndarray     # (M, 2)
    focal_px: np.ndarray  # (C,)
    n_tracks: int
    kp: np.ndarray | None = None  # (M,) keypoint index in its camera's features, if any

    def views_of(self, cams: list[int]) -> np.ndarray:
        """(n_tracks,) number of the given cameras seeing each track."""
        sel = np.isin(self.cam, cams)
        return np.bincount(self.track[sel], minlength=self.n_tracks)

    def subset(self, mask: np.ndarray) -> Tracks:
        return Tracks(self.cameras, self.cam[mask], self.track[mask], self.xy_px[mask],
                      self.xy_n[mask], self.focal_px, self.n_tracks,
                      None if self.kp is None else self.kp[mask])


def normalise(xy_px: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Undistorted normalised coordinates (N, 2) of pixel positions (N, 2)."""
    if len(xy_px) == 0:
        return np.zeros((0, 2))
    pts = np.asarray(xy_px, np.float64).reshape(-1, 1, 2)
    return cv2.undistortPoints(pts, K, np.asarray(dist, np.float64)).reshape(-1, 2)


def build_tracks(
    cameras: list[str], keypoints_px: list[np.ndarray], matches: dict[tuple[int, int], np.ndarray],
    Ks: list[np.ndarray], dists: list[np.ndarray],
) -> Tracks:
    """Join pairwise matches into tracks.

    Parameters
    ----------
    cameras : camera names, index order.
    keypoints_px : per camera (N_c, 2) keypoint positions.
    matches : ``(a, b) -> (n, 2)`` int array of keypoint index pairs (a's index, b's index).
    Ks, dists : per camera intrinsics.
    """
    offsets = np.concatenate([[0], np.cumsum([len(k) for k in keypoints_px])]).astype(int)
    n = int(offsets[-1])
    pairs = [np.stack([offsets[a] + m[:, 0], offsets[b] + m[:, 1]], 1)
             for (a, b), m in matches.items() if len(m)]
    edges = np.concatenate(pairs) if pairs else np.zeros((0, 2), int)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    nodes = np.unique(edges.ravel())
    roots = label[nodes]
    cam_of = np.searchsorted(offsets, nodes, side="right") - 1
    # Drop tracks holding two keypoints of one camera.
    key = roots * len(cameras) + cam_of
    uniq, cnt = np.unique(key, return_counts=True)
    bad_roots = np.unique(uniq[cnt > 1] // len(cameras))
    ok = ~np.isin(roots, bad_roots)
    nodes, roots, cam_of = nodes[ok], roots[ok], cam_of[ok]
    _, track = np.unique(roots, return_inverse=True)
    xy_px = np.zeros((len(nodes), 2))
    xy_n = np.zeros((len(nodes), 2))
    kp = nodes - offsets[cam_of]
    for c in range(len(cameras)):
        sel = cam_of == c
        xy_px[sel] = keypoints_px[c][kp[sel]]
        xy_n[sel] = normalise(xy_px[sel], Ks[c], dists[c])
    focal = np.array([(K[0, 0] + K[1, 1]) / 2 for K in Ks])
    n_tracks = int(track.max()) + 1 if len(track) else 0
    return Tracks(list(cameras), cam_of.astype(int), track.astype(int), xy_px, xy_n, focal,
                  n_tracks, kp.astype(int))
