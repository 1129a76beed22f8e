"""Rendering a flat texture: orientation convention, anti-aliasing, and OpenCV's own
calibration recovering the true intrinsics from rendered chessboards."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from world_helpers import DIST_SMALL, K_SMALL, SIZE_SMALL, blob_centroids

from mocks.world.render import Mip, render_plane_view
from mocks.world.textures import chessboard_image


def test_texture_pixel_centres_follow_the_documented_plane_frame() -> None:
    # White 2x2 texel block at rows 10-11, columns 40-41: its centre is plane point
    # (41 p, 11 p, 0) (pixel (i, j) centred at ((j + 0.5) p, (i + 0.5) p)).
    p = 0.004
    tex = np.zeros((48, 64), np.uint8)
    tex[10:12, 40:42] = 255
    R = cv2.Rodrigues(np.array([0.2, -0.3, 0.1]))[0]
    t = np.array([-0.12, -0.1, 0.6])
    img = render_plane_view(tex, p, R, t, K_SMALL, DIST_SMALL, SIZE_SMALL, supersample=4)
    (c,) = blob_centroids(img, threshold=0)
    want = cv2.projectPoints(np.array([[41 * p, 11 * p, 0.0]]), cv2.Rodrigues(R)[0], t,
                             K_SMALL, DIST_SMALL)[0].reshape(2)
    assert np.linalg.norm(c - want) < 0.05


def test_colour_texture_keeps_bgr_channels_and_background() -> None:
    tex = np.zeros((20, 20, 3), np.uint8)
    tex[..., 2] = 200   # red in BGR
    img = render_plane_view(tex, 0.01, np.eye(3), np.array([-0.1, -0.1, 0.5]), K_SMALL,
                            np.zeros(5), SIZE_SMALL, background=(10, 20, 30), supersample=1)
    assert img.shape == (SIZE_SMALL[1], SIZE_SMALL[0], 3)
    centre = img[int(K_SMALL[1, 2]), int(K_SMALL[0, 2])]
    assert centre.tolist() == [0, 0, 200]
    assert img[2, 2].tolist() == [10, 20, 30]


def _stripes_view() -> np.ndarray:
    # One-texel stripes seen from far away: each image pixel covers ~6 texels.
    tex = np.zeros((600, 600), np.uint8)
    tex[:, ::2] = 255
    p = 0.0005
    t = np.array([-0.15, -0.15, 1.0])
    img = render_plane_view(tex, p, np.eye(3), t, K_SMALL, np.zeros(5), SIZE_SMALL,
                            supersample=1)
    u0, v0 = K_SMALL[0, 2], K_SMALL[1, 2]
    return img[int(v0) - 20:int(v0) + 20, int(u0) - 20:int(u0) + 20].astype(float)


def test_minified_texture_does_not_alias() -> None:
    patch = _stripes_view()
    assert abs(patch.mean() - 127.5) < 3
    assert patch.std() < 3


def test_the_aliasing_check_fails_without_mip_mapping(monkeypatch: pytest.MonkeyPatch) -> None:
    # The same view with the pyramid switched off (level 0 only) aliases: the check above
    # would catch a renderer that forgot to filter.
    original = Mip.sample
    monkeypatch.setattr(Mip, "sample", lambda self, c, r, lod: original(self, c, r, 0 * lod))
    assert _stripes_view().std() > 20


def _board_views(n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    views = []
    while len(views) < n:
        rvec = rng.normal(0, 0.35, 3)
        t = np.array([rng.uniform(-0.16, -0.06), rng.uniform(-0.12, -0.05),
                      rng.uniform(0.45, 0.65)])
        views.append((cv2.Rodrigues(rvec)[0], t))
    return views


def test_opencv_calibration_recovers_true_intrinsics() -> None:
    inner, sq, p = (8, 5), 20, 0.0012     # 24 mm squares, 240 x 168 mm board
    tex = chessboard_image(*inner, sq)
    obj = np.array([[(c + 2) * sq * p, (r + 2) * sq * p, 0] for r in range(inner[1])
                    for c in range(inner[0])], np.float32)
    rng = np.random.default_rng(7)
    objs, imgs = [], []
    for R, t in _board_views(14, rng):
        img = render_plane_view(tex, p, R, t, K_SMALL, DIST_SMALL, SIZE_SMALL, supersample=3,
                                noise_std=1.5, blur_px=0.7, background=90,
                                seed=len(objs))
        ok, corners = cv2.findChessboardCorners(img, inner)
        if not ok:
            continue
        corners = cv2.cornerSubPix(img, corners, (4, 4), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4))
        objs.append(obj)
        imgs.append(corners)
    assert len(objs) >= 10
    rms, K, dist, _, _, std, _, _ = cv2.calibrateCameraExtended(
        objs, imgs, SIZE_SMALL, None, None)
    std = std.ravel()
    assert rms < 0.2
    got = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist.ravel()[:5]])
    true = np.array([K_SMALL[0, 0], K_SMALL[1, 1], K_SMALL[0, 2], K_SMALL[1, 2], *DIST_SMALL])
    # Within 4 standard deviations that OpenCV derives from the corner noise (plus 1e-4 for
    # the parameters whose std is tiny).
    print("calibration error / std:", np.round((got - true) / std[:9], 2), "rms", rms)
    assert np.all(np.abs(got - true) < 4 * std[:9] + 1e-4), (got - true, std[:9])
    assert abs(K[0, 0] - K_SMALL[0, 0]) / K_SMALL[0, 0] < 0.01


def _face_rects(lo: np.ndarray, hi: np.ndarray) -> list:
    from mocks.world.render import Rect

    # One flat colour per face, slab order x-lo, x-hi, y-lo, y-hi, z-lo, z-hi.
    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255),
               (0, 255, 255)]
    ex, ey, ez = hi - lo
    geo = [([lo[0], lo[1], lo[2]], (0, 1, 0), (0, 0, 1), (ey, ez)),
           ([hi[0], lo[1], lo[2]], (0, 1, 0), (0, 0, 1), (ey, ez)),
           ([lo[0], lo[1], lo[2]], (1, 0, 0), (0, 0, 1), (ex, ez)),
           ([lo[0], hi[1], lo[2]], (1, 0, 0), (0, 0, 1), (ex, ez)),
           ([lo[0], lo[1], lo[2]], (1, 0, 0), (0, 1, 0), (ex, ey)),
           ([lo[0], lo[1], hi[2]], (1, 0, 0), (0, 1, 0), (ex, ey))]
    return [Rect(o, u, v, s, texture=Mip(np.full((2, 2, 3), c, np.uint8)), texel_m=s[0] / 2)
            for (o, u, v, s), c in zip(geo, colours)]


def test_box_slab_test_shows_the_right_face_from_outside_and_inside() -> None:
    from drivers.kinematics import HeadKinematics
    from mocks.world.render import Box, render_primitives

    lo, hi = np.array([2.0, -0.5, 0.0]), np.array([3.0, 0.5, 1.0])
    box = Box(lo, hi, _face_rects(lo, hi))
    # A camera at the origin, 0.5 m up, looking along +x: it sees the x-lo face (red).
    R, t = HeadKinematics.ideal((0.0, 0.0, 0.5)).rt_cam_world(0.0, 0.0)
    img = render_primitives([box], R, t, K_SMALL, np.zeros(5), SIZE_SMALL, supersample=1,
                            background=(9, 9, 9))
    u, v = (round(x) for x in cv2.projectPoints(np.array([[2.0, 0.0, 0.5]]),
                                                cv2.Rodrigues(R)[0], t, K_SMALL,
                                                np.zeros(5))[0].ravel())
    assert img[v, u].tolist() == [255, 0, 0]
    assert img[v, 2].tolist() == [9, 9, 9]           # beside the box: nothing
    # Looking down at it from above-left: the top (z-hi) face.
    R2, t2 = HeadKinematics.ideal((2.5, 0.0, 3.0)).rt_cam_world(0.0, np.pi / 2)
    img2 = render_primitives([box], R2, t2, K_SMALL, np.zeros(5), SIZE_SMALL, supersample=1)
    assert img2[round(K_SMALL[1, 2]), round(K_SMALL[0, 2])].tolist() == [0, 255, 255]
    # From inside a room-like box the camera sees the face where its rays leave: x-hi.
    room = Box(lo - [3, 0, 0], hi, _face_rects(lo - [3, 0, 0], hi), inside=True)
    img3 = render_primitives([room], R, t, K_SMALL, np.zeros(5), SIZE_SMALL, supersample=1)
    assert img3[round(K_SMALL[1, 2]), round(K_SMALL[0, 2])].tolist() == [0, 255, 0]


def test_sensor_exposure_noise_and_blur_do_what_they_say() -> None:
    tex = np.full((40, 40), 100, np.uint8)
    args = (tex, 0.01, np.eye(3), np.array([-0.2, -0.2, 0.4]), K_SMALL, np.zeros(5),
            SIZE_SMALL)
    ideal = render_plane_view(*args, supersample=1)
    centre = (slice(100, 140), slice(140, 180))
    assert np.all(ideal[centre] == 100)
    assert np.all(render_plane_view(*args, supersample=1, exposure=1.5)[centre] == 150)
    noisy = render_plane_view(*args, supersample=1, noise_std=4.0, seed=1)[centre]
    assert abs(noisy.astype(float).std() - 4.0) < 0.4 and abs(noisy.mean() - 100) < 0.5
    assert not np.array_equal(noisy, render_plane_view(*args, supersample=1, noise_std=4.0,
                                                       seed=2)[centre])
    # Blur spreads the plane's edge over more pixels.
    row = int(K_SMALL[1, 2])
    sharp = np.count_nonzero(np.diff(ideal[row].astype(int)))
    soft = np.count_nonzero(np.diff(render_plane_view(*args, supersample=1,
                                                      blur_px=2.0)[row].astype(int)))
    assert soft > sharp + 4
