"""iSAM2 peer (track/isam2.py): camera poses against synthetic truth; skipped without gtsam."""

from __future__ import annotations

import numpy as np
import pytest
from slat_helpers import small_tower

from drivers.errors import SolverError
from track.gauge import errors, trajectory_in_gauge
from track.isam2 import rigid_fit_camera
from track.scenario import Scenario


@pytest.fixture(scope="module")
def gtsam():
    return pytest.importorskip("gtsam")


def test_rigid_fit_recovers_pose_despite_outliers():
    rng = np.random.default_rng(0)
    pose = np.array([1.5, -2.0, 2.5])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    offsets = rng.uniform(-3, 3, (12, 2))
    obj = offsets @ np.array([[c, -s], [s, c]]).T + pose[:2] + rng.normal(0, 0.01, (12, 2))
    obj[[2, 7]] += [[4.0, 1.0], [-3.0, 2.5]]          # two false detections
    fit = rigid_fit_camera(offsets, obj, inlier_m=0.2)
    assert fit is not None
    est, inl = fit
    np.testing.assert_allclose(est[:2], pose[:2], atol=0.02)
    assert abs((est[2] - pose[2] + np.pi) % (2 * np.pi) - np.pi) < np.deg2rad(0.5)
    assert inl.tolist() == [i not in (2, 7) for i in range(12)]
    assert rigid_fit_camera(offsets[:1], obj[:1], 0.2) is None


def _check(res, sc, truth, rms_m, yaw_deg):
    e = errors(res.poses, res.gauge, truth)
    assert set(res.poses) == {sc.camera_names[c] for c in np.unique(sc.cam)}
    assert e["rms_m"] < rms_m, e
    assert e["rms_yaw_deg"] < yaw_deg, e
    assert e["inside95"] >= 0.8, e
    return e


def test_isam2_poses_tower_cameras(gtsam):
    from track.isam2 import run_isam2

    sc, truth = small_tower()
    res = run_isam2(sc)
    _check(res, sc, truth, rms_m=0.05, yaw_deg=1.0)
    assert res.method == "isam2" and res.step_time_s.shape == (sc.steps,)
    assert res.trajectory.shape == (sc.steps, 2)
    tr = trajectory_in_gauge(truth, res.gauge)[: sc.steps]
    assert np.sqrt(np.mean(np.sum((res.trajectory - tr) ** 2, 1))) < 0.05


def test_isam2_with_false_detections(gtsam):
    from track.isam2 import run_isam2

    sc, truth = small_tower(false_rate=0.03)
    res = run_isam2(sc)
    _check(res, sc, truth, rms_m=0.05, yaw_deg=1.0)
    # the robust kernel leaves most false rows far from the fit
    flagged = ~res.accepted[truth["false_rows"]]
    assert flagged.mean() > 0.7


def test_isam2_reinitialises_a_wrongly_started_camera(gtsam):
    """An overhead camera whose first 10 rows are shifted by 150 px (a consistent but wrong
    track: the rigid fit accepts it) is initialised wrong; its later rows miss by far more
    than 10 sigma, it is re-initialised from them and ends up right."""
    from track.isam2 import run_isam2

    sc, truth = small_tower()
    names = sc.camera_names
    victim = next(c for c in np.unique(sc.cam) if c != sc.cam[0]
                  and sc.cameras[names[c]].tilt_rad > 1.5 and (sc.cam == c).sum() > 30)
    uv = sc.uv.copy()
    uv[np.flatnonzero(sc.cam == victim)[:10]] += [150.0, 0.0]
    bad = Scenario(sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std, sc.cameras,
                   sc.t, sc.cam, uv)
    res = run_isam2(bad)
    assert names[victim] in res.info["reinitialised"]
    e = errors(res.poses, res.gauge, truth)
    assert e["per_camera"][names[victim]]["err_m"] < 0.05, e["per_camera"][names[victim]]


def test_isam2_nothing_to_localise(gtsam):
    from track.isam2 import run_isam2

    sc, _ = small_tower()
    sky = Scenario(sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std, sc.cameras,
                   sc.t[:5], sc.cam[:5].copy(), np.tile([[320.0, -500.0]], (5, 1)))
    side = [c for c in range(len(sc.cameras))
            if sc.cameras[sc.camera_names[c]].tilt_rad < 1.0]
    sky.cam[:] = side[0]                      # a ray far above the image misses the plane
    with pytest.raises(SolverError, match="nothing to localise"):
        run_isam2(sky)


def test_isam2_rejects_unknown_kernel(gtsam):
    from track.isam2 import Isam2Options, run_isam2

    sc, _ = small_tower()
    with pytest.raises(ValueError, match="robust must be"):
        run_isam2(sc, Isam2Options(robust="tukey"))
