"""SLAT models: observation model, ROP, linearisation, Kalman algebra, junction trees."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import FormatError
from track.hybrid import hybrid_update, inverse_projection_uv, unscented_update
from track.junction_tree import build_junction_tree
from track.kf import conditional_update
from track.observation import camera_model
from track.rop import rop_jacobian, rop_to_absolute, to_absolute_gaussian, uniform_phi_var

K = np.array([[450.0, 0, 319.5], [0, 460.0, 239.5], [0, 0, 1]])


def _model(tilt_deg=35.0, dist=(-0.2, 0.05, 1e-3, -2e-3, 0.01)):
    return camera_model(K, dist, (640, 480), 2.4, np.deg2rad(tilt_deg), 1.0)


@pytest.mark.parametrize("tilt", [0.0, 35.0, 90.0])
def test_jacobian_matches_finite_differences(tilt):
    m = _model(tilt)
    obj, pose = np.array([1.9, 0.4]), np.array([0.1, -0.2, 0.15])
    J = m.jacobian(obj, pose)
    x0 = np.r_[obj, pose]
    eps = 1e-6
    num = np.zeros((2, 5))
    for k in range(5):
        d = np.zeros(5)
        d[k] = eps
        up = m.project((x0 + d)[:2], (x0 + d)[2:])[0]
        dn = m.project((x0 - d)[:2], (x0 - d)[2:])[0]
        num[:, k] = (up - dn) / (2 * eps)
    np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-4)


def test_projection_agrees_with_opencv_and_inverts():
    import cv2

    m = _model()
    pose = np.array([0.3, -0.1, 0.4])
    obj = np.array([[2.0, 1.0], [2.5, 0.2], [1.6, 1.5]])
    uv, ok = m.project(obj, np.broadcast_to(pose, (3, 3)))
    assert ok.all()
    # OpenCV with the design section 3 rotation R_wc = Rz(yaw) Ry(tilt) R0
    c, s = np.cos(pose[2]), np.sin(pose[2])
    ct, st = np.cos(m.tilt_rad), np.sin(m.tilt_rad)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    Ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    R0 = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0.0]])
    R_cw = (Rz @ Ry @ R0).T
    centre = np.array([pose[0], pose[1], 2.4])
    X = np.c_[obj, np.full(3, 1.0)]
    ref, _ = cv2.projectPoints(X, cv2.Rodrigues(R_cw)[0], -R_cw @ centre, K, m.dist)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6)
    ab, ok = m.ground_offset(uv)
    d = obj - pose[:2]
    np.testing.assert_allclose(ab[:, 0], c * d[:, 0] + s * d[:, 1], atol=1e-6)
    np.testing.assert_allclose(ab[:, 1], -s * d[:, 0] + c * d[:, 1], atol=1e-6)


def test_camera_model_rejects_bad_input():
    with pytest.raises(FormatError, match="at most 8"):
        camera_model(K, np.zeros(12), (640, 480), 2.4, 0.5, 1.0)
    with pytest.raises(FormatError, match="level camera"):
        camera_model(K, [], (640, 480), 1.0, 0.0, 1.0)


def test_rop_jacobian_and_absolute_moments():
    rop = np.array([1.0, 2.0, 2.5, -0.4, 0.7])
    J = rop_jacobian(rop)
    num = np.stack([(rop_to_absolute(rop + e) - rop_to_absolute(rop - e)) / 2e-6
                    for e in np.eye(5) * 1e-6], axis=1)
    np.testing.assert_allclose(J, num, atol=1e-6)
    # moments by quadrature against Monte Carlo, for a ring-like (broad phi) Gaussian
    cov = np.diag([0.01, 0.01, 0.02, 0.01, 1.5 ** 2])
    m, P = to_absolute_gaussian(rop, cov)
    x = rop_to_absolute(np.random.default_rng(0).multivariate_normal(rop, cov, 400_000))
    np.testing.assert_allclose(m[:2], x[:, :2].mean(0), atol=0.02)
    np.testing.assert_allclose(P[:2, :2], np.cov(x[:, :2].T), atol=0.03)


def test_conditional_update_equals_kalman_update_for_linear_observation():
    rng = np.random.default_rng(0)
    n = 12
    A = rng.normal(size=(n, n))
    S, mu = A @ A.T, rng.normal(size=n)
    a = np.array([0, 1, 5, 6, 7])
    H, R, y = rng.normal(size=(2, 5)), np.eye(2) * 0.3, rng.normal(size=2)
    Hf = np.zeros((2, n))
    Hf[:, a] = H
    Kf = S @ Hf.T @ np.linalg.inv(Hf @ S @ Hf.T + R)
    mu_f, S_f = mu + Kf @ (y - Hf @ mu), S - Kf @ Hf @ S
    # the linear local problem through the unscented update is exact
    res = unscented_update(mu[a], S[np.ix_(a, a)], y, R, lambda p: (p @ H.T, np.ones(len(p), bool)))
    m2, S2 = mu.copy(), S.copy()
    conditional_update(m2, S2, a, res.mean, res.cov)
    np.testing.assert_allclose(m2, mu_f, atol=1e-10)
    np.testing.assert_allclose(S2, S_f, atol=1e-10)
    assert np.linalg.eigvalsh(S2).min() > -1e-10


def test_hybrid_matches_importance_sampling_after_first_observation():
    rng = np.random.default_rng(1)
    m = _model(35.0, dist=())
    pose = np.array([0.3, -0.4, 0.7])
    M0 = pose[:2] + 2.0 * np.array([np.cos(0.7), np.sin(0.7)])
    o0 = m.project(M0, pose)[0] + rng.normal(0, 3, 2)
    uvm, uvc = inverse_projection_uv(m, o0, 3.0)
    vel, sv = np.array([0.1, 0.05]), 0.03
    mean, cov = np.zeros(7), np.zeros((7, 7))
    PM = np.eye(2) * 0.05 ** 2
    mean[:2], mean[2:4] = M0 + vel, M0
    cov[:2, :2] = PM + np.eye(2) * sv ** 2
    cov[:2, 2:4] = cov[2:4, :2] = cov[2:4, 2:4] = PM
    mean[4:6], cov[4:6, 4:6] = uvm, uvc
    cov[6, 6] = uniform_phi_var(360)
    o1 = m.project(M0 + vel + rng.normal(0, sv, 2), pose)[0] + rng.normal(0, 3, 2)

    def h(p):
        return m.project(p[..., :2], rop_to_absolute(p[..., 2:7]))

    res = hybrid_update(mean, cov, o1, np.eye(2) * 9, h, 6)
    X = mean + rng.standard_normal((400_000, 7)) @ np.linalg.cholesky(cov + 1e-15 * np.eye(7)).T
    Y, ok = h(X)
    lw = np.where(ok, -0.5 * np.sum((Y - o1) ** 2, 1) / 9, -np.inf)
    w = np.exp(lw - lw.max())
    w /= w.sum()
    X[:, 6] = (X[:, 6] - res.mean[6] + np.pi) % (2 * np.pi) - np.pi + res.mean[6]
    mu = w @ X
    sd = np.sqrt(w @ (X - mu) ** 2)
    np.testing.assert_allclose(res.mean[:6], mu[:6], atol=0.01)
    assert abs(res.mean[6] - mu[6]) < 0.05
    np.testing.assert_allclose(np.sqrt(np.diag(res.cov)), sd, rtol=0.1, atol=0.005)


def test_junction_tree_running_intersection_on_random_topologies():
    rng = np.random.default_rng(2)
    for trial in range(5):
        n = int(rng.integers(3, 15))
        t = np.sort(rng.integers(0, 200, 300))
        cam = rng.integers(0, n, 300)
        for k in (1, 2, 3, 4):
            tree = build_junction_tree(t, cam, n, k, exclude=(int(cam[0]),))
            tree.check()               # raises on a broken tree
            assert all(len(c) <= k for c in tree.cliques)
            assert set(tree.cameras()) == set(cam.tolist()) - {int(cam[0])}
        del trial


def test_diverged_prior_is_rejected_not_raised():
    m = _model(35.0, dist=())

    def h(p):
        return m.project(p[..., :2], rop_to_absolute(p[..., 2:7]))

    mean = np.array([2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0])
    cov = np.eye(7) * 1e16                       # a prior that has flown off
    res = hybrid_update(mean, cov, np.array([320.0, 240.0]), np.eye(2) * 9, h, 6)
    assert not res.ok or np.all(np.isfinite(res.mean))
    res = unscented_update(mean, cov, np.array([320.0, 240.0]), np.eye(2) * 9, h)
    assert not res.ok
