"""Is the hybrid update's one-shot linearisation the weak point on the ceiling grid? (fixed seeds)

For an overhead camera without distortion the pixel is *affine* in (M, m, u, v) once the yaw phi
is fixed, so the unscented transform inside each hybrid component is exact and re-linearising
about the posterior (iterated posterior linearisation) cannot change it: the update on a very
precise pixel already matches the exact posterior of its Gaussian prior. What does bias the
filter is the integration over phi: bin centres on +-3 sigma (the paper's a = min(3 sigma, pi))
drop the prior's tails, so every update shrinks var(phi) by ~2.7 % even when the pixel says
nothing about phi; a wider span (``span_sd``, 5 by default) with no bin term keeps it.
"""

from __future__ import annotations

import numpy as np

from track import synth
from track.engine import run_filter
from track.gauge import truth_in_gauge
from track.hybrid import hybrid_update
from track.kf import JointKF
from track.observation import camera_model, models_from_scenario
from track.rop import rop_to_absolute, wrap

K = np.array([[450.0, 0, 319.5], [0, 450.0, 239.5], [0, 0, 1]])
MODEL = camera_model(K, (), (640, 480), 3.0, np.pi / 2, 1.0)     # the grid's overhead camera
POSE = np.array([0.0, 0.0, 0.3])
P0, VEL = np.array([0.3, -0.2]), np.array([0.1, 0.02])
R = np.eye(2) * 9.0
WIDE = {"span_sd": 5.0, "bin_var": False}     # the default
PAPER = {"span_sd": 3.0, "bin_var": True}     # footnote 4's grid


def _h(p: np.ndarray):
    """Local layout of the KF's hybrid update: (M_x, M_y, M_vx, M_vy, m_x, m_y, u, v, phi)."""
    return MODEL.project(p[..., :2], rop_to_absolute(p[..., 4:9]))


def _prior(phi_sd: float, phi_offset_sd: float, vel_sd: float) -> tuple[np.ndarray, np.ndarray]:
    """A local prior like the filter's one step after a sighting: anchor m at the last object
    position, M = m + v, (u, v) pinned, phi independent and ``phi_offset_sd`` off the truth."""
    c, s = np.cos(POSE[2]), np.sin(POSE[2])
    mean = np.zeros(9)
    mean[:2], mean[2:4], mean[4:6] = P0 + VEL, VEL, P0
    mean[6:8] = np.array([[c, s], [s, -c]]) @ (P0 - POSE[:2])
    mean[8] = POSE[2] + phi_offset_sd * phi_sd
    L = np.zeros((9, 7))                       # independent factors: m (2), v (2), uv (2), phi
    L[4:6, 0:2] = np.eye(2) * 0.2
    L[2:4, 2:4] = np.eye(2) * vel_sd
    L[0:2] = L[4:6] + L[2:4]
    L[6:8, 4:6] = np.eye(2) * 0.01
    L[8, 6] = phi_sd
    return mean, L @ L.T


def _importance_posterior(mean, cov, obs, rng, n=400_000):
    X = rng.multivariate_normal(mean, cov, n)
    Y, ok = _h(X)
    lw = np.where(ok, -0.5 * np.sum((Y - obs) ** 2, 1) / R[0, 0], -np.inf)
    w = np.exp(lw - lw.max())
    w /= w.sum()
    mu = w @ X
    return mu, np.sqrt(w @ (X - mu) ** 2)


def test_one_shot_update_on_a_precise_pixel_is_exact_for_an_overhead_camera():
    rng = np.random.default_rng(0)
    mean, cov = _prior(np.deg2rad(15.0), 2.0, 0.02)
    obs = MODEL.project(P0 + VEL, POSE)[0] + rng.normal(0, 3, 2)
    res = hybrid_update(mean, cov, obs, R, _h, 8, **WIDE)
    mu, sd = _importance_posterior(mean, cov, obs, rng)
    assert res.ok           # the pixel (3 px ~ 1.3 cm on the floor) vs m: 20 cm, phi: 15 deg
    assert abs(res.mean[8] - mu[8]) < np.deg2rad(0.3)
    np.testing.assert_allclose(np.sqrt(np.diag(res.cov)), sd, rtol=0.03, atol=2e-4)
    np.testing.assert_allclose(res.mean[:8], mu[:8], atol=2e-3)


def test_uninformative_pixels_leave_the_yaw_variance_alone_with_the_wide_span():
    """Thirty pixels with (nearly) infinite noise: var(phi) must not move; the 3-sigma grid
    shrinks it by its truncation at every update."""
    mean, cov = _prior(np.deg2rad(10.0), 0.0, 0.02)
    obs = MODEL.project(P0 + VEL, POSE)[0]
    flat = np.eye(2) * 1e10
    sds = {}
    for name, opts in (("paper", PAPER), ("wide", WIDE), ("default", {})):
        m, P = mean.copy(), cov.copy()
        for _ in range(30):
            res = hybrid_update(m, P, obs, flat, _h, 8, **opts)
            m, P = res.mean, res.cov
        sds[name] = np.sqrt(P[8, 8] / cov[8, 8])
    assert sds["paper"] < 0.75                   # 0.987 per update: 0.67 after 30
    assert abs(sds["wide"] - 1.0) < 0.01
    assert sds["default"] == sds["wide"]


def _grid_chain_yaw_z(hybrid_options: dict, steps: int = 200) -> np.ndarray:
    """|yaw error| / yaw sd of every camera along the grid's first row (seed 0) after the first
    ``steps`` steps: a chain of overhead cameras with gaps between their views."""
    sc, truth = synth.grid(seed=0)
    sc = sc.first_steps(steps)
    models = models_from_scenario(sc)
    kf = JointKF(models, sc.pixel_noise_std, sc.velocity_noise_std,
                 hybrid_options=hybrid_options)
    run = run_filter(sc.t, sc.cam, sc.uv, models, kf, sc.pixel_noise_std, steps=steps)
    names = sc.camera_names
    ref = truth_in_gauge(truth, names[run.gauge])
    z = []
    for c, (m, P) in run.poses().items():
        if c != run.gauge and P[2, 2] < np.deg2rad(45.0) ** 2:      # rings excluded
            z.append(abs(wrap(m[2] - ref[names[c]][2])) / np.sqrt(P[2, 2]))
    return np.array(z)


def test_chain_of_overhead_cameras_keeps_honest_yaw_with_the_wide_span():
    z_paper = _grid_chain_yaw_z(PAPER)
    z_wide = _grid_chain_yaw_z({})
    assert z_wide.size >= 8
    assert z_paper.max() > 2.58                  # the 3-sigma grid: outside its 99 % interval
    assert z_wide.max() < 2.58
