"""Boards (chessboard, ChArUco), target specs, exports; the real OpenCV chessboard images."""

from __future__ import annotations

import glob

import cv2
import numpy as np
import pytest
from intrinsics_helpers import IMAGE_SIZE, K_TRUE, plane_homography, plane_poses, warp_view

from calibrate.boards import BoardDetector, detect_chessboard
from calibrate.exports import opencv_yaml, ros_camera_info_yaml
from calibrate.intrinsics import View, calibrate_views
from calibrate.intrinsics_file import Intrinsics
from calibrate.targets import CharucoTarget, ChessboardTarget, PatternTarget, parse_target
from drivers.errors import UsageError

DATA = "/work/shared/data/opencv-stereo-chessboard"


def test_real_chessboard_images_match_opencv():
    target = parse_target("chessboard:9x6:1")
    views = []
    for f in sorted(glob.glob(f"{DATA}/left*.jpg")):
        r = detect_chessboard(cv2.imread(f), target)
        assert r is not None, f
        views.append(View(r[0], r[1], f))
    assert len(views) == 13
    res = calibrate_views(views, (640, 480), k3=False)
    assert res.rms_px <= 0.41
    assert res.K[0, 0] == pytest.approx(536.5, rel=0.01)
    assert res.K[1, 1] == pytest.approx(536.4, rel=0.01)
    assert res.K[0, 2] == pytest.approx(342.4, abs=3) and res.K[1, 2] == pytest.approx(235.5, abs=3)


@pytest.mark.parametrize("spec, message", [
    ("chessboard:9x6", "chessboard:COLSxROWS:SQUARE_M"),
    ("chessboard:9by6:0.02", "COLSxROWS"),
    ("chessboard:9x6:-1", "positive length"),
    ("chessboard:6x6:0.02", "COLS != ROWS"),
    ("charuco:5x7:0.04:0.03", "charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT"),
    ("charuco:5x7:0.04:0.05:DICT_5X5_100", "smaller than"),
    ("charuco:5x7:0.04:0.03:DICT_NOPE", "unknown ArUco dictionary"),
    ("charuco:30x30:0.04:0.03:DICT_4X4_50", "needs 450 markers"),
    ("charuco:5x7:abc:0.03:DICT_5X5_100", "square size"),
    ("nothing.json", "no such pattern file"),
    ("board", "expected DIR/pattern.json"),
])
def test_bad_target_specs_are_one_line_usage_errors(spec, message):
    with pytest.raises(UsageError, match=message) as e:
        parse_target(spec)
    assert "\n" not in str(e.value)


def test_good_target_specs(tmp_path):
    assert parse_target("chessboard:9x6:0.025") == ChessboardTarget(9, 6, 0.025)
    t = parse_target("charuco:5x7:0.04:0.03:DICT_5X5_100")
    assert t == CharucoTarget(5, 7, 0.04, 0.03, "DICT_5X5_100")
    assert t.spec == "charuco:5x7:0.04:0.03:DICT_5X5_100"
    (tmp_path / "pattern.json").write_text("{}")
    assert parse_target(str(tmp_path)) == PatternTarget(tmp_path / "pattern.json")


def _board_view(tex, pitch, seed):
    size = (tex.shape[1] * pitch, tex.shape[0] * pitch)
    R, t = plane_poses(1, size, K_TRUE, IMAGE_SIZE, seed=seed, depth_m=(0.3, 0.35),
                       max_tilt_deg=30)[0]
    H = plane_homography(K_TRUE, R, t, pitch)
    return warp_view(tex, H, IMAGE_SIZE), H


def _to_image(H, xy):
    X = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return X[:, :2] / X[:, 2:]


def test_charuco_corners_are_sub_pixel():
    target = parse_target("charuco:5x7:0.04:0.03:DICT_5X5_100")
    det = BoardDetector(target)
    px_per_sq = 60
    tex = det.board.generateImage((5 * px_per_sq, 7 * px_per_sq), marginSize=0, borderBits=1)
    pitch = 0.04 / px_per_sq
    n_ok = 0
    for seed in range(3):
        img, H = _board_view(tex, pitch, seed)
        r = det.detect(img)
        if r is None:
            continue
        obj, xy = r
        # Board corner (x, y) m is texture coordinate x / pitch - 0.5 (pixel centres).
        truth = _to_image(H, obj[:, :2] / pitch - 0.5)
        e = np.linalg.norm(xy - truth, axis=1)
        assert e.max() < 0.3, e.max()
        n_ok += 1
    assert n_ok >= 2
    assert det.detect(np.full((480, 640), 200, np.uint8)) is None


def test_chessboard_corners_are_sub_pixel():
    target = ChessboardTarget(9, 6, 0.025)
    sq = 40
    tex = np.full((7 * sq + 80, 10 * sq + 80), 255, np.uint8)
    for r in range(7):
        for c in range(10):
            if (r + c) % 2 == 0:
                tex[40 + r * sq:40 + (r + 1) * sq, 40 + c * sq:40 + (c + 1) * sq] = 0
    img, H = _board_view(tex, 0.025 / sq, 4)
    obj, xy = detect_chessboard(img, target)
    tex_xy = np.mgrid[1:10, 1:7].T.reshape(-1, 2) * sq + 40 - 0.5
    truth = _to_image(H, tex_xy)
    # findChessboardCorners may start at either end of the board.
    e = min(np.linalg.norm(xy - truth, axis=1).max(),
            np.linalg.norm(xy[::-1] - truth, axis=1).max())
    assert e < 0.15
    assert np.allclose(obj[1] - obj[0], [0.025, 0, 0])
    assert detect_chessboard(np.full((480, 640), 90, np.uint8), target) is None


def test_exports_round_trip():
    K = np.array([[500.0, 0, 320.5], [0, 501.0, 240.25], [0, 0, 1]])
    dist = np.array([-0.3, 0.1, 0.001, -0.002, 0.01])
    intr = Intrinsics("cam0", (640, 480), K, dist, {"rms_px": 0.12})
    fs = cv2.FileStorage(opencv_yaml(intr), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    assert np.allclose(fs.getNode("camera_matrix").mat(), K)
    assert np.allclose(fs.getNode("distortion_coefficients").mat().ravel(), dist)
    assert int(fs.getNode("image_width").real()) == 640
    ros = ros_camera_info_yaml(intr)
    lines = dict(line.split(": ", 1) for line in ros.splitlines() if ": " in line
                 and not line.startswith(" "))
    assert lines["image_width"] == "640" and lines["distortion_model"] == "plumb_bob"
    assert "data: [500.0, 0.0, 320.5, 0.0, 501.0, 240.25, 0.0, 0.0, 1.0]" in ros
    assert "data: [500.0, 0.0, 320.5, 0.0, 0.0, 501.0, 240.25, 0.0, 0.0, 0.0, 1.0, 0.0]" in ros
