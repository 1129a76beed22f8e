"""The camera model of the simulated world is OpenCV's, exactly (forward and inverse)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from world_helpers import DIST_SMALL, K_SMALL, SIZE_SMALL, blob_centroids, nearest

from mocks.world.optics import distort, distort_jacobian, pixel_grid, undistort_pixels
from mocks.world.render import Sphere, camera_rays, project_points, render_primitives


@pytest.mark.parametrize("n", [4, 5, 8, 12])
def test_project_points_equals_opencv(n: int) -> None:
    rng = np.random.default_rng(n)
    dist = rng.normal(0, 0.05, n)
    X = rng.uniform(-1, 1, (200, 3)) + np.array([0, 0, 3])
    rvec, tvec = rng.normal(0, 0.2, 3), rng.normal(0, 0.2, 3)
    ours = project_points(X, cv2.Rodrigues(rvec)[0], tvec, K_SMALL, dist)
    theirs = cv2.projectPoints(X, rvec, tvec, K_SMALL, dist)[0].reshape(-1, 2)
    assert np.abs(ours - theirs).max() < 1e-9


def test_skew_is_ignored_like_opencv() -> None:
    K = K_SMALL.copy()
    K[0, 1] = 3.0
    X = np.array([[0.3, -0.2, 2.0], [-0.4, 0.1, 1.5]])
    ours = project_points(X, np.eye(3), np.zeros(3), K, DIST_SMALL)
    theirs = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, DIST_SMALL)[0].reshape(-1, 2)
    assert np.abs(ours - theirs).max() < 1e-9


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    d = rng.normal(0, 0.1, 12)
    xy = rng.uniform(-0.6, 0.6, (100, 2))
    f, (a, b, c, e) = distort_jacobian(xy, d)
    h = 1e-6
    ex, ey = np.array([h, 0]), np.array([0, h])
    jx = (distort(xy + ex, d) - distort(xy - ex, d)) / (2 * h)
    jy = (distort(xy + ey, d) - distort(xy - ey, d)) / (2 * h)
    assert np.abs(f - distort(xy, d)).max() == 0
    for got, want in ((a, jx[:, 0]), (b, jy[:, 0]), (c, jx[:, 1]), (e, jy[:, 1])):
        assert np.abs(got - want).max() < 1e-7


def test_every_pixel_ray_reprojects_onto_its_pixel() -> None:
    uv = pixel_grid(SIZE_SMALL, 2).reshape(-1, 2)
    xy, valid = undistort_pixels(uv, K_SMALL, DIST_SMALL)
    assert valid.all()
    back = cv2.projectPoints(np.c_[xy, np.ones(len(xy))], np.zeros(3), np.zeros(3), K_SMALL,
                             DIST_SMALL)[0].reshape(-1, 2)
    assert np.abs(back - uv).max() < 1e-6


def test_rays_beyond_the_fold_of_the_lens_are_invalid() -> None:
    # k1 = -0.9: the radial map r (1 - 0.9 r^2) folds back at r = 0.61; image corners at
    # r ~ 0.77 have no inverse (a real lens shows nothing there).
    dist = np.array([-0.9, 0.0, 0.0, 0.0, 0.0])
    uv = np.array([[161.3, 119.6], [0.0, 0.0], [319.0, 239.0]])
    _, valid = undistort_pixels(uv, K_SMALL, dist)
    assert valid.tolist() == [True, False, False]
    rays = camera_rays(K_SMALL, dist, SIZE_SMALL, 1)
    assert 0.5 < rays.valid.mean() < 1.0


def test_rendered_dots_land_on_projected_points() -> None:
    # Spheres of ~4 px radius at known 3-D points, seen through a distorted camera with an
    # arbitrary pose; their rendered centroids must sit within 0.05 px of cv2.projectPoints.
    rng = np.random.default_rng(3)
    w, h = SIZE_SMALL
    R = cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0]
    t = np.array([0.1, 0.2, 0.3])
    gu, gv = np.meshgrid(np.linspace(16, w - 16, 6), np.linspace(16, h - 16, 4))
    uv = np.c_[gu.ravel(), gv.ravel()] + rng.uniform(-4, 4, (gu.size, 2))
    z = rng.uniform(2, 4, len(uv))
    xy, _ = undistort_pixels(uv, K_SMALL, DIST_SMALL)
    X = (np.c_[xy * z[:, None], z] - t) @ R               # world points
    prims = [Sphere(x, 4.0 * zz / K_SMALL[0, 0], emissive=True) for x, zz in zip(X, z)]
    img = render_primitives(prims, R, t, K_SMALL, DIST_SMALL, SIZE_SMALL, supersample=4,
                            channels=1)
    found = blob_centroids(img)
    want = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K_SMALL, DIST_SMALL)[0].reshape(-1, 2)
    assert len(found) == len(want)
    err = nearest(want, found)
    assert err.max() < 0.05, err
