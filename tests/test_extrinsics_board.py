"""The board route and metric scale: real OpenCV stereo chessboard and synthetic boards."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from extrinsics_helpers import DIST0, K0, look_at

from calibrate.board_extrinsics import BoardView, board_extrinsics, stereo_chessboard_baseline
from calibrate.extrinsics_file import CameraPose, Extrinsics
from calibrate.intrinsics_file import Intrinsics
from calibrate.multiview import rotation_angle_deg
from calibrate.scale import apply_scale, scale_from_baseline, scale_from_pattern
from drivers.errors import CalibrationError

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "opencv-stereo-chessboard"
if not DATA.exists():
    DATA = Path("/work/shared/data/opencv-stereo-chessboard")


@pytest.mark.skipif(not DATA.exists(), reason="shared stereo data missing")
def test_real_stereo_baseline_within_one_percent():
    T, report = stereo_chessboard_baseline(DATA)
    # OpenCV stereoCalibrate with fixed intrinsics: T = [-3.344, 0.042, 0.049] squares.
    assert abs(np.linalg.norm(T) / 3.344 - 1) < 0.01
    assert T[0] < -3.2 and abs(T[1]) < 0.2 and abs(T[2]) < 0.2
    assert report["rms_px"] < 0.6 and report["frames"] >= 12


def _board_points(cols=7, rows=5, square=0.12):
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return np.column_stack([g, np.zeros(len(g))])


def _rig(n=3):
    poses = {}
    for i in range(n):
        c = np.array([0.4 * i, -2.0, 1.0 + 0.1 * i])
        poses[f"cam{i}"] = look_at(c, np.array([0.2, 0.0, 1.0]))
    return poses


def _views(poses, n_frames=8, seed=0, skip=()):
    rng = np.random.default_rng(seed)
    obj = _board_points()
    views = []
    for f in range(n_frames):
        R_wb = cv2.Rodrigues(rng.normal(0, 0.3, 3) + np.array([np.pi / 2, 0, 0]))[0]
        t_wb = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.1, 3)
        Xw = obj @ R_wb.T + t_wb
        for name, (R, t) in poses.items():
            if (name, f) in skip:
                continue
            uv, _ = cv2.projectPoints(Xw, cv2.Rodrigues(R)[0], t, K0, DIST0)
            uv = uv.reshape(-1, 2) + rng.normal(0, 0.2, (len(obj), 2))
            views.append(BoardView(name, f, obj, uv))
    return views


def _intr(names):
    return {n: Intrinsics(n, (640, 480), K0, DIST0) for n in names}


def test_synthetic_board_route_recovers_metric_poses():
    poses = _rig(3)
    ext, report = board_extrinsics(_views(poses), _intr(poses))
    assert ext.scale == "metric" and report["rms_px"] < 0.4
    R0, t0 = poses["cam0"]
    for n, (R, t) in poses.items():
        R_rel, t_rel = R @ R0.T, t - R @ R0.T @ t0  # true pose relative to cam0
        est = ext.cameras[n]
        assert rotation_angle_deg(est.R_cam_world.T @ R_rel) < 0.1  # 0.2 px, 8 frames
        assert np.linalg.norm(est.t_cam_world - t_rel) < 2e-3  # metres


def test_camera_sharing_no_frame_is_reported():
    poses = _rig(3)
    # cam2 sees the board only in frames nobody else saw.
    skip = {(n, f) for f in range(8) for n in poses if (n == "cam2") != (f >= 6)}
    ext, report = board_extrinsics(_views(poses, skip=skip), _intr(poses))
    assert "cam2" in report["unlinked"] and "cam2" not in ext.cameras


def test_board_route_errors():
    poses = _rig(2)
    views = _views(poses)
    with pytest.raises(CalibrationError, match="no intrinsics"):
        board_extrinsics(views, _intr(["cam0"]))
    with pytest.raises(CalibrationError, match="1 camera"):
        board_extrinsics([v for v in views if v.camera == "cam0"], _intr(poses))


def test_scale_from_pattern_and_baseline():
    poses = _rig(3)
    s_true = 0.37
    rel = Extrinsics({n: CameraPose(R, s_true * t) for n, (R, t) in poses.items()})
    obj = _board_points()
    R_wb = cv2.Rodrigues(np.array([np.pi / 2, 0.1, 0.0]))[0]
    Xw = obj @ R_wb.T + [0.1, 0.0, 1.0]
    rng = np.random.default_rng(1)
    sightings = {}
    for n, (R, t) in poses.items():
        uv, _ = cv2.projectPoints(Xw, cv2.Rodrigues(R)[0], t, K0, DIST0)
        sightings[n] = (obj, uv.reshape(-1, 2) + rng.normal(0, 0.2, (len(obj), 2)))
    s, rep = scale_from_pattern(rel, _intr(poses), sightings)
    assert abs(s * s_true - 1) < 0.01 and rep["points"] == len(obj)
    metric = apply_scale(rel, s)
    assert metric.scale == "metric"
    d_true = np.linalg.norm(-poses["cam0"][0].T @ poses["cam0"][1]
                            + poses["cam1"][0].T @ poses["cam1"][1])
    assert abs(scale_from_baseline(rel, "cam0", "cam1", d_true) * s_true - 1) < 1e-9
    with pytest.raises(CalibrationError, match="posed camera"):
        scale_from_pattern(rel, _intr(poses), {"cam0": sightings["cam0"]})


@pytest.mark.skipif(not DATA.exists(), reason="shared stereo data missing")
def test_real_stereo_with_reference_intrinsics_matches_stereo_calibrate():
    from calibrate.boards import detect_chessboard
    from calibrate.targets import ChessboardTarget

    # The intrinsics the data's README measured (k1, k2, p1, p2), fixed as in its
    # stereoCalibrate run, which gives T = [-3.344, 0.042, 0.049] squares.
    K = {"left": [[536.46, 0, 342.37], [0, 536.41, 235.55], [0, 0, 1]],
         "right": [[542.27, 0, 328.31], [0, 541.53, 246.99], [0, 0, 1]]}
    D = {"left": [-0.2786, 0.0672, 0.0018, -0.0003], "right": [-0.2777, 0.0886, -0.0006, 0.0013]}
    intr = {c: Intrinsics(c, (640, 480), np.array(K[c]), np.array(D[c])) for c in K}
    target = ChessboardTarget(9, 6, 1.0)
    views = []
    for i, lf in enumerate(sorted(DATA.glob("left*.jpg"))):
        for cam, f in (("left", lf), ("right", DATA / lf.name.replace("left", "right"))):
            r = detect_chessboard(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), target)
            if r is not None:
                views.append(BoardView(cam, i, r[0], r[1]))
    ext, _ = board_extrinsics(views, intr, reference="left")
    T = ext.cameras["right"].t_cam_world
    assert np.linalg.norm(T - [-3.344, 0.042, 0.049]) < 0.01  # squares (0.3 % of |T|)
    assert rotation_angle_deg(ext.cameras["right"].R_cam_world) == pytest.approx(0.31, abs=0.05)
