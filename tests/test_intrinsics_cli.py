"""``rig pattern`` and ``rig intrinsics`` end to end (recordings of real and synthetic views)."""

from __future__ import annotations

import glob
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from intrinsics_helpers import K_TRUE, plane_homography, plane_poses, warp_view, write_recording

from calibrate.intrinsics_file import read_intrinsics
from rig.cli import main

DATA = "/work/shared/data/opencv-stereo-chessboard"


@pytest.fixture(scope="module")
def chess_rec(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    files = sorted(glob.glob(f"{DATA}/left*.jpg"))
    write_recording(d, "left", [cv2.imread(f) for f in files],
                    [Path(f).stem + ".png" for f in files])
    return d


def test_intrinsics_from_a_chessboard_recording(chess_rec, tmp_path, capsys):
    out = tmp_path / "left.json"
    code = main(["intrinsics", str(chess_rec), "--camera", "left", "--target", "chessboard:9x6:1",
                 "--out", str(out), "--export-yaml", str(tmp_path / "left.yml"),
                 "--export-ros", str(tmp_path / "ros.yaml"), "--plot", str(tmp_path / "res.png"),
                 "--rerun", str(tmp_path / "res.rrd"), "-q"])
    assert code == 0
    intr = read_intrinsics(out)
    assert intr.camera == "left" and intr.image_size == (640, 480)
    assert intr.K[0, 0] == pytest.approx(536.5, rel=0.01)
    doc = json.loads(out.read_text())
    assert doc["rms_px"] <= 0.41 and doc["views_used"] == 13
    assert set(doc["std"]) == {"fx", "fy", "cx", "cy", "dist"} and 0 < doc["std"]["fx"] < 2
    assert len(doc["dist"]) == 5
    fs = cv2.FileStorage(str(tmp_path / "left.yml"), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("camera_matrix").mat(), intr.K)
    assert "distortion_model: plumb_bob" in (tmp_path / "ros.yaml").read_text()
    png = cv2.imread(str(tmp_path / "res.png"))
    assert png is not None and png.shape[1] > 800
    assert (tmp_path / "res.rrd").stat().st_size > 1000
    assert "fx 53" in capsys.readouterr().out


def test_intrinsics_json_output(chess_rec, tmp_path, capsys):
    code = main(["intrinsics", str(chess_rec), "--camera", "left", "--target", "chessboard:9x6:1",
                 "--out", str(tmp_path / "l.json"), "--json", "-q", "--max-views", "8"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["views_used"] <= 8 and doc["camera"] == "left"


@pytest.mark.parametrize("argv, code, message", [
    (["--camera", "right", "--target", "chessboard:9x6:1"], 2, "no camera 'right'"),
    (["--camera", "left", "--target", "chessboard:9x6"], 2, "COLSxROWS:SQUARE_M"),
    (["--camera", "left", "--target", "charuco:5x7:0.04:0.03:DICT_5X5_100"], 1,
     "found in 0 of 13 frames"),
])
def test_intrinsics_errors(chess_rec, tmp_path, capsys, argv, code, message):
    assert main(["intrinsics", str(chess_rec), *argv, "--out", str(tmp_path / "x.json"),
                 "-q"]) == code
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.json").exists()


def test_corrupt_frame_and_missing_recording(chess_rec, tmp_path, capsys):
    import shutil
    d = tmp_path / "rec"
    shutil.copytree(chess_rec, d)
    (d / "left" / "left03.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    assert main(["intrinsics", str(d), "--camera", "left", "--target", "chessboard:9x6:1",
                 "--out", str(tmp_path / "x.json")]) == 2
    assert "left03.png" in capsys.readouterr().err
    assert main(["intrinsics", str(tmp_path / "nope"), "--camera", "left", "--target",
                 "chessboard:9x6:1", "--out", str(tmp_path / "x.json")]) == 2
    assert "no such recording" in capsys.readouterr().err


def test_pattern_command_and_pattern_intrinsics(tmp_path, capsys):
    pat = tmp_path / "pat"
    assert main(["pattern", "--out", str(pat), "--width-px", "1024", "--height-px", "640",
                 "--pixel-pitch-mm", "0.3", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["features"] > 1000 and (pat / "pattern_features.npz").exists()
    assert json.loads((pat / "pattern.json").read_text())["pixel_pitch_mm"] == 0.3
    img = cv2.imread(str(pat / "pattern.png"), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (640, 1024)
    # Distortion-free views (fast to make): the pipeline must recover K from them.
    frames = []
    for R, t in plane_poses(8, (1024 * 0.3e-3, 640 * 0.3e-3), K_TRUE, (640, 480), seed=2):
        frames.append(warp_view(img, plane_homography(K_TRUE, R, t, 0.3e-3), (640, 480)))
    frames.append(np.full((480, 640), 30, np.uint8))  # a frame without the screen
    write_recording(tmp_path / "rec", "cam0", frames)
    out = tmp_path / "cam0.json"
    assert main(["intrinsics", str(tmp_path / "rec"), "--camera", "cam0", "--target",
                 str(pat / "pattern.json"), "--out", str(out), "--k3", "off", "-q"]) == 0
    intr = read_intrinsics(out)
    assert np.allclose(intr.K, K_TRUE, atol=0.3)
    assert np.abs(intr.dist).max() < 2e-3
    assert intr.extra["views_used"] == 8 and intr.extra["rms_px"] < 0.05
    # The same frames as a live camera, with the pattern page served (loopback) and driven.
    capsys.readouterr()
    assert main(["intrinsics", f"replay://{tmp_path / 'rec'}#cam0", "--live", "--display",
                 "--camera", "cam0", "--target", str(pat), "--out", str(out), "--k3", "off"]) == 0
    err = capsys.readouterr().err
    assert "pattern page: http://127.0.0.1:" in err and "/t/" in err
    assert np.allclose(read_intrinsics(out).K, K_TRUE, atol=0.5)


def test_pattern_command_rejects_bad_sizes(tmp_path, capsys):
    assert main(["pattern", "--out", str(tmp_path / "p"), "--width-px", "0", "--height-px",
                 "600", "--pixel-pitch-mm", "0.2"]) == 2
    assert "--width-px" in capsys.readouterr().err


def test_live_mode_on_a_replayed_camera(chess_rec, tmp_path, capsys):
    out = tmp_path / "live.json"
    code = main(["intrinsics", f"replay://{chess_rec}#left", "--live", "--camera", "left",
                 "--target", "chessboard:9x6:1", "--out", str(out), "--focal-std", "0.01",
                 "--centre-std-px", "2"])
    assert code == 0
    err = capsys.readouterr().err
    assert "coverage" in err and "views 3" in err
    # 13 frames of a board held near the centre do not cover 70 % of the image: the command
    # says so and still writes its best estimate.
    assert "warning: stopped after 13 frames" in err and "coverage" in err.splitlines()[-1]
    intr = read_intrinsics(out)
    assert intr.K[0, 0] == pytest.approx(536.5, rel=0.02)
    assert main(["intrinsics", f"replay://{chess_rec}#left", "--live", "--display", "--camera",
                 "left", "--target", "chessboard:9x6:1", "--out", str(out)]) == 2
    assert "--display shows the LCD pattern" in capsys.readouterr().err
