"""Noise redraws (track.synth.renoise) and the batch MAP's covariance against them."""

from __future__ import annotations

import dataclasses

import numpy as np
from slat_helpers import small_tower

from track import synth
from track.batch import solve_window
from track.gauge import CHI2_2DOF_95, trajectory_in_gauge, truth_in_gauge
from track.observation import models_from_scenario


def test_renoise_redraws_only_the_noise_of_true_rows():
    sc, truth = small_tower(false_rate=0.05)
    false = np.zeros(len(sc.t), bool)
    false[truth["false_rows"]] = True
    exact = synth.renoise(dataclasses.replace(sc, pixel_noise_std=0.0), truth, 0).uv
    a, b, c = (synth.renoise(sc, truth, s) for s in (7, 7, 8))
    np.testing.assert_array_equal(a.uv, b.uv)                  # seeded
    assert not np.allclose(a.uv[~false], c.uv[~false])
    np.testing.assert_array_equal(a.t, sc.t)
    np.testing.assert_array_equal(a.cam, sc.cam)
    np.testing.assert_array_equal(a.uv[false], sc.uv[false])   # false detections kept
    np.testing.assert_array_equal(exact[false], sc.uv[false])
    # the generator's own rows are the exact projection plus N(0, 3 px): same residual law
    # (bounds at 4 standard errors of the mean and of the sd)
    sd = sc.pixel_noise_std
    for s in (sc, a):
        r = (s.uv - exact)[~false].ravel()
        assert abs(r.mean()) < 4 * sd / np.sqrt(r.size), r.mean()
        assert abs(r.std() - sd) < 4 * sd / np.sqrt(2 * r.size), r.std()
    assert a.extra["noise_seed"] == 7


def test_batch_map_covariance_is_calibrated_over_noise_draws():
    """Over 12 draws the MAP's Laplace covariance explains its errors: mean d2 per camera
    near 2 (chi-square, 2 dof; 12 x 11 cameras; measured 2.19, 90 % inside) and about 95 %
    inside. A covariance off by a factor 1.5 either way (mean d2 1.46 or 3.29) fails."""
    sc0, truth = small_tower()
    names = sc0.camera_names
    models = models_from_scenario(sc0)
    gauge = int(sc0.cam[np.argmin(sc0.t)])
    cams = [c for c in sorted(set(sc0.cam.tolist())) if c != gauge]
    t0, t1 = int(sc0.t.min()), int(sc0.t.max())
    tg = truth_in_gauge(truth, names[gauge])
    x0 = np.concatenate([trajectory_in_gauge(truth, names[gauge])[t0:t1 + 1].ravel(),
                         *[tg[names[c]] for c in cams]])
    d2 = []
    for draw in range(12):
        sc = synth.renoise(sc0, truth, draw)
        w = solve_window(sc, models, np.ones(len(sc.t), bool), x0, t0, t1, cams, gauge)
        for c in cams:
            k = w.camera_index(c)[:2]
            e = w.x[k] - tg[names[c]][:2]
            d2.append(e @ np.linalg.solve(w.cov(k), e))
    d2 = np.array(d2)
    assert 1.6 < d2.mean() < 2.8, d2.mean()
    assert np.mean(d2 <= CHI2_2DOF_95) > 0.85, np.mean(d2 <= CHI2_2DOF_95)


def test_first_steps_keeps_the_rows_a_live_run_has_seen():
    sc, _ = small_tower()
    cut = sc.first_steps(100)
    keep = sc.t < 100
    assert cut.steps == 100 and 0 < keep.sum() < len(sc.t)
    np.testing.assert_array_equal(cut.t, sc.t[keep])
    np.testing.assert_array_equal(cut.cam, sc.cam[keep])
    np.testing.assert_array_equal(cut.uv, sc.uv[keep])
    assert cut.cameras is sc.cameras and cut.velocity_noise_std == sc.velocity_noise_std
