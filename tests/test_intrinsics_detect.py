"""Pattern generation, feature database, detection and sub-pixel refinement."""

from __future__ import annotations

import json

import numpy as np
import pytest
from intrinsics_helpers import (
    DIST_TRUE,
    IMAGE_SIZE,
    K_TRUE,
    plane_homography,
    plane_poses,
    project,
    render,
    warp_view,
)

from calibrate.pattern import (
    DB_FILE,
    generate_pattern,
    load_db,
    read_pattern,
    write_pattern,
)
from calibrate.pattern_features import PatternDetector
from calibrate.refine import PatternPyramid, refine_points
from drivers.errors import FormatError, UsageError

PITCH_M = 0.3e-3


@pytest.fixture(scope="module")
def pattern_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("pattern")
    write_pattern(d, generate_pattern(1024, 640, PITCH_M * 1e3, seed=4))
    return d


@pytest.fixture(scope="module")
def detector(pattern_dir):
    return PatternDetector(read_pattern(pattern_dir))


def _view(pattern, seed, **kw):
    size = (pattern.size_px[0] * PITCH_M, pattern.size_px[1] * PITCH_M)
    R, t = plane_poses(1, size, K_TRUE, IMAGE_SIZE, seed=seed, **kw)[0]
    H = plane_homography(K_TRUE, R, t, PITCH_M)
    return warp_view(pattern.image, H, IMAGE_SIZE), H, R, t


def _truth(H, pxy):
    X = np.column_stack([pxy, np.ones(len(pxy))]) @ H.T
    return X[:, :2] / X[:, 2:]


def test_pattern_is_seeded_and_multi_scale():
    a = generate_pattern(256, 192, 0.2, seed=1)
    b = generate_pattern(256, 192, 0.2, seed=1)
    c = generate_pattern(256, 192, 0.2, seed=2)
    assert np.array_equal(a.image, b.image) and not np.array_equal(a.image, c.image)
    assert a.image.std() > 60  # high contrast
    # Texture at every scale: gradients survive 8x minification.
    import cv2
    small = cv2.resize(a.image, (32, 24), interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(np.diff(small, axis=1)).mean() > 5
    with pytest.raises(UsageError, match="at least 64x64"):
        generate_pattern(32, 640, 0.2)
    with pytest.raises(UsageError, match="positive"):
        generate_pattern(640, 640, 0.0)


def test_pattern_files_round_trip_and_db_cache(pattern_dir, tmp_path):
    doc = json.loads((pattern_dir / "pattern.json").read_text())
    assert doc["image"] == "pattern.png" and doc["width_px"] == 1024
    assert doc["height_px"] == 640 and doc["pixel_pitch_mm"] == pytest.approx(0.3)
    p = read_pattern(pattern_dir / "pattern.json")
    assert p.size_px == (1024, 640)
    db = load_db(p)
    assert len(db.xy) > 2000 and db.desc.shape == (len(db.xy), 128)
    # A stale cache (another image) is rebuilt, not trusted; a corrupt one too.
    d, other = tmp_path / "p", tmp_path / "other"
    write_pattern(d, generate_pattern(320, 240, 0.3, seed=5))
    write_pattern(other, generate_pattern(320, 240, 0.3, seed=6))
    own = load_db(read_pattern(d))
    (d / DB_FILE).write_bytes((other / DB_FILE).read_bytes())
    assert np.array_equal(load_db(read_pattern(d)).xy, own.xy)
    (d / DB_FILE).write_bytes(b"garbage")
    assert np.array_equal(load_db(read_pattern(d)).xy, own.xy)
    assert not np.array_equal(load_db(read_pattern(other)).xy[:50], own.xy[:50])


def test_bad_pattern_files_are_format_errors(pattern_dir, tmp_path):
    import shutil
    d = tmp_path / "bad"
    shutil.copytree(pattern_dir, d)
    doc = json.loads((d / "pattern.json").read_text())
    (d / "pattern.json").write_text(json.dumps({**doc, "width_px": 1000}))
    with pytest.raises(FormatError, match="1000x640"):
        read_pattern(d)
    (d / "pattern.json").write_text(json.dumps({**doc, "pixel_pitch_mm": -1}))
    with pytest.raises(FormatError, match="pixel_pitch_mm"):
        read_pattern(d)
    (d / "pattern.json").write_text(json.dumps(doc))
    (d / "pattern.png").write_bytes(b"\x89PNG truncated")
    with pytest.raises(FormatError, match="pattern image"):
        read_pattern(d)
    (d / "pattern.json").write_text("{not json")
    with pytest.raises(FormatError):
        read_pattern(d)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_detection_is_sub_pixel_against_ground_truth(detector, seed):
    img, H, _, _ = _view(detector.pattern, seed)
    d = detector.detect(img)
    assert len(d.image_xy) > 150 and d.n_matches > 30
    e = np.linalg.norm(d.image_xy - _truth(H, d.pattern_xy), axis=1)
    assert np.sqrt((e**2).mean()) < 0.05 and e.max() < 0.25
    assert np.allclose(d.object_xyz[:, :2], (d.pattern_xy + 0.5) * PITCH_M)


def test_partly_visible_and_occluded_pattern_still_counts(detector):
    img, H, _, _ = _view(detector.pattern, 1)
    img = img.copy()
    full = detector.detect(img)
    xm = int(np.median(full.image_xy[:, 0]))
    img[:, :xm] = 40  # half the pattern lost (out of the frame)
    hx, hy = np.percentile(full.image_xy[full.image_xy[:, 0] > xm], 50, axis=0).astype(int)
    img[hy - 40:hy + 40, hx - 40:hx + 40] = 255  # and a hand over part of the rest
    d = detector.detect(img)
    assert 30 < len(d.image_xy) < 0.6 * len(full.image_xy)
    e = np.linalg.norm(d.image_xy - _truth(H, d.pattern_xy), axis=1)
    # A window the hand's edge cuts into may still correlate well and be pulled by up to
    # ~0.3 px (the robust solve drops such points); all others stay sub-0.1 px.
    assert e.max() < 0.35 and np.sort(e)[-3] < 0.1
    assert not np.any(d.image_xy[:, 0] < xm - 3)
    in_hand = (np.abs(d.image_xy - [hx, hy]) < 37).all(1)
    assert not in_hand.any()


def test_no_pattern_means_no_points(detector):
    rng = np.random.default_rng(0)
    assert not detector.detect(np.full((480, 640), 128, np.uint8)).found
    other = generate_pattern(1024, 640, 0.3, seed=99).image[:480, :640]
    assert not detector.detect(other).found
    noise = rng.integers(0, 255, (480, 640)).astype(np.uint8)
    assert not detector.detect(noise).found


def test_refinement_recovers_perturbed_points(detector):
    img, H, _, _ = _view(detector.pattern, 5)
    rng = np.random.default_rng(1)
    g = np.stack(np.meshgrid(np.arange(100, 900, 37.0), np.arange(80, 560, 37.0)), -1)
    g = g.reshape(-1, 2)
    truth = _truth(H, g)
    inside = ((truth > 12) & (truth < np.array(IMAGE_SIZE) - 13)).all(1)
    g, truth = g[inside], truth[inside]
    eps = 1e-3
    ex, ey = np.array([eps, 0.0]), np.array([0.0, eps])
    J = np.stack([(_truth(H, g + ex) - _truth(H, g - ex)) / (2 * eps),
                  (_truth(H, g + ey) - _truth(H, g - ey)) / (2 * eps)], axis=-1)
    init = truth + rng.normal(0, 0.7, truth.shape)
    r = refine_points(img, detector.pyramid, g, init, J * rng.uniform(0.9, 1.1, J.shape))
    assert r.ok.mean() > 0.9
    e = np.linalg.norm(r.xy[r.ok] - truth[r.ok], axis=1)
    assert np.sqrt((e**2).mean()) < 0.05
    # Started far off (8 px), a point must be rejected rather than reported wrong.
    far = refine_points(img, detector.pyramid, g, truth + 8.0, J)
    bad = np.linalg.norm(far.xy - truth, axis=1) > 0.3
    assert not np.any(far.ok & bad)


def test_pyramid_levels_follow_the_scale():
    pyr = PatternPyramid(generate_pattern(256, 256, 0.2).image)
    lv = pyr.level_for_scale(np.array([2.0, 0.75, 0.375, 0.1]))
    assert lv[0] == 0 and lv[1] == 0 and lv[2] == 3 and lv[3] > lv[2]
    assert np.allclose(pyr.to_level(np.array([[-0.5, -0.5]]), 3), -0.5)


def test_distorted_rendering_is_detected_accurately(detector):
    # The world's renderer (anti-aliased, distorted camera), at half resolution to stay fast.
    K = K_TRUE.copy()
    K[:2] *= 0.5
    K[:2, 2] = (K_TRUE[:2, 2] + 0.5) * 0.5 - 0.5
    size = (detector.pattern.size_px[0] * PITCH_M, detector.pattern.size_px[1] * PITCH_M)
    R, t = plane_poses(1, size, K, (320, 240), seed=8, depth_m=(0.25, 0.3))[0]
    img = render(detector.pattern.image, PITCH_M, R, t, K, DIST_TRUE, (320, 240), noise_std=1.0,
                 supersample=2)
    d = detector.detect(img)
    assert len(d.image_xy) > 40
    e = np.linalg.norm(d.image_xy - project(d.object_xyz, R, t, K, DIST_TRUE), axis=1)
    assert np.sqrt((e**2).mean()) < 0.08 and e.max() < 0.3
