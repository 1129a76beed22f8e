"""Relocalize a camera against a map of 3-D scene points (after its head moved).

The map is the bundle-adjusted points of the extrinsics, each with the SIFT descriptor of one
of its observations. A new frame's SIFT keypoints are matched to the map (ratio test), the pose
is found by RANSAC PnP and refined by Levenberg-Marquardt on the inliers. This is how the rig
checks, from images alone, that a head went where its kinematics say.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from drivers.errors import CalibrationError

__all__ = ["PointMap", "build_map", "densify", "relocalize"]


@dataclass
class PointMap:
    """``xyz_world`` (P, 3) metres; ``desc`` (P, 128) float32 SIFT descriptors."""

    xyz_world: np.ndarray
    desc: np.ndarray

    def save(self, path) -> None:
        np.savez_compressed(path, xyz_world=self.xyz_world, desc=self.desc.astype(np.float32))

    @classmethod
    def load(cls, path) -> PointMap:
        with np.load(path) as z:
            return cls(z["xyz_world"], z["desc"])


def _sift(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    kps, desc = cv2.SIFT_create(nfeatures=4000).detectAndCompute(grey, None)
    xy = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
    return xy, (desc if desc is not None else np.zeros((0, 128), np.float32))


def build_map(xyz_world: np.ndarray, views: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
              *, max_px: float = 1.0) -> PointMap:
    """Attach descriptors to points.

    Parameters
    ----------
    xyz_world : (P, 3) points.
    views : per image ``(image, point_index (M,), xy_px (M,))``: where points were observed.
    max_px : a keypoint within this distance of an observation describes that point.
    """
    xyz_world = np.asarray(xyz_world, float).reshape(-1, 3)
    desc = np.zeros((len(xyz_world), 128), np.float32)
    have = np.zeros(len(xyz_world), bool)
    for image, idx, xy_obs in views:
        if len(idx) == 0:
            continue
        kp_xy, kp_desc = _sift(image)
        if len(kp_xy) == 0:
            continue
        d, j = cKDTree(kp_xy).query(np.asarray(xy_obs, float).reshape(-1, 2),
                                    distance_upper_bound=max_px)
        ok = np.isfinite(d) & ~have[idx]
        desc[idx[ok]] = kp_desc[j[ok]]
        have[idx[ok]] = True
    return PointMap(xyz_world[have], desc[have])


def densify(images: dict[str, np.ndarray], poses: dict[str, tuple[np.ndarray, np.ndarray]],
            intrinsics: dict[str, tuple[np.ndarray, np.ndarray]], pairs: list[tuple[str, str]],
            *, ratio: float = 0.75, max_px: float = 0.7) -> PointMap:
    """More map points: SIFT matches of each camera pair, triangulated with the known poses.

    ``poses``: camera -> world-to-camera (R (3, 3), t (3,)); ``intrinsics``: camera -> (K, dist).
    A match is kept when both reprojections fall within ``max_px`` and the point is in front of
    both cameras; it enters the map once per camera, with that camera's descriptor, so either
    viewpoint matches it.
    """
    feats = {n: _sift(images[n]) for n in {c for pair in pairs for c in pair}}
    matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    xyz, desc = [], []
    for a, b in pairs:
        (xa, da), (xb, db) = feats[a], feats[b]
        if len(xa) < 8 or len(xb) < 8:
            continue
        knn = matcher.knnMatch(np.ascontiguousarray(da, np.float32),
                               np.ascontiguousarray(db, np.float32), k=2)
        m = np.array([(p[0].queryIdx, p[0].trainIdx) for p in knn
                      if len(p) == 2 and p[0].distance < ratio * p[1].distance]).reshape(-1, 2)
        if len(m) < 8:
            continue
        Ka, dsa = intrinsics[a]
        Kb, dsb = intrinsics[b]
        na = cv2.undistortPoints(xa[m[:, 0]].reshape(-1, 1, 2), Ka, dsa).reshape(-1, 2)
        nb = cv2.undistortPoints(xb[m[:, 1]].reshape(-1, 1, 2), Kb, dsb).reshape(-1, 2)
        Pa = np.hstack([poses[a][0], poses[a][1].reshape(3, 1)])
        Pb = np.hstack([poses[b][0], poses[b][1].reshape(3, 1)])
        X = cv2.triangulatePoints(Pa, Pb, na.T, nb.T)
        X = (X[:3] / X[3]).T
        ok = np.ones(len(X), bool)
        for (R, t), (K, d), xy in ((poses[a], intrinsics[a], xa[m[:, 0]]),
                                   (poses[b], intrinsics[b], xb[m[:, 1]])):
            ok &= (X @ R.T + t)[:, 2] > 0
            proj, _ = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K, d)
            ok &= np.linalg.norm(proj.reshape(-1, 2) - xy, axis=1) < max_px
        xyz += [X[ok], X[ok]]
        desc += [da[m[ok, 0]], db[m[ok, 1]]]
    if not xyz:
        return PointMap(np.zeros((0, 3)), np.zeros((0, 128), np.float32))
    return PointMap(np.concatenate(xyz), np.concatenate(desc).astype(np.float32))


def relocalize(image: np.ndarray, K: np.ndarray, dist: np.ndarray, pmap: PointMap, *,
               ratio: float = 0.8, ransac_px: float = 2.0, min_inliers: int = 20
               ) -> tuple[np.ndarray, np.ndarray, dict]:
    """World-to-camera ``(R (3, 3), t (3,))`` of ``image`` against ``pmap``, and statistics
    (``inliers``, ``matches``, ``rms_px``)."""
    xy, desc = _sift(image)
    if len(xy) < min_inliers or len(pmap.desc) < min_inliers:
        raise CalibrationError(f"too few features to relocalize ({len(xy)} in the image, "
                               f"{len(pmap.desc)} in the map)")
    matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    pairs = matcher.knnMatch(np.ascontiguousarray(desc, np.float32),
                             np.ascontiguousarray(pmap.desc, np.float32), k=2)
    good = [(m.queryIdx, m.trainIdx) for m, n in (p for p in pairs if len(p) == 2)
            if m.distance < ratio * n.distance]
    if len(good) < min_inliers:
        raise CalibrationError(f"only {len(good)} map matches (need {min_inliers})")
    qi, ti = np.array(good).T
    obj, img = pmap.xyz_world[ti], xy[qi]
    dist = np.asarray(dist, np.float64)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, K, dist, reprojectionError=ransac_px,
                                             iterationsCount=2000, confidence=0.9999,
                                             flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < min_inliers:
        raise CalibrationError(f"PnP found {0 if inl is None else len(inl)} inliers "
                               f"(need {min_inliers})")
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, dist, rvec, tvec,
                                      (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50,
                                       1e-12))
    proj, _ = cv2.projectPoints(obj[inl], rvec, tvec, K, dist)
    err = np.linalg.norm(proj.reshape(-1, 2) - img[inl], axis=1)
    # Second pass: all matches consistent with the refined pose, refined again.
    proj_all, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    keep = np.linalg.norm(proj_all.reshape(-1, 2) - img, axis=1) < ransac_px
    if keep.sum() >= min_inliers:
        rvec, tvec = cv2.solvePnPRefineLM(obj[keep], img[keep], K, dist, rvec, tvec)
        proj, _ = cv2.projectPoints(obj[keep], rvec, tvec, K, dist)
        err = np.linalg.norm(proj.reshape(-1, 2) - img[keep], axis=1)
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.ravel(), {"matches": len(good), "inliers": len(err),
                             "rms_px": float(np.sqrt(np.mean(err ** 2)))}
