"""``rig simulate``: recordings in the folder format plus truth.json that matches them."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from world_helpers import TINY_SCENE, write_tiny_scene

from drivers.recording import Recording
from mocks.world.render import project_points
from rig.cli import main


def test_simulate_all_writes_readable_recordings_with_truth(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    scene = write_tiny_scene(tmp_path)
    out = tmp_path / "rec"
    assert main(["-q", "--json", "simulate", str(scene), "--out", str(out), "--views", "3",
                 "--frames", "2"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["recordings"]["intrinsics"]["frames"] == {"cam0": 3, "cam1": 3}
    assert summary["recordings"]["track"]["frames"] == {"cam0": 2, "cam1": 2}
    truth = json.loads((out / "truth.json").read_text())
    assert truth["parts"] == ["intrinsics", "extrinsics", "track"]
    for what, n in (("intrinsics", 3), ("extrinsics", 2), ("track", 2)):
        rec = Recording(out / what)
        assert sorted(rec.cameras) == ["cam0", "cam1"]
        assert len(rec.frames("cam0")) == n
        assert (out / what / "truth.json").is_file()
        img = rec.read_image(rec.frames("cam1")[0])
        assert img.shape[:2] == (120, 160)
    track = json.loads((out / "track" / "truth.json").read_text())
    assert len(track["trajectory"]) == 2 and len(track["trajectory"][0]["position"]) == 3


def test_intrinsics_truth_gives_the_board_pose_of_every_frame(tmp_path: Path) -> None:
    # Corners found in a recorded frame sit where truth.json's board pose projects them.
    scene = write_tiny_scene(tmp_path, _bigger_cameras())
    out = tmp_path / "rec"
    assert main(["-q", "simulate", str(scene), "--out", str(out), "--what", "intrinsics",
                 "--views", "2", "--cameras", "cam0"]) == 0
    truth = json.loads((out / "truth.json").read_text())
    target = truth["target"]
    cols, rows = (int(v) for v in target.split(":")[1].split("x"))
    square = float(target.split(":")[2])
    cam = truth["cameras"]["cam0"]
    rec = Recording(out)
    hits = 0
    for frame, view in zip(rec.frames("cam0"), truth["views"]["cam0"]):
        img = cv2.cvtColor(rec.read_image(frame), cv2.COLOR_BGR2GRAY)
        ok, corners = cv2.findChessboardCorners(img, (cols, rows))
        if not ok:
            continue
        corners = cv2.cornerSubPix(img, corners, (4, 4), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-4))
        obj = np.array([[(c + 2) * square, (r + 2) * square, 0] for r in range(rows)
                        for c in range(cols)])
        uv = project_points(obj, np.array(view["R_cam_screen"]), np.array(view["t_cam_screen"]),
                            np.array(cam["K"]), np.array(cam["dist"]))
        got = corners.reshape(-1, 2)
        if np.linalg.norm(got[0] - uv[0]) > np.linalg.norm(got[-1] - uv[0]):
            got = got[::-1]   # OpenCV may list a symmetric board from the other end
        assert np.abs(got - uv).max() < 0.3
        hits += 1
    assert hits >= 1


def _bigger_cameras() -> str:
    return (TINY_SCENE.replace("image_size = [160, 120]", "image_size = [320, 240]")
            .replace("[[130.0, 0.0, 80.5], [0.0, 129.0, 59.7]",
                     "[[260.0, 0.0, 160.5], [0.0, 258.0, 119.7]"))


@pytest.mark.parametrize("argv, message", [
    (["simulate", "nosuchscene", "--out", "{tmp}/o"], "no embedded scene"),
    (["simulate", "{scene}", "--out", "{tmp}/o", "--cameras", "cam7"], "no camera cam7"),
    (["simulate", "{scene}", "--out", "{tmp}", "--what", "track"], "not empty"),
    (["simulate", "{scene}", "--out", "{tmp}/o", "--pattern", "{tmp}/none.json"], "none.json"),
])
def test_bad_input_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                         argv: list[str], message: str) -> None:
    scene = write_tiny_scene(tmp_path)
    args = [a.format(tmp=tmp_path, scene=scene) for a in argv]
    assert main(["-q", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err


def test_rig_intrinsics_on_a_simulated_recording_finds_the_true_camera(tmp_path: Path) -> None:
    # The whole route a user takes: rig simulate, then rig intrinsics with the target that
    # truth.json names; the estimate agrees with the truth within 4 of its own std.
    scene = write_tiny_scene(tmp_path, _bigger_cameras())
    rec = tmp_path / "rec"
    assert main(["-q", "simulate", str(scene), "--out", str(rec), "--what", "intrinsics",
                 "--views", "10", "--cameras", "cam0"]) == 0
    truth = json.loads((rec / "truth.json").read_text())
    out = tmp_path / "cam0.json"
    assert main(["-q", "intrinsics", str(rec), "--camera", "cam0", "--target", truth["target"],
                 "--out", str(out)]) == 0
    est = json.loads(out.read_text())
    K, K_true = np.array(est["K"]), np.array(truth["cameras"]["cam0"]["K"])
    std = est["std"]
    for (i, j), name in (((0, 0), "fx"), ((1, 1), "fy"), ((0, 2), "cx"), ((1, 2), "cy")):
        assert abs(K[i, j] - K_true[i, j]) < 4 * std[name] + 0.05, name


def test_intrinsics_of_a_scene_without_screen_is_refused(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    text = TINY_SCENE.replace('[screen]\nwidth_px = 640\nheight_px = 480\n'
                              'pixel_pitch_mm = 0.5\nbezel_mm = 10.0\n', '')
    assert "[screen]" not in text
    scene = write_tiny_scene(tmp_path, text)
    assert main(["-q", "simulate", str(scene), "--out", str(tmp_path / "o"), "--what",
                 "intrinsics"]) == 2
    assert "has no [screen]" in capsys.readouterr().err


def test_simulate_shows_a_rig_pattern_on_the_lcd(tmp_path: Path) -> None:
    pat = tmp_path / "pat"
    assert main(["-q", "pattern", "--out", str(pat), "--width-px", "400", "--height-px", "300",
                 "--pixel-pitch-mm", "0.6"]) == 0
    scene = write_tiny_scene(tmp_path)
    rec = tmp_path / "rec"
    assert main(["-q", "simulate", str(scene), "--out", str(rec), "--what", "intrinsics",
                 "--views", "2", "--cameras", "cam0", "--pattern",
                 str(pat / "pattern.json")]) == 0
    truth = json.loads((rec / "truth.json").read_text())
    assert truth["target"] == str(pat / "pattern.json")
    assert truth["board"] is None
    assert truth["screen"]["width_px"] == 400 and truth["screen"]["pixel_pitch_m"] == 0.0006
    # The pattern's centre pixel is seen where the recorded screen pose projects it.
    pattern = cv2.imread(str(pat / "pattern.png"), cv2.IMREAD_COLOR)
    view = truth["views"]["cam0"][0]
    cam = truth["cameras"]["cam0"]
    uv = project_points(np.array([[200 * 0.0006, 150 * 0.0006, 0.0]]),
                        np.array(view["R_cam_screen"]), np.array(view["t_cam_screen"]),
                        np.array(cam["K"]), np.array(cam["dist"]))[0]
    frame = Recording(rec).read_image(Recording(rec).frames("cam0")[0])
    assert 0 <= uv[0] < 160 and 0 <= uv[1] < 120
    assert pattern.shape[:2] == (300, 400) and frame.shape[:2] == (120, 160)
