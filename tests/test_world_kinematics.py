"""drivers.kinematics: the head model every layer shares."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.kinematics import R0_SLAT, HeadKinematics, axis_angle, to_T


def _Rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _Ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_ideal_head_follows_the_slat_convention() -> None:
    # design section 3: R_wc = Rz(yaw) Ry(tilt) R0, tilt positive below the horizon.
    kin = HeadKinematics.ideal(position_m=(1.0, 2.0, 2.5), yaw_rad=0.3)
    T = kin.T_world_cam(0.2, 0.4)
    assert np.allclose(T[:3, :3], _Rz(0.5) @ _Ry(0.4) @ R0_SLAT, atol=1e-12)
    assert np.allclose(T[:3, 3], [1.0, 2.0, 2.5])
    forward = T[:3, 2]
    assert forward[2] < 0            # positive tilt looks down
    R, t = kin.rt_cam_world(0.2, 0.4)
    X = np.array([3.0, 1.0, 0.5])
    assert np.allclose(R @ X + t, np.linalg.inv(T)[:3, :3] @ X + np.linalg.inv(T)[:3, 3])
    assert np.allclose(-R.T @ t, kin.camera_centre(0.2, 0.4))


def test_non_ideal_head_composes_about_offset_axes() -> None:
    base = to_T(_Rz(0.7) @ _Ry(0.2), [4.0, 0.3, 2.6])
    cam = to_T(R0_SLAT @ axis_angle((1, 2, 3), 0.01), [0.02, -0.01, 0.04])
    kin = HeadKinematics(T_world_base=base, pan_axis=np.array([0.01, 0.0, 1.0]),
                         pan_point=np.array([0.0, 0.01, 0.0]),
                         tilt_axis=np.array([0.0, 1.0, 0.02]),
                         tilt_point=np.array([0.0, 0.0, 0.035]), T_tilt_cam=cam)
    pan, tilt = 0.4, -0.25

    def about(u, p, a):
        u = np.asarray(u, float) / np.linalg.norm(u)
        R = axis_angle(u, a)
        return to_T(R, np.asarray(p) - R @ np.asarray(p))

    want = base @ about([0.01, 0, 1], [0, 0.01, 0], pan) @ about([0, 1, 0.02], [0, 0, 0.035],
                                                                 tilt) @ cam
    assert np.allclose(kin.T_world_cam(pan, tilt), want, atol=1e-12)
    # Points on the pan axis stay put under pure pan (the tilt link carries the rest).
    p_world = (base @ np.array([0, 0.01, 0.0, 1]))[:3]
    T0, T1 = kin.T_world_cam(0.0, 0.0), kin.T_world_cam(1.0, 0.0)
    assert np.allclose(T1 @ np.linalg.inv(T0) @ np.append(p_world, 1), np.append(p_world, 1))
    # The offsets matter: the ideal head at the same mount gives another centre.
    ideal = HeadKinematics(T_world_base=base)
    assert np.linalg.norm(ideal.camera_centre(pan, tilt) - kin.camera_centre(pan, tilt)) > 0.02


def test_dict_round_trip_and_bad_input() -> None:
    kin = HeadKinematics.ideal((1, 2, 3), 0.5, 0.3, (0.01, 0.0, 0.03))
    again = HeadKinematics.from_dict(kin.to_dict())
    assert np.allclose(again.T_world_cam(0.3, 0.2), kin.T_world_cam(0.3, 0.2))
    with pytest.raises(ValueError, match="pan_axis"):
        HeadKinematics(pan_axis=np.zeros(3))
    with pytest.raises(ValueError, match="T_tilt_cam"):
        HeadKinematics(T_tilt_cam=np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="unknown"):
        HeadKinematics.from_dict({"pan_axs": [0, 0, 1]})
