"""``rig plan`` and ``rig apply`` end to end: files, one-line errors, heads on a simulated bus."""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, run_rig

from calibrate.extrinsics_file import CameraPose, Extrinsics, read_extrinsics, write_extrinsics
from calibrate.intrinsics_file import Intrinsics, write_intrinsics
from drivers.errors import LimitError
from drivers.files import read_json, write_json
from drivers.kinematics import HeadKinematics
from mocks.dxlsim.registry import get_bus, remove_bus
from rig.coverage.apply import apply_plan
from rig.coverage.evaluate import evaluate, evaluate_plan
from rig.coverage.from_rig import instance_from_rig
from rig.coverage.instance import CoverageCamera, CoverageInstance, read_instance, write_instance
from rig.coverage.synthetic import furnished_room, table2
from rig.coverage.visibility import pose_rotation

HEADS = {"h0": ((0.2, 0.2, 2.5), math.radians(45)), "h1": ((5.8, 0.2, 2.5), math.radians(135)),
         "h2": ((3.0, 3.8, 2.5), math.radians(-90))}


def _rig(tmp: Path, bus_name: str, tilt_limits=(-40.0, 40.0), offset=None) -> Path:
    """A 3-head simulated rig config with intrinsics and metric extrinsics in its state."""
    bus = f"dxlsim://?ids=1,2,3,4,5,6&name={bus_name}&speed=20"
    lines = ["[rig]", 'name = "covtest"', 'state_dir = "state"', "[room]", "min = [0, 0, 0]",
             "max = [6, 4, 2.5]", "obstacles = [{ min = [2.5, 1.5, 0], max = [3.5, 2.5, 1.0] }]",
             "[coverage]", "grid_spacing = 0.5", "sampling_px_per_cm2 = 0.5",
             "pan_samples = 5", "tilt_samples = 5"]
    for i, name in enumerate(HEADS):
        lines += [f"[heads.{name}]", f'bus = "{bus}"', f"pan_id = {2 * i + 1}",
                  f"tilt_id = {2 * i + 2}", "pan = { min_deg = -40.0, max_deg = 40.0 }",
                  f"tilt = {{ min_deg = {tilt_limits[0]}, max_deg = {tilt_limits[1]} }}"]
    for i, name in enumerate(HEADS):
        lines += [f"[cameras.cam{i}]", f'url = "sim://scene#cam{i}"', f'head = "{name}"']
    cfg = tmp / "rig.toml"
    cfg.write_text("\n".join(lines) + "\n")
    K = np.array([[400.0, 0, 319.5], [0, 400.0, 239.5], [0, 0, 1]])
    poses, kins = {}, {}
    for i, (head, (pos, yaw)) in enumerate(HEADS.items()):
        write_intrinsics(tmp / "state" / "intrinsics" / f"cam{i}.json",
                         Intrinsics(f"cam{i}", (640, 480), K, np.zeros(5)))
        kin = HeadKinematics.ideal(position_m=pos, yaw_rad=yaw, pitch_rad=math.radians(25),
                                   camera_offset_m=offset or (0.0, 0.0, 0.0))
        kins[head] = kin.to_dict()
        poses[f"cam{i}"] = CameraPose(*kin.rt_cam_world(0.0, 0.0))
    if offset is not None:
        write_json(tmp / "kinematics.json", {"heads": kins})
    write_extrinsics(tmp / "state" / "extrinsics" / "extrinsics.json",
                     Extrinsics(poses, "metric", 0.3))
    return cfg


def test_plan_cli_writes_a_checked_plan(tmp_path):
    inst_path = tmp_path / "room.json"
    write_instance(inst_path, furnished_room(12, seed=1, n_cameras=4, spacing=0.5))
    out = tmp_path / "plan.json"
    t0 = time.monotonic()
    proc = run_rig("plan", inst_path, "--out", out, "--time-limit", "3", "--json",
                   "--picture", tmp_path / "cov.png")
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - t0 < 3 + 25          # start-up, table, picture
    plan = read_json(out)
    assert json.loads(proc.stdout)["coverage"] == plan["coverage"]
    for key in ("coverage", "covered", "total", "initial_coverage", "poses", "optimal",
                "upper_bound"):
        assert key in plan
    inst = read_instance(inst_path)
    ev = evaluate_plan(inst, plan)
    assert plan["coverage"] == ev["coverage"] and plan["covered"] == ev["covered"]
    assert plan["upper_bound"] >= plan["coverage"]
    assert plan["seconds"] <= 3.0 + 2.0       # HiGHS may overrun its limit a little
    assert (tmp_path / "cov.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _rig_inproc(capsys, *args) -> subprocess.CompletedProcess:
    """``rig ARGS`` in this process (fast; the subprocess tests cover start-up)."""
    from rig.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, out.out, out.err)


def test_plan_cli_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    doc = {"format": "rig-coverage-instance", "version": 1,
           "room": {"min": [0, 0, 0], "max": [1, 1, 1]}, "grid_spacing": -1, "min_cameras": 1,
           "cameras": {}}
    write_json(bad, doc)
    rig = lambda *a: _rig_inproc(capsys, *a)  # noqa: E731
    assert_one_line_error(rig("plan", bad, "--out", tmp_path / "p.json"), 2, "grid_spacing")
    (tmp_path / "trunc.json").write_text('{"format": "rig-coverage-inst')
    assert_one_line_error(rig("plan", tmp_path / "trunc.json", "--out", tmp_path / "p.json"),
                          2, "invalid JSON")
    assert_one_line_error(rig("plan", "--out", tmp_path / "p.json"), 2, "INSTANCE")
    assert not (tmp_path / "p.json").exists()


def test_instance_file_round_trip(tmp_path):
    inst = table2(1.25, 5)
    write_instance(tmp_path / "i.json", inst)
    back = read_instance(tmp_path / "i.json")
    poses = {n: (c.pan_deg[1], c.tilt_deg[3]) for n, c in inst.cameras.items()}
    assert evaluate(back, poses)["covered"] == evaluate(inst, poses)["covered"]


def test_obstacles_change_the_answer():
    """A plan that ignores the boxes claims coverage it does not have."""
    inst = furnished_room(25, seed=2, n_cameras=5, spacing=0.5)
    from rig.coverage.solve import solve

    plan = solve(inst, time_limit_s=3.0)
    blind = CoverageInstance(inst.room_min, inst.room_max, inst.grid_spacing, 1, inst.cameras)
    blind_plan = solve(blind, time_limit_s=3.0)
    true_cov_of_blind = evaluate_plan(inst, blind_plan)["coverage"]
    assert blind_plan["coverage"] > true_cov_of_blind + 0.03
    assert plan["coverage"] >= true_cov_of_blind


def test_plan_from_rig_and_apply_on_simulated_heads(tmp_path):
    cfg = _rig(tmp_path, "cov_apply")
    try:
        out = tmp_path / "plan.json"
        proc = run_rig("plan", "--rig", cfg, "--out", out, "--time-limit", "3")
        assert proc.returncode == 0, proc.stderr
        plan = read_json(out)
        inst = instance_from_rig(cfg)
        assert plan["coverage"] == evaluate_plan(inst, plan)["coverage"]
        assert plan["coverage"] > plan["initial_coverage"]
        # range from the resolution: sqrt(400 * 400 / (1e4 * 0.5)) m
        assert inst.cameras["cam0"].range_m == pytest.approx(math.sqrt(400 * 400 / 5e3))

        ext_before = read_extrinsics(tmp_path / "state/extrinsics/extrinsics.json")
        rep = apply_plan(out, cfg, out=tmp_path / "moved.json")
        ext = read_extrinsics(tmp_path / "moved.json")
        bus = get_bus("cov_apply")
        for i, name in enumerate(HEADS):
            cam = f"cam{i}"
            c = rep["cameras"][cam]
            # the servos really are where the report says (encoder ticks -> joint angles)
            pan_servo = bus.servo(2 * i + 1).present_position_rad()
            tilt_servo = bus.servo(2 * i + 2).present_position_rad()
            assert math.degrees(pan_servo) == pytest.approx(c["measured_pan_deg"], abs=0.6)
            assert math.degrees(tilt_servo) == pytest.approx(c["measured_tilt_deg"], abs=0.6)
            # the new camera pose looks where the plan wanted (within a servo's tolerance)
            p = plan["poses"][cam]
            want = pose_rotation(ext_before.cameras[cam].R_cam_world,
                                 math.radians(p["pan_deg"]), math.radians(p["tilt_deg"]))[2]
            got = ext.cameras[cam].R_cam_world[2]
            assert math.degrees(math.acos(min(1.0, want @ got))) < 1.0
            # ideal head: the centre stays put
            assert np.allclose(ext.cameras[cam].centre_world,
                               ext_before.cameras[cam].centre_world, atol=1e-9)
            assert ext.extra["heads"][name]["pan_deg"] == pytest.approx(c["measured_pan_deg"])
        # coverage of the poses the heads actually reached, through the kinematics
        reached = CoverageInstance(inst.room_min, inst.room_max, inst.grid_spacing, 1, {
            n: CoverageCamera(ext.cameras[n].centre_world, ext.cameras[n].R_cam_world,
                              c.hfov_rad, c.vfov_rad, c.range_m, np.zeros(1), np.zeros(1))
            for n, c in inst.cameras.items()}, obstacles=inst.obstacles)
        got = evaluate(reached, {n: (0.0, 0.0) for n in inst.cameras})["coverage"]
        assert got == pytest.approx(plan["coverage"], abs=0.05)
    finally:
        remove_bus("cov_apply")


def test_apply_refuses_unreachable_plan_and_moves_nothing(tmp_path, capsys):
    cfg = _rig(tmp_path, "cov_limits", tilt_limits=(-5.0, 5.0))
    try:
        plan = {"poses": {"cam0": {"pan_deg": 0.0, "tilt_deg": 0.0},
                          "cam1": {"pan_deg": 0.0, "tilt_deg": 30.0},     # beyond tilt limits
                          "cam2": {"pan_deg": 0.0, "tilt_deg": 0.0}}}
        write_json(tmp_path / "plan.json", plan)
        ext_path = tmp_path / "state/extrinsics/extrinsics.json"
        before = ext_path.read_bytes()
        with pytest.raises(LimitError):
            apply_plan(tmp_path / "plan.json", cfg)
        assert ext_path.read_bytes() == before
        bus = get_bus("cov_limits")
        assert all(abs(bus.servo(s).present_position_rad()) < 1e-9 for s in range(1, 7))
        proc = _rig_inproc(capsys, "apply", tmp_path / "plan.json", "--rig", cfg)
        assert_one_line_error(proc, 2, "cam1")
        # a plan missing a camera is bad input too
        write_json(tmp_path / "p2.json", {"poses": {"cam0": {"pan_deg": 0, "tilt_deg": 0}}})
        proc = _rig_inproc(capsys, "apply", tmp_path / "p2.json", "--rig", cfg)
        assert_one_line_error(proc, 2, "cam1")
    finally:
        remove_bus("cov_limits")


def test_apply_bus_failure_writes_nothing(tmp_path):
    cfg = _rig(tmp_path, "cov_dead")
    text = cfg.read_text().replace("speed=20", "speed=20&vanish=12:0")
    cfg.write_text(text)
    write_json(tmp_path / "plan.json", {"poses": {f"cam{i}": {"pan_deg": 10.0, "tilt_deg": 5.0}
                                                  for i in range(3)}})
    ext_path = tmp_path / "state/extrinsics/extrinsics.json"
    before = ext_path.read_bytes()
    proc = run_rig("apply", tmp_path / "plan.json", "--rig", cfg)
    assert_one_line_error(proc, 1)
    assert ext_path.read_bytes() == before


def test_plan_and_apply_through_a_calibrated_head_model(tmp_path):
    """A camera 6 cm off the pan axis: plan and apply both go through the given kinematics."""
    cfg = _rig(tmp_path, "cov_kin", offset=(0.06, 0.0, 0.04))
    try:
        kin_path = tmp_path / "kinematics.json"
        inst = instance_from_rig(cfg, kinematics=kin_path)
        from rig.coverage.solve import solve

        plan = solve(inst, time_limit_s=2.0)
        write_json(tmp_path / "plan.json", plan)
        before = read_extrinsics(tmp_path / "state/extrinsics/extrinsics.json")
        apply_plan(tmp_path / "plan.json", cfg, out=tmp_path / "moved.json", kinematics=kin_path)
        ext = read_extrinsics(tmp_path / "moved.json")
        moved = 0
        for cam, p in plan["poses"].items():
            want = pose_rotation(before.cameras[cam].R_cam_world, math.radians(p["pan_deg"]),
                                 math.radians(p["tilt_deg"]))[2]
            got = ext.cameras[cam].R_cam_world[2]
            assert math.degrees(math.acos(min(1.0, want @ got))) < 1.0
            shift = np.linalg.norm(ext.cameras[cam].centre_world - before.cameras[cam].centre_world)
            assert shift < 0.15                        # the centre swings with the offset
            moved += shift > 1e-3
        assert moved >= 1
    finally:
        remove_bus("cov_kin")


def test_plan_cli_sets_the_coverage_rule(tmp_path, capsys):
    inst_path = tmp_path / "room.json"
    write_instance(inst_path, furnished_room(12, seed=1, n_cameras=4, spacing=0.5))
    rig = lambda *a: _rig_inproc(capsys, *a)  # noqa: E731
    out = tmp_path / "plan.json"
    proc = rig("plan", inst_path, "--out", out, "--time-limit", "2", "--min-cameras", "2",
               "--min-ray-angle", "20")
    assert proc.returncode == 0, proc.stderr
    plan = read_json(out)
    assert plan["min_cameras"] == 2 and plan["min_ray_angle_deg"] == 20.0
    # the claimed coverage is the angle rule's, not plain 2-fold coverage's
    inst = read_instance(inst_path)
    inst.min_cameras, inst.min_ray_angle_deg = 2, 20.0
    assert plan["covered"] == evaluate_plan(inst, plan)["covered"]
    out2 = tmp_path / "p2.json"
    assert_one_line_error(rig("plan", inst_path, "--out", out2, "--min-ray-angle", "20"),
                          2, "--min-ray-angle needs M >= 2")
    assert_one_line_error(rig("plan", inst_path, "--out", out2, "--min-cameras", "2",
                              "--min-ray-angle", "95"), 2, "below 90")
    assert not out2.exists()
