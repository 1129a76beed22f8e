"""Gray code + phase shift: a dense, exact camera-pixel -> screen-pixel map."""

from __future__ import annotations

import numpy as np
import pytest
from intrinsics_helpers import K_TRUE, plane_homography, plane_poses, warp_view

from calibrate.structured_light import (
    decode,
    dense_correspondences,
    make_sequence,
    screen_map_points,
)

W, H = 256, 160
PITCH = 1.0e-3


@pytest.fixture(scope="module")
def captured():
    K = K_TRUE.copy()
    K[:2] *= 0.5
    seq = make_sequence(W, H, period_px=16, steps=6)
    R, t = plane_poses(1, (W * PITCH, H * PITCH), K, (320, 240), seed=1,
                       depth_m=(0.35, 0.35), max_tilt_deg=30)[0]
    Hm = plane_homography(K, R, t, PITCH)
    rng = np.random.default_rng(0)
    # A real screen is not linear: gamma 2.2, plus sensor noise.
    imgs = []
    for f in seq.frames:
        lin = 255.0 * (f / 255.0) ** 2.2
        v = warp_view(lin.astype(np.float32), Hm, (320, 240)) + rng.normal(0, 1.0, (240, 320))
        imgs.append(v)
    return seq, imgs, Hm


def _screen_to_image(Hm, xy):
    X = np.column_stack([xy, np.ones(len(xy))]) @ Hm.T
    return X[:, :2] / X[:, 2:]


def test_sequence_layout():
    seq = make_sequence(W, H, period_px=16, steps=6)
    assert seq.gray_bits == (6, 6)  # 256 / 4 = 64 stripes, 160 / 4 = 40
    assert len(seq.frames) == 2 + 2 * (6 + 6) + 2 * 6 == len(seq.names)
    assert all(f.shape == (H, W) and f.dtype == np.uint8 for f in seq.frames)
    with pytest.raises(ValueError):
        make_sequence(W, H, period_px=10)


def test_decoded_map_is_exact_to_a_fraction_of_a_pixel(captured):
    seq, imgs, Hm = captured
    m = decode(imgs, seq)
    cam, scr = dense_correspondences(m, step_px=4)
    assert len(cam) > 600
    e = np.linalg.norm(_screen_to_image(Hm, scr) - cam, axis=1)
    assert np.sqrt((e**2).mean()) < 0.03 and e.max() < 0.15
    # Pixels that do not see the screen are invalid, not guessed.
    ys, xs = np.nonzero(m.valid)
    seen = _screen_to_image(np.linalg.inv(Hm), np.column_stack([xs, ys]).astype(float))
    assert seen.min(0).min() > -3 and np.all(seen.max(0) < [W + 2, H + 2])
    assert m.valid.mean() > 0.2


def test_an_occluded_bit_invalidates_instead_of_lying(captured):
    seq, imgs, Hm = captured
    bad = [im.copy() for im in imgs]
    # A hand (or a reflection) over part of the screen during one Gray-code pair.
    for name in ("gray_x3", "gray_x3_inv"):
        bad[seq.names.index(name)][100:140, 140:180] = 200.0
    m = decode(bad, seq)
    cam, scr = dense_correspondences(m, step_px=1, border_px=1)
    e = np.linalg.norm(_screen_to_image(Hm, scr) - cam, axis=1)
    assert e.max() < 0.5
    assert not m.valid[100:140, 140:180].any()
    with pytest.raises(ValueError, match="frames"):
        decode(imgs[:-1], seq)


def test_screen_map_points_are_plane_points(captured):
    seq, imgs, Hm = captured
    obj, cam = screen_map_points(decode(imgs, seq), PITCH, step_px=6)
    assert obj.shape[1] == 3 and np.all(obj[:, 2] == 0) and len(obj) == len(cam) > 300
    e = np.linalg.norm(_screen_to_image(Hm, obj[:, :2] / PITCH - 0.5) - cam, axis=1)
    assert e.max() < 0.15
