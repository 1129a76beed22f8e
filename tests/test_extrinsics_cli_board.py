"""``rig extrinsics --target``: the board route through the CLI on rendered chessboard frames."""

from __future__ import annotations

import json

import cv2
import numpy as np
from extrinsics_helpers import look_at

from calibrate.extrinsics_file import read_extrinsics
from calibrate.intrinsics_file import Intrinsics, write_intrinsics
from calibrate.multiview import rotation_angle_deg
from mocks.world.render import render_plane_view
from mocks.world.textures import chessboard_image
from rig.cli import main

K = np.array([[330.0, 0, 160], [0, 330.0, 120], [0, 0, 1]])
DIST = np.array([-0.05, 0.01, 0.0, 0.0])
SIZE = (320, 240)
PITCH_M = 0.001


def test_cli_board_route(tmp_path, capsys):
    tex = chessboard_image(7, 5, 40)  # 7x5 inner corners, 40 mm squares at 1 mm per texel
    h, w = tex.shape
    cams = {"cam0": look_at(np.array([-0.15, -1.0, 0.0]), np.zeros(3)),
            "cam1": look_at(np.array([0.15, -1.0, 0.05]), np.zeros(3))}
    rng = np.random.default_rng(0)
    rec = tmp_path / "rec"
    rows = {n: ["index,timestamp_ns,file"] for n in cams}
    for f in range(6):
        # Board (plane) pose in the world: centred near the origin, facing the cameras.
        R_wp = cv2.Rodrigues(np.array([-np.pi / 2, 0, 0]) + rng.normal(0, 0.25, 3))[0]
        t_wp = rng.normal(0, 0.03, 3) - R_wp @ np.array([w, h, 0]) * PITCH_M / 2
        for n, (R, t) in cams.items():
            img = render_plane_view(tex, PITCH_M, R @ R_wp, R @ t_wp + t, K, DIST, SIZE,
                                    noise_std=1.0, background=128, seed=f)
            (rec / n).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(rec / n / f"{f}.png"), img)
            # cam1's clock is 3 ms late: still one moment within --sync-ms.
            stamp = f * 100_000_000 + (3_000_000 if n == "cam1" else 0)
            rows[n].append(f"{f},{stamp},{f}.png")
    for n in cams:
        (rec / n / "frames.csv").write_text("\n".join(rows[n]) + "\n")
    (rec / "recording.json").write_text(json.dumps({
        "format": "rig-recording", "version": 1,
        "cameras": {n: {"width": SIZE[0], "height": SIZE[1]} for n in cams}}))
    intr_dir = tmp_path / "intr"
    intr_dir.mkdir()
    for n in cams:
        write_intrinsics(intr_dir / f"{n}.json", Intrinsics(n, SIZE, K, DIST))
    out = tmp_path / "ext.json"
    code = main(["extrinsics", str(rec), "--intrinsics", str(intr_dir), "--out", str(out),
                 "--target", "chessboard:7x5:0.04", "--json"])
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert res["cameras"] == ["cam0", "cam1"] and res["views"] == 12
    ext = read_extrinsics(out)
    assert ext.scale == "metric"
    (R0, t0), (R1, t1) = cams["cam0"], cams["cam1"]
    R_rel = R1 @ R0.T
    t_rel = t1 - R_rel @ t0
    est = ext.cameras["cam1"]
    # A 0.32 m board ~100 px wide in 320x240 frames, 6 moments.
    assert rotation_angle_deg(est.R_cam_world.T @ R_rel) < 0.2
    assert np.linalg.norm(est.t_cam_world - t_rel) < 0.005  # metres, of a 0.30 m baseline
