"""The scene route on rendered frames (mocks.world), through ``rig extrinsics`` and exports."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from extrinsics_helpers import render_rig, rig_poses

from calibrate.extrinsics_export import colmap_text, kalibr_camchain, quaternion_wxyz
from calibrate.extrinsics_file import read_extrinsics
from calibrate.intrinsics_file import Intrinsics, write_intrinsics
from calibrate.multiview import gauge_errors
from calibrate.scene_features import detect_stable
from rig.cli import main

K = np.array([[300.0, 0, 200], [0, 300.0, 150], [0, 0, 1]])
DIST = np.array([-0.05, 0.01, 0.0, 0.0])
SIZE = (400, 300)
N_CAMS = 5


@pytest.fixture(scope="module")
def rendered():
    R, t = rig_poses(N_CAMS, 10.0, seed=3)
    frames = render_rig(R, t, K, DIST, SIZE, frames=2, seed=3)
    return R, t, frames


def _write_recording(folder, frames):
    cams = {}
    for c, fr in enumerate(frames):
        name = f"cam{c}"
        d = folder / name
        d.mkdir(parents=True)
        rows = ["index,timestamp_ns,file"]
        for i, img in enumerate(fr):
            cv2.imwrite(str(d / f"{i:04d}.png"), img)
            rows.append(f"{i},{1_000_000_000 * i},{i:04d}.png")
        (d / "frames.csv").write_text("\n".join(rows) + "\n")
        cams[name] = {"width": SIZE[0], "height": SIZE[1]}
    (folder / "recording.json").write_text(json.dumps(
        {"format": "rig-recording", "version": 1, "cameras": cams, "meta": {}}))


def test_moving_box_keypoints_are_dropped(rendered):
    _, _, frames = rendered
    still = detect_stable([frames[2][0], frames[2][0]])
    moving = detect_stable(frames[2])
    assert still.detected == len(still.xy)  # identical frames: everything is stable
    assert len(moving.xy) < len(still.xy)   # the box (and noise) took some away


def test_cli_scene_route_and_exports(rendered, tmp_path, capsys):
    R, t, frames = rendered
    rec = tmp_path / "rec"
    _write_recording(rec, frames)
    intr_dir = tmp_path / "intr"
    intr_dir.mkdir()
    intr = {f"cam{c}": Intrinsics(f"cam{c}", SIZE, K, DIST) for c in range(N_CAMS)}
    for n, i in intr.items():
        write_intrinsics(intr_dir / f"{n}.json", i)
    out = tmp_path / "ext.json"
    code = main(["extrinsics", str(rec), "--intrinsics", str(intr_dir), "--out", str(out),
                 "--kalibr", str(tmp_path / "camchain.yaml"), "--colmap",
                 str(tmp_path / "colmap"), "--rerun", str(tmp_path / "ext.rrd"), "--json"])
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert res["cameras"] == [f"cam{c}" for c in range(N_CAMS)] and res["unlinked"] == {}
    ext = read_extrinsics(out)
    assert ext.scale == "relative" and ext.rms_px < 0.3
    names = sorted(ext.cameras)
    e = gauge_errors(np.array([ext.cameras[n].R_cam_world for n in names]),
                     np.array([ext.cameras[n].t_cam_world for n in names]), R, t)
    # Rendered 400x300 frames, 10 deg apart: a few hundredths of a degree, < 0.5 % of the rig.
    assert np.median(e["rot_deg"]) < 0.05 and e["rot_deg"].max() < 0.1
    assert e["centre_rel"].max() < 0.005
    assert "T_cn_cnm1" in (tmp_path / "camchain.yaml").read_text()
    lines = (tmp_path / "colmap" / "images.txt").read_text().splitlines()
    assert sum(1 for ln in lines if ln.endswith(".png")) == N_CAMS
    assert (tmp_path / "ext.rrd").stat().st_size > 0


def test_kalibr_and_colmap_poses_round_trip():
    from calibrate.extrinsics_file import CameraPose, Extrinsics

    Ra = cv2.Rodrigues(np.array([0.1, 0.2, 0.3]))[0]
    Rb = cv2.Rodrigues(np.array([-0.2, 0.1, 0.05]))[0]
    ext = Extrinsics({"a": CameraPose(Ra, np.array([0.1, 0, 0])),
                      "b": CameraPose(Rb, np.array([-0.3, 0.1, 0.2]))})
    intr = {n: Intrinsics(n, SIZE, K, DIST) for n in ("a", "b")}
    text = kalibr_camchain(ext, intr)
    rows = [ln for ln in text.splitlines() if ln.startswith("  - [")]
    T = np.array([[float(v) for v in ln[5:-1].split(",")] for ln in rows])
    Ta, Tb = np.eye(4), np.eye(4)
    Ta[:3, :3], Ta[:3, 3] = Ra, [0.1, 0, 0]
    Tb[:3, :3], Tb[:3, 3] = Rb, [-0.3, 0.1, 0.2]
    assert np.allclose(T, Tb @ np.linalg.inv(Ta))
    q = quaternion_wxyz(Ra)
    w, x, y, z = q
    Rq = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                   [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                   [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(Rq, Ra)
    files = colmap_text(ext, intr, points=np.zeros((2, 3)), observations=[("a", 0, 1.0, 2.0)])
    assert "1 OPENCV 400 300" in files["cameras.txt"]
    assert files["points3D.txt"].splitlines()[2].endswith("1 0")
    k3 = {n: Intrinsics(n, SIZE, K, np.array([0.1, 0, 0, 0, 0.01])) for n in ("a", "b")}
    with pytest.raises(Exception, match="radtan"):
        kalibr_camchain(ext, k3)


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    code = main(["extrinsics", str(tmp_path / "nope"), "--intrinsics", str(tmp_path),
                 "--out", str(tmp_path / "x.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert "error:" in err and "Traceback" not in err
