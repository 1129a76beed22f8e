"""Intrinsic calibration: accuracy on synthetic ground truth, outliers, k3 choice, coverage."""

from __future__ import annotations

import numpy as np
import pytest
from intrinsics_helpers import DIST_TRUE, IMAGE_SIZE, K_TRUE, synthetic_views

from calibrate.intrinsics import LiveCalibration, View, calibrate_views, coverage, select_views
from calibrate.model_error import model_error
from drivers.errors import CalibrationError


def _views(n=15, **kw):
    return [View(o, i, f"v{k}") for k, (o, i) in enumerate(synthetic_views(n, **kw))]


def test_recovers_the_camera_with_honest_uncertainty():
    res = calibrate_views(_views(15, noise_px=0.05), IMAGE_SIZE, k3=False)
    err = np.array([res.K[0, 0] - K_TRUE[0, 0], res.K[1, 1] - K_TRUE[1, 1],
                    res.K[0, 2] - K_TRUE[0, 2], res.K[1, 2] - K_TRUE[1, 2]])
    std = np.array([res.std[k] for k in ("fx", "fy", "cx", "cy")])
    assert np.all(np.abs(err) < 5 * std + 1e-3), (err, std)
    assert np.all(std < 0.2)
    assert res.rms_px == pytest.approx(0.05 * np.sqrt(2), rel=0.2)
    assert np.allclose(res.dist[:2], DIST_TRUE[:2], atol=5e-3)
    assert model_error(K_TRUE, DIST_TRUE, res.K, res.dist, IMAGE_SIZE).mean_px < 0.05
    assert len(res.per_view_rms_px) == 15 and res.views_used == 15


def test_outlier_points_and_views_are_dropped():
    views = _views(15, noise_px=0.05, seed=3)
    rng = np.random.default_rng(0)
    bad = views[4].image_xy.copy()
    idx = rng.choice(len(bad), 6, replace=False)
    bad[idx] += rng.normal(0, 15, (6, 2))
    views[4] = View(views[4].object_xyz, bad, "v4")
    # A whole view whose points are shifted by a wrong match of the board (4 px, coherent).
    views[7] = View(views[7].object_xyz, views[7].image_xy + rng.normal(0, 2.0, (len(
        views[7].image_xy), 2)), "v7")
    clean = calibrate_views(_views(15, noise_px=0.05, seed=3), IMAGE_SIZE, k3=False)
    plain = calibrate_views(views, IMAGE_SIZE, k3=False, robust=False)
    res = calibrate_views(views, IMAGE_SIZE, k3=False)
    assert "v7" in res.dropped_views
    assert res.dropped_points >= 6
    assert res.rms_px < 0.1 < plain.rms_px
    assert abs(res.K[0, 0] - K_TRUE[0, 0]) < abs(plain.K[0, 0] - K_TRUE[0, 0]) + 0.05
    e_clean = model_error(K_TRUE, DIST_TRUE, clean.K, clean.dist, IMAGE_SIZE).mean_px
    e_plain = model_error(K_TRUE, DIST_TRUE, plain.K, plain.dist, IMAGE_SIZE).mean_px
    e_res = model_error(K_TRUE, DIST_TRUE, res.K, res.dist, IMAGE_SIZE).mean_px
    assert e_res < 1.5 * e_clean + 0.01 < e_plain, (e_res, e_clean, e_plain)


def test_k3_only_when_cross_validation_says_it_helps():
    no_k3 = calibrate_views(_views(16, noise_px=0.1, seed=5), IMAGE_SIZE)
    assert not no_k3.k3 and set(no_k3.cv_rms_px) == {"k1k2", "k1k2k3"}
    dist = np.array([-0.30, 0.02, 0.0, 0.0, 0.25])
    with_k3 = calibrate_views(_views(16, dist=dist, noise_px=0.05, seed=6), IMAGE_SIZE)
    assert with_k3.k3
    assert with_k3.cv_rms_px["k1k2k3"] < 0.98 * with_k3.cv_rms_px["k1k2"]
    assert model_error(K_TRUE, dist, with_k3.K, with_k3.dist, IMAGE_SIZE).mean_px < 0.1


def test_too_few_views_is_a_calibration_error():
    with pytest.raises(CalibrationError, match="at least 3 views"):
        calibrate_views(_views(2), IMAGE_SIZE)
    tiny = [View(v.object_xyz[:5], v.image_xy[:5], v.name) for v in _views(5)]
    with pytest.raises(CalibrationError, match="at least 3 views"):
        calibrate_views(tiny, IMAGE_SIZE)


def test_view_selection_covers_the_image():
    views = _views(30, seed=9)
    chosen = select_views(views, IMAGE_SIZE, 8)
    assert len(chosen) == 8 and len(set(chosen)) == 8
    cov_sel = np.mean(coverage([views[i] for i in chosen], IMAGE_SIZE) > 0)
    first8 = np.mean(coverage(views[:8], IMAGE_SIZE) > 0)
    assert cov_sel >= first8
    assert cov_sel > 0.8


def test_live_mode_stops_when_the_intrinsics_are_known():
    live = LiveCalibration(IMAGE_SIZE, focal_rel_std=2e-3, centre_std_px=1.0, min_views=6)
    statuses = [live.add(v) for v in _views(25, noise_px=0.1, seed=11)]
    assert not statuses[1].done and "3 good views" in statuses[1].message
    done = [s for s in statuses if s.done]
    assert done, statuses[-1].message
    s = done[0]
    assert s.coverage >= 0.7 and s.std["fx"] / s.K[0, 0] <= 2e-3
    assert abs(s.K[0, 0] - K_TRUE[0, 0]) < 5 * s.std["fx"] + 0.05
    # The early statuses say what is missing.
    assert any("coverage" in st.message or "more views" in st.message for st in statuses[:6])


def test_model_error_ignores_a_rotation_but_not_a_focal_error():
    assert model_error(K_TRUE, DIST_TRUE, K_TRUE, DIST_TRUE, IMAGE_SIZE).mean_px < 1e-6
    K = K_TRUE.copy()
    K[0, 2] += 1.0  # a principal point shift is nearly a rotation about y
    shifted = model_error(K_TRUE, DIST_TRUE, K, DIST_TRUE, IMAGE_SIZE)
    unfitted = model_error(K_TRUE, DIST_TRUE, K, DIST_TRUE, IMAGE_SIZE, fit_rotation=False)
    assert unfitted.mean_px == pytest.approx(1.0, abs=1e-6)
    assert shifted.mean_px < 0.2
    K = K_TRUE.copy()
    K[0, 0] *= 1.001
    e = model_error(K_TRUE, DIST_TRUE, K, DIST_TRUE, IMAGE_SIZE)
    assert 0.05 < e.mean_px < 0.4 and e.error_px.shape == (24, 32)


def test_live_mode_keeps_one_view_per_pose():
    views = _views(6, seed=12)
    live = LiveCalibration(IMAGE_SIZE)
    for v in views[:3]:
        live.add(v)
    assert len(live.views) == 3
    live.add(View(views[1].object_xyz[::2], views[1].image_xy[::2], "again"))  # held still
    assert len(live.views) == 3 and live.views[1].name == "v1"
    # A denser view of the same pose (the structured-light map) replaces the pattern view.
    dense = synthetic_views(6, seed=12, grid=(23, 15), square_m=0.01)[1]
    live.add(View(dense[0], dense[1], "seq"))
    assert len(live.views) == 3 and live.views[1].name == "seq"
    st = live.add(views[3])
    assert st.views == 4
