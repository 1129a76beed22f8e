"""What keeps the online filters right on long tracks: ROP re-anchoring, the gauge's false start
and fading memory when the gauge keeps failing the gate, the young-camera mixture."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from slat_helpers import small_tower

from track.engine import run_filter
from track.gauge import errors
from track.kf import JointKF
from track.kf_mixture import MixtureKF
from track.observation import models_from_scenario
from track.rop import reanchor, to_absolute_gaussian
from track.slat import _result, run_kf


def _random_state(seed: int, phi_std: float):
    """Object (4) + one ROP block (5) + one other camera (3): a random PSD joint."""
    rng = np.random.default_rng(seed)
    n = 12
    L = rng.normal(size=(n, n)) * 0.05
    cov = L @ L.T + 1e-4 * np.eye(n)
    k = phi_std / np.sqrt(cov[8, 8])
    cov[8, :] *= k
    cov[:, 8] *= k
    mean = rng.normal(size=n)
    mean[4:6] = mean[0:2] + np.array([0.4, -0.3])  # anchor: where the object was, 0.5 m away
    mean[6:8] = [1.2, 0.5]
    return mean, cov


def test_reanchor_keeps_the_camera_pose_and_the_rest_of_the_state():
    obj, cam = np.array([0, 1]), np.arange(4, 9)
    mean, cov = _random_state(0, phi_std=0.15)
    m2, c2 = mean.copy(), cov.copy()
    assert reanchor(m2, c2, obj, cam)
    others = np.r_[0:4, 8:12]
    # variables outside the block are untouched; the anchor is now the object's position
    np.testing.assert_array_equal(m2[others], mean[others])
    np.testing.assert_array_equal(c2[np.ix_(others, others)], cov[np.ix_(others, others)])
    np.testing.assert_allclose(m2[4:6], m2[0:2])
    np.testing.assert_allclose(c2[4:6, :], c2[0:2, :], rtol=1e-6, atol=1e-9)
    assert np.linalg.eigvalsh(c2).min() > -1e-12
    # the camera's (x, y, yaw) distribution is the same one (Gaussian moments of the arc)
    p0, P0 = to_absolute_gaussian(mean[cam], cov[np.ix_(cam, cam)])
    p1, P1 = to_absolute_gaussian(m2[cam], c2[np.ix_(cam, cam)])
    np.testing.assert_allclose(p1, p0, atol=2e-3)
    np.testing.assert_allclose(P1, P0, atol=0.05 * np.abs(P0).max())
    # and the new offset (u', v') no longer depends on phi much: that is the point
    g_old = cov[6:8, 8] / cov[8, 8]
    g_new = c2[6:8, 8] / c2[8, 8]
    assert np.linalg.norm(g_new) < np.linalg.norm(g_old) + 0.6


def test_reanchor_leaves_a_broad_yaw_alone():
    obj, cam = np.array([0, 1]), np.arange(4, 9)
    mean, cov = _random_state(1, phi_std=1.0)
    m2, c2 = mean.copy(), cov.copy()
    assert not reanchor(m2, c2, obj, cam)
    np.testing.assert_array_equal(c2, cov)


def test_kf_with_and_without_reanchoring_on_the_tower():
    sc, truth = small_tower()
    for flag in (True, False):
        e = errors(run_kf(sc, reanchor=flag).poses, run_kf(sc).gauge, truth)
        assert e["rms_m"] < 0.06 and e["inside95"] >= 0.8, flag


def test_a_false_first_gauge_detection_does_not_lose_the_gauge():
    sc, truth = small_tower()
    m = models_from_scenario(sc)[sc.cam[0]]
    # a blob far from the marker in the gauge's first frame: ~3 m off along the ground, more
    # than the first steps' velocity prior can explain
    uv = sc.uv.copy()
    uv[0] = [600.0, 260.0]
    assert np.linalg.norm(m.ground_offset(uv[:1])[0] - m.ground_offset(sc.uv[:1])[0]) > 2.0
    bad = dataclasses.replace(sc, uv=uv)
    res = run_kf(bad)
    assert res.gauge == sc.camera_names[sc.cam[0]]
    gauge_rows = bad.cam == bad.cam[0]
    assert res.accepted[gauge_rows].mean() > 0.9
    e = errors(res.poses, res.gauge, truth)
    assert e["rms_m"] < 0.06 and e["inside95"] >= 0.8


class _OverconfidentKF(JointKF):
    """A KF whose object estimate is made wrong and over-confident after the first step,
    so that the gauge's pixels fail the gate until the covariance has been inflated."""

    steps = 0

    def predict(self) -> None:
        super().predict()
        self.steps += 1
        if self.steps == 5:
            self.mean[:2] += [0.3, 0.0]
            self.cov[:4, :] = 0.0
            self.cov[:, :4] = 0.0
            self.cov[:4, :4] = np.diag([1e-4, 1e-4, 1e-8, 1e-8])


def test_a_gauge_failing_the_gate_inflates_the_covariance_instead_of_drifting_free():
    sc, _ = small_tower()
    g = sc.cam[0]
    keep = sc.cam == g                             # the gauge alone: only update_known runs
    t_g = sc.t[keep]
    first_visit = t_g <= t_g[np.argmax(np.r_[np.diff(t_g), 99] > 5)]
    keep[np.flatnonzero(keep)[~first_visit]] = False
    models = models_from_scenario(sc)
    kf = _OverconfidentKF(models, sc.pixel_noise_std, sc.velocity_noise_std)
    run = run_filter(sc.t[keep], sc.cam[keep], sc.uv[keep], models, kf, sc.pixel_noise_std)
    assert 1 <= run.inflations <= 4
    rejected = np.flatnonzero(~run.accepted)
    # reset_after - 1 rejections in a row, then the inflated filter takes the fourth
    np.testing.assert_array_equal(rejected, rejected[0] + np.arange(3))
    assert run.accepted[rejected[-1] + 1:].mean() > 0.95


@pytest.mark.parametrize("seed", [3])
def test_young_camera_mixture_poses_the_tower(seed):
    sc, truth = small_tower(seed)
    models = models_from_scenario(sc)
    kf = MixtureKF(models, sc.pixel_noise_std, sc.velocity_noise_std)
    run = run_filter(sc.t, sc.cam, sc.uv, models, kf, sc.pixel_noise_std)
    assert kf.mixtures >= len(sc.cameras) - 2      # every new camera was gridded
    poses = {sc.camera_names[c]: p for c, p in run.poses().items()}
    e = errors(poses, sc.camera_names[run.gauge], truth)
    assert e["rms_m"] < 0.06 and e["inside95"] >= 0.8


def _with_rows(sc, rows):
    """``sc`` with extra (t, cam, u, v) rows merged in time order (stable: ties keep sc's first)."""
    t = np.r_[sc.t, [r[0] for r in rows]]
    cam = np.r_[sc.cam, [r[1] for r in rows]]
    uv = np.vstack([sc.uv, [[r[2], r[3]] for r in rows]])
    order = np.argsort(t, kind="stable")
    return dataclasses.replace(sc, t=t[order], cam=cam[order], uv=uv[order]), order


def _victim(sc):
    """A non-gauge camera with a long track that starts well after the walk does."""
    for c in np.unique(sc.cam):
        ts = sc.t[sc.cam == c]
        if c != sc.cam[0] and ts.size > 30 and ts[0] > 40:
            return int(c), ts
    raise AssertionError("no suitable camera in the scenario")


def test_an_isolated_false_start_is_not_trusted():
    """A blob 20 steps before camera 5's real track anchors it on a ring about a wrong object
    position, which the real track then fits in a wrong pose (1.5 m off when the start is
    trusted, with the paper's 3-sigma phi grid; the default 5-sigma grid happens to recover
    here, so the fault is shown on the paper's); the start is dropped because no row follows
    it closely."""
    sc, truth = small_tower()
    c = 5
    ts = sc.t[sc.cam == c]
    bad, order = _with_rows(sc, [(ts[0] - 20, c, 100.0, 400.0)])
    false_row = np.flatnonzero(order == sc.t.size)[0]
    models = models_from_scenario(bad)
    name = sc.camera_names[c]
    err = {}
    for grid, opts in (("default", {}), ("paper", {"span_sd": 3.0, "bin_var": True})):
        for confirm in (5, 10 ** 6):               # the default, and the rule switched off
            kf = JointKF(models, sc.pixel_noise_std, sc.velocity_noise_std, hybrid_options=opts)
            run = run_filter(bad.t, bad.cam, bad.uv, models, kf, sc.pixel_noise_std,
                             confirm_steps=confirm)
            res = _result("kf", bad, run)
            err[grid, confirm] = errors(res.poses, res.gauge, truth)["per_camera"][name]["err_m"]
            if confirm == 5:
                assert not run.accepted[false_row] and c in run.reinitialised
    assert err["default", 5] < 0.05 and err["paper", 5] < 0.05, err
    assert err["paper", 10 ** 6] > 0.5, err


def test_scattered_false_detections_do_not_reset_a_posed_camera():
    """Four false rows far apart after the camera's track (each would be gated out): not a
    run of rejections, so the camera keeps its pose instead of restarting from the last."""
    sc, truth = small_tower()
    c, ts = _victim(sc)
    end = int(sc.t.max())
    gaps = np.linspace(ts[-1] + 10, end, 4).astype(int)
    assert np.all(np.diff(gaps) > 5) and gaps[0] > ts[-1]
    bad, _ = _with_rows(sc, [(g, c, 50.0 + 100 * k, 420.0) for k, g in enumerate(gaps)])
    res = run_kf(bad)
    assert c not in res.run.reinitialised
    e = errors(res.poses, res.gauge, truth)
    name = sc.camera_names[c]
    assert e["per_camera"][name]["err_m"] < 0.05, e["per_camera"][name]


def test_sigma_points_and_pseudo_inverse_survive_numpy_eigh_failing(monkeypatch):
    """numpy's eigh can fail to converge on a well-conditioned matrix; both users of the
    eigendecomposition then fall back to scipy's evr driver and give the same answer."""
    from track.hybrid import sigma_points
    from track.kf import psd_pinv

    rng = np.random.default_rng(3)
    X = rng.normal(size=(30, 7))
    cov = X.T @ X / 30
    cov[:, 6] = cov[6, :] = 0.0                    # semi-definite: a copied variable
    mean = rng.normal(size=7)
    ref_pts, ref_w = sigma_points(mean, cov)
    ref_pinv = psd_pinv(cov)

    def no_convergence(*a, **k):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")

    monkeypatch.setattr(np.linalg, "eigh", no_convergence)
    pts, w = sigma_points(mean, cov)
    np.testing.assert_allclose(w, ref_w)
    # the points may differ by the eigenvectors' signs; their moments may not
    np.testing.assert_allclose(w @ pts, w @ ref_pts, atol=1e-12)
    d = pts - w @ pts
    np.testing.assert_allclose((w * d.T) @ d, cov, atol=1e-12)
    np.testing.assert_allclose(psd_pinv(cov), ref_pinv, atol=1e-10)
