"""Head kinematics fitted from poses at several pan/tilt angles predict unseen angles."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibrate.head_fit import HeadSample, fit_head
from calibrate.multiview import rotation_angle_deg
from drivers.errors import CalibrationError
from drivers.kinematics import R0_SLAT, HeadKinematics, axis_angle, to_T


def _true_head() -> HeadKinematics:
    # A real head: tilt axis 1.5 deg off perpendicular and 2 cm from the pan axis, the camera
    # 4 cm in front of the tilt axis and 1 deg off.
    return HeadKinematics(
        T_world_base=to_T(axis_angle((0, 0, 1), 0.7) @ axis_angle((1, 0, 0), 0.02),
                          (2.0, 1.0, 2.4)),
        tilt_axis=axis_angle((1, 0, 0), np.radians(1.5)) @ np.array([0, 1.0, 0]),
        tilt_point=np.array([0.02, 0.0, 0.05]),
        T_tilt_cam=to_T(axis_angle((0, 1, 0), np.radians(1.0)) @ R0_SLAT, (0.04, 0.0, 0.01)))


def _samples(kin, angles, rng, rot_noise_rad=2e-4, pos_noise_m=5e-4):
    out = []
    for pan, tilt in angles:
        R, t = kin.rt_cam_world(pan, tilt)
        R = cv2.Rodrigues(rng.normal(0, rot_noise_rad, 3))[0] @ R
        c = -R.T @ t + rng.normal(0, pos_noise_m, 3)
        out.append(HeadSample(pan, tilt, R, -R @ c))
    return out


def test_fit_predicts_unseen_angles():
    rng = np.random.default_rng(0)
    kin = _true_head()
    grid = [(p, t) for p in np.radians([-40, 0, 40]) for t in np.radians([-20, 10, 35])]
    fit, rep = fit_head(_samples(kin, grid, rng))
    assert rep["rms_rot_deg"] < 0.03 and rep["rms_pos_m"] < 1.5e-3
    for pan, tilt in np.radians([[25, -5], [-55, 30], [60, 40]]):
        R_t, t_t = kin.rt_cam_world(pan, tilt)
        R_p, t_p = fit.rt_cam_world(pan, tilt)
        assert rotation_angle_deg(R_t.T @ R_p) < 0.05
        assert np.linalg.norm(-R_t.T @ t_t + R_p.T @ t_p) < 3e-3  # metres
    # An ideal-head model (no offsets) would be off by centimetres at the same angles.
    ideal = HeadKinematics(T_world_base=fit.T_world_base)
    R_i, t_i = ideal.rt_cam_world(np.radians(60), np.radians(40))
    R_t, t_t = kin.rt_cam_world(np.radians(60), np.radians(40))
    assert np.linalg.norm(-R_t.T @ t_t + R_i.T @ t_i) > 0.02


def test_fit_rejects_too_few_or_degenerate_samples():
    rng = np.random.default_rng(1)
    kin = _true_head()
    with pytest.raises(CalibrationError, match="at least 4"):
        fit_head(_samples(kin, [(0, 0), (0.1, 0.1)], rng))
    with pytest.raises(CalibrationError, match="spread"):
        fit_head(_samples(kin, [(p, 0.0) for p in np.radians([-30, 0, 30, 50])], rng))


def test_fit_from_board_pixels():
    """From detected board corners at nine head angles to a model that predicts a tenth."""
    from calibrate.head_fit import samples_from_board
    from calibrate.intrinsics_file import Intrinsics

    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    dist = np.array([-0.1, 0.02, 0, 0])
    intr = Intrinsics("cam0", (640, 480), K, dist)
    # The board is the world: a 0.9 x 0.6 m grid 2 m in front of the head, facing it.
    g = np.mgrid[0:10, 0:7].T.reshape(-1, 2) * 0.1
    board = np.column_stack([g[:, 0] - 0.45, np.zeros(len(g)), g[:, 1] - 0.3])
    kin = HeadKinematics(
        T_world_base=to_T(axis_angle((0, 0, 1), np.pi / 2), (0.0, -2.0, 0.0)),  # looks at +y
        tilt_axis=axis_angle((1, 0, 0), np.radians(1.0)) @ np.array([0, 1.0, 0]),
        tilt_point=np.array([0.01, 0.0, 0.03]),
        T_tilt_cam=to_T(R0_SLAT, (0.03, 0.0, 0.0)))
    rng = np.random.default_rng(2)
    sightings = []
    for pan in np.radians([-8, 0, 8]):
        for tilt in np.radians([-6, 0, 6]):
            R, t = kin.rt_cam_world(pan, tilt)
            uv, _ = cv2.projectPoints(board, cv2.Rodrigues(R)[0], t, K, dist)
            sightings.append((pan, tilt, board, uv.reshape(-1, 2) + rng.normal(0, 0.1, (70, 2))))
    fit, rep = fit_head(samples_from_board(sightings, intr))
    assert rep["samples"] == 9
    pan, tilt = np.radians([5.0, -3.0])
    R_t, t_t = kin.rt_cam_world(pan, tilt)
    R_p, t_p = fit.rt_cam_world(pan, tilt)
    assert rotation_angle_deg(R_t.T @ R_p) < 0.05
    assert np.linalg.norm(-R_t.T @ t_t + R_p.T @ t_p) < 0.01
