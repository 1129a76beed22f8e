"""Bundle adjustment, triplets, registration and the geometry solver on synthetic rigs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from extrinsics_helpers import arc_rig

from calibrate.bundle import _Layout, bundle_adjust, jacobian, residuals_px
from calibrate.multiview import align_similarity, gauge_errors
from calibrate.registration import Thresholds, cycle_check, register
from calibrate.scene_solve import solve_tracks
from calibrate.triplets import Triplet, choose_triplets, reconstruct_triplet, two_view


def _small_problem(seed=0):
    rng = np.random.default_rng(seed)
    C, P = 4, 40
    rv = rng.normal(0, 0.2, (C, 3))
    tv = rng.normal(0, 0.5, (C, 3)) + np.array([0, 0, 6])
    X = rng.normal(0, 1.0, (P, 3))
    cam = np.repeat(np.arange(C), P)
    pt = np.tile(np.arange(P), C)
    return rv, tv, X, cam, pt


def test_jacobian_matches_finite_differences():
    rv, tv, X, cam, pt = _small_problem()
    focal = np.array([500.0, 510, 490, 505])
    xy = np.zeros((len(cam), 2))
    lay = _Layout(len(rv), len(X), np.array([0]))
    x0 = lay.pack(rv, tv, X)

    def fun(x):
        return residuals_px(*lay.unpack(x, rv, tv), cam, pt, xy, focal).ravel()

    J = jacobian(rv, tv, X, cam, pt, focal, lay).toarray()
    h = 1e-6
    J_fd = np.empty_like(J)
    for k in range(len(x0)):
        e = np.zeros_like(x0)
        e[k] = h
        J_fd[:, k] = (fun(x0 + e) - fun(x0 - e)) / (2 * h)
    assert np.abs(J - J_fd).max() < 1e-4 * max(1.0, np.abs(J).max())
    # The fixed camera has no columns.
    assert J.shape[1] == 6 * (len(rv) - 1) + 3 * len(X)


@pytest.mark.parametrize("solver", ["schur", "scipy"])
def test_bundle_adjust_recovers_truth_with_outliers(solver):
    rv, tv, X, cam, pt = _small_problem(1)
    focal = np.full(len(rv), 500.0)
    rng = np.random.default_rng(2)
    R = np.array([cv2.Rodrigues(r)[0] for r in rv])
    Xc = np.einsum("mij,mj->mi", R[cam], X[pt]) + tv[cam]
    xy = Xc[:, :2] / Xc[:, 2:3] + rng.normal(0, 0.2 / 500, (len(cam), 2))
    bad = rng.choice(len(cam), 8, replace=False)
    xy[bad] += 20 / 500  # 20 px outliers
    fixed = (0, 1)  # two fixed cameras fix the scale too
    rv0 = rv + rng.normal(0, 0.01, rv.shape)
    tv0 = tv + rng.normal(0, 0.05, tv.shape)
    rv0[list(fixed)], tv0[list(fixed)] = rv[list(fixed)], tv[list(fixed)]
    res = bundle_adjust(rv0, tv0, X + rng.normal(0, 0.05, X.shape), cam, pt, xy, focal,
                        fixed_cameras=fixed, solver=solver, max_iter=100)
    assert not res.inliers[bad].any()
    assert res.inliers.sum() == len(cam) - len(bad)
    assert res.rms_px < 0.3
    assert np.abs(res.rvecs - rv).max() < 2e-3
    # least_squares' LSMR steps converge more slowly: same optimum, looser stop.
    assert np.abs(res.points - X).max() < (0.02 if solver == "schur" else 0.05)


def test_similarity_closed_form():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(30, 3))
    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.5]))[0]
    dst = 2.5 * src @ R.T + [1, 2, 3]
    s, R_, t_ = align_similarity(src, dst)
    assert abs(s - 2.5) < 1e-9 and np.abs(R_ - R).max() < 1e-9
    assert np.abs(t_ - [1, 2, 3]).max() < 1e-9


def test_triplet_reconstruction_accuracy():
    rig = arc_rig(4, seed=4)
    tris = choose_triplets(rig.tracks)
    assert tris and tris[0][1] >= 100
    tri = tris[0][0]
    rec = reconstruct_triplet(rig.tracks, tri)
    assert rec.ok, rec.reason
    e = gauge_errors(rec.R, rec.t, rig.R[list(tri)], rig.t[list(tri)])
    # 0.3 px noise, 12 deg apart: the triplet is good to a few hundredths of a degree.
    assert e["rot_deg"].max() < 0.1
    assert e["centre_rel"].max() < 0.01


def test_arc_solver_all_cameras_accurate():
    rig = arc_rig(7, seed=5)
    sol = solve_tracks(rig.tracks)
    assert set(sol.poses) == set(rig.names) and not sol.unlinked
    names = rig.names
    e = gauge_errors(np.array([sol.poses[n][0] for n in names]),
                     np.array([sol.poses[n][1] for n in names]), rig.R, rig.t)
    assert np.median(e["rot_deg"]) < 0.1
    assert e["centre_rel"].max() < 0.005
    assert 0.2 < sol.rms_px < 0.45  # the 0.3 px noise per axis


def _perturbed(rec: Triplet, deg: float) -> Triplet:
    """``rec`` with its third camera turned by ``deg`` (a badly estimated triplet)."""
    R = rec.R.copy()
    R[2] = cv2.Rodrigues(np.radians([deg, 0, 0]))[0] @ R[2]
    return Triplet(rec.cams, R, rec.t.copy(), rec.track_ids, rec.X, rec.rms_px)


def test_bad_triplet_is_detected_and_left_out():
    rig = arc_rig(6, seed=6)
    recs = [reconstruct_triplet(rig.tracks, tri) for tri, _ in choose_triplets(rig.tracks)]
    assert all(r.ok for r in recs)
    k = next(i for i, r in enumerate(recs) if r.cams == [1, 2, 3])
    recs[k] = _perturbed(recs[k], 3.0)
    # Alone, the vote is a tie (one neighbour agrees, one does not): nobody is blamed ...
    assert cycle_check(recs, Thresholds()) == {}
    # ... the shared pair's own two-view geometry settles it.
    bad = cycle_check(recs, Thresholds(), lambda a, b: two_view(rig.tracks, a, b))
    assert list(bad) == [k]
    assert "two-view" in bad[k]
    # Registration itself refuses the bad triplet too (reprojection / shared camera poses).
    base = next(r for r in recs if r.cams == [0, 1, 2])
    merged, why = register(base, recs[k], rig.tracks, Thresholds())
    assert merged is None and why


def test_solver_survives_a_corrupt_triplet(monkeypatch):
    rig = arc_rig(6, seed=7)
    import calibrate.scene_solve as S

    real = S.reconstruct_triplet

    def corrupt(tracks, tri, **kw):
        rec = real(tracks, tri, **kw)
        return _perturbed(rec, 4.0) if tuple(tri) == (2, 3, 4) else rec

    monkeypatch.setattr(S, "reconstruct_triplet", corrupt)
    sol = S.solve_tracks(rig.tracks)
    assert any(c == ["cam2", "cam3", "cam4"] for c, _ in sol.rejected)
    assert set(sol.poses) == set(rig.names)
    e = gauge_errors(np.array([sol.poses[n][0] for n in rig.names]),
                     np.array([sol.poses[n][1] for n in rig.names]), rig.R, rig.t)
    assert e["rot_deg"].max() < 0.2


def test_unlinked_camera_is_reported_with_reason():
    rig = arc_rig(5, seed=8)
    # Camera 4 keeps only 10 observations: too few to be linked.
    tr = rig.tracks
    idx4 = np.flatnonzero(tr.cam == 4)
    keep = np.ones(len(tr.cam), bool)
    keep[idx4[10:]] = False
    sol = solve_tracks(tr.subset(keep))
    assert "cam4" in sol.unlinked and "cam4" not in sol.poses
    assert "fewer than 30" in sol.unlinked["cam4"]
    assert len(sol.poses) == 4


def test_five_point_solver_failure_means_no_geometry(monkeypatch):
    """OpenCV's solvePoly assertion (seen on real pairs) must not abort the calibration."""
    from calibrate import multiview
    from calibrate.scene_features import CameraFeatures, match_pair

    def boom(*a, **k):
        raise cv2.error("solvePoly: std::abs(coeffs[n].re) + std::abs(coeffs[n].im) > "
                        "DBL_EPSILON")

    monkeypatch.setattr(multiview.cv2, "findEssentialMat", boom)
    rng = np.random.default_rng(9)
    desc = rng.random((60, 128)).astype(np.float32)
    f = CameraFeatures(rng.uniform(0, 400, (60, 2)), desc, np.full(60, 3.0), np.zeros(60),
                       np.zeros((10, 10), np.uint8))
    K = np.array([[300.0, 0, 200], [0, 300, 150], [0, 0, 1]])
    assert match_pair(f, f, K, np.zeros(4), K, np.zeros(4)).shape == (0, 2)
    rig = arc_rig(4, seed=10)
    rec = reconstruct_triplet(rig.tracks, (0, 1, 2))
    assert not rec.ok and "no essential matrix" in rec.reason


def test_no_usable_triplet_is_a_calibration_error():
    from drivers.errors import CalibrationError

    rig = arc_rig(3, seed=11)
    # Only two cameras share points: no triplet at all.
    tr = rig.tracks.subset(rig.tracks.cam != 2)
    with pytest.raises(CalibrationError, match="no consistent camera triplet"):
        solve_tracks(tr)
