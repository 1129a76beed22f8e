"""``rig run`` on a small simulated rig: every stage on real (simulated) devices, killed in the
middle of a stage, resumed without redoing the finished ones."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from conftest import run_rig

from calibrate.intrinsics_file import Intrinsics, write_intrinsics
from drivers.registry import open_device

pytestmark = pytest.mark.xdist_group("pipeline")

CAMS = ("cam0", "cam1", "cam2")


def _config(tmp_path) -> str:
    world = open_device("simulators", "world://walls?instance=test-run-config")
    truth = world.ground_truth()["cameras"]
    world.close()
    lines = [textwrap.dedent(f"""
        [rig]
        name = "small"
        state_dir = "{tmp_path / 'state'}"
        scene = "world://walls?bus=small"

        [room]
        min = [0.0, 0.0, 0.0]
        max = [8.0, 6.0, 3.0]

        [coverage]
        grid_spacing = 0.5
        range = 7.0
        pan_samples = 5
        tilt_samples = 3

        [tracking]
        steps = 14
        step_s = 1.5
        velocity_noise_std = 0.2
        """)]
    for k, n in enumerate(CAMS):
        t = truth[n]
        intr = tmp_path / f"{n}.json"
        # Known intrinsics: this test is about the loop, the intrinsics stage has its own.
        write_intrinsics(intr, Intrinsics(n, tuple(t["image_size"]), np.array(t["K"]),
                                          np.array(t["dist"])))
        c = np.round(t["centre"], 2).tolist()
        axis = np.array(t["R"])[2]
        tilt = float(np.degrees(np.arcsin(-axis[2])))
        lines.append(textwrap.dedent(f"""
            [heads.head{k}]
            bus = "dxlsim://?ids=1,2,3,4,5,6&name=small&speed=20"
            pan_id = {2 * k + 1}
            tilt_id = {2 * k + 2}
            pan = {{ min_deg = -30.0, max_deg = 30.0 }}
            tilt = {{ min_deg = -15.0, max_deg = 15.0 }}

            [cameras.{n}]
            url = "sim://walls#{n}?bus=small&clock=manual"
            head = "head{k}"
            intrinsics = "{intr}"
            position_m = {c}
            tilt_deg = {tilt:.1f}
            """))
    path = tmp_path / "small.toml"
    path.write_text("".join(lines))
    return str(path)


def test_run_killed_mid_stage_then_resumed(tmp_path):
    cfg = _config(tmp_path)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", cfg], env=env,
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    seen = []
    deadline = time.time() + 240
    for line in proc.stderr:
        seen.append(line)
        if "stage slat: running" in line or time.time() > deadline:
            break
    time.sleep(1.0)                       # inside the SLAT stage's tracking
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert any("stage slat: running" in ln for ln in seen), "".join(seen[-20:])
    index = json.loads((tmp_path / "state" / "pipeline.json").read_text())["stages"]
    assert set(index) == {"intrinsics", "extrinsics", "heads"}
    assert not (tmp_path / "state" / "slat").exists()
    before = {n: e["finished_unix"] for n, e in index.items()}

    done = run_rig("run", cfg, "--resume", "--json", timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    for n in before:
        assert f"stage {n}: up to date, skipped" in done.stderr
    index = json.loads((tmp_path / "state" / "pipeline.json").read_text())["stages"]
    assert {n: index[n]["finished_unix"] for n in before} == before
    assert set(index) == {"intrinsics", "extrinsics", "heads", "slat", "plan", "apply",
                          "verify"}
    res = json.loads(done.stdout)["results"]
    assert res["apply"]["arrived"] == res["apply"]["commanded"] == 3
    assert res["plan"]["coverage"] >= res["plan"]["initial_coverage"]
    # A camera turned away from every mapped point cannot be checked from images: it is
    # reported with the reason, never passed silently.
    v = res["verify"]
    assert v["verified"] >= 2
    for c in v["cameras"].values():
        assert c["ok"] or "inliers" in c["reason"] or "matches" in c["reason"], c
    assert v["rot_err_deg_max"] < 0.2
    assert (tmp_path / "state" / "slat" / "poses.json").exists()

    # The picture of the run (what `rig demo` writes as demo.rrd), read back by rerun itself.
    from rig.config import load_config
    from rig.pipeline.visualise import write_rrd
    from rig.viz import load_rrd_entities

    rrd = write_rrd(load_config(cfg), tmp_path / "run.rrd")
    entities = load_rrd_entities(rrd)
    for e in ("/world/cameras/cam0", "/world/points", "/world/coverage", "/world/slat/trajectory",
              "/world/room"):
        assert e in entities, (e, sorted(entities))


def test_run_check_and_bad_stage(tmp_path):
    cfg = _config(tmp_path)
    ok = run_rig("run", cfg, "--check", "--json")
    assert ok.returncode == 0, ok.stderr
    assert sorted(json.loads(ok.stdout)["cameras"]) == list(CAMS)
    bad = run_rig("run", cfg, "--only", "frobnicate")
    assert bad.returncode == 2 and "unknown stage 'frobnicate'" in bad.stderr


def test_run_intrinsics_on_a_recording_of_real_images(tmp_path, shared_data):
    # The real-rig path of the intrinsics stage (grab until satisfied or the stream ends) on
    # the real chessboard photos, replayed as a camera.
    rec = tmp_path / "rec"
    imp = run_rig("import-images", str(shared_data / "opencv-stereo-chessboard" / "left*.jpg"),
                  "--camera", "left", "--out", rec)
    assert imp.returncode == 0, imp.stderr
    cfg = tmp_path / "photos.toml"
    cfg.write_text(textwrap.dedent(f"""
        [rig]
        state_dir = "{tmp_path / 'state'}"
        [room]
        min = [0, 0, 0]
        max = [4, 4, 3]
        [calibration]
        intrinsics_target = "chessboard:9x6:1.0"
        [cameras.left]
        url = "replay://{rec}#left"
        """))
    done = run_rig("run", cfg, "--only", "intrinsics", "--json", timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    intr = json.loads((tmp_path / "state" / "intrinsics" / "left.json").read_text())
    assert abs(intr["K"][0][0] / 536.5 - 1) < 0.01      # OpenCV's own result on these images
    assert intr["rms_px"] <= 0.41
