"""The picture of a pipeline run (``demo.rrd``): cameras and frusta, the LCD sweeps, the
reconstructed points, the marker trajectory with the cameras' 95 % regions, the coverage before
and after, and the heads turning. Reads only the state folder."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from calibrate.extrinsics_file import read_extrinsics
from drivers.files import read_json
from drivers.kinematics import HeadKinematics
from rig.config import RigConfig
from rig.coverage.evaluate import evaluate
from rig.coverage.from_rig import instance_from_config
from rig.coverage.head_ik import read_kinematics
from rig.pipeline import stage_extrinsics, stage_intrinsics
from rig.viz import Viz

__all__ = ["write_rrd"]

_BLUE, _GREEN, _GREY, _ORANGE = (60, 120, 255), (40, 200, 80), (150, 150, 150), (255, 160, 0)


def write_rrd(cfg: RigConfig, path: Path) -> Path:
    """Write the recording of everything in ``cfg.state_dir``; returns its path."""
    root = cfg.state_dir
    intr = stage_intrinsics.load(root / "intrinsics")
    with Viz(path, f"rig-{cfg.name}") as viz:
        viz.step("stage", 0)
        viz.boxes("world/room", cfg.room.min, cfg.room.max, colors=[(80, 80, 80)])
        if cfg.room.obstacles:
            viz.boxes("world/obstacles", np.array([o[0] for o in cfg.room.obstacles]),
                      np.array([o[1] for o in cfg.room.obstacles]), colors=[(170, 120, 60)])
        sweeps = root / "intrinsics" / "sweeps"
        for f in sorted(sweeps.glob("*.jpg")) if sweeps.is_dir() else []:
            viz.image(f"lcd/{f.stem.split('_')[0]}", cv2.imread(str(f)))
        ext_file = root / "extrinsics" / "extrinsics.json"
        if ext_file.exists():
            ext = read_extrinsics(ext_file)
            frames = root / "extrinsics" / "frames"
            for n, p in ext.cameras.items():
                img = cv2.imread(str(frames / f"{n}.png")) if (frames / f"{n}.png").exists() \
                    else None
                viz.camera(f"world/cameras/{n}", intr[n].K, intr[n].image_size,
                           p.R_cam_world, p.t_cam_world, image=img)
            pmap = stage_extrinsics.load_map(root / "extrinsics")
            viz.points("world/points", pmap.xyz_world, colors=np.array(_GREY), radius_m=0.015,
                       static=True)
        _slat(viz, root)
        _coverage(viz, cfg, intr, root)
        _heads(viz, intr, root)
    return path


def _slat(viz: Viz, root: Path) -> None:
    poses = root / "slat" / "poses.json"
    room = root / "slat" / "room_poses.json"
    if not poses.exists():
        return
    res = read_json(poses)
    traj = np.asarray(res["trajectory"], float)
    viz.step("stage", 1)
    fit = read_json(root / "slat" / "result.json").get("gauge_to_room")
    if room.exists() and fit is not None:
        # The rigid map from SLAT's gauge to the room the SLAT stage fitted.
        rp = read_json(room)
        R, t = np.asarray(fit["R"]), np.asarray(fit["t"])
        traj = traj @ R.T + t
        for n in (n for n in res["cameras"] if n in rp):
            cov = np.asarray(res["cameras"][n]["cov"])[:2, :2]
            viz.ellipse(f"world/slat/{n}", np.asarray(rp[n]["xy"]), R @ cov @ R.T, z_m=0.02)
    pts = np.column_stack([traj, np.full(len(traj), 1.0)])
    viz.lines("world/slat/trajectory", [pts], colors=[_ORANGE], radius_m=0.01)
    # what the walker was told during the walk, on the walk's own timeline
    for step, text in read_json(root / "slat" / "result.json").get("live", {}).get("said", []):
        viz.step("walk", int(step))
        viz.text("slat/advice", f"step {step}: {text}")
    viz.end_timeline("walk")


def _coverage(viz: Viz, cfg: RigConfig, intr: dict, root: Path) -> None:
    plan_file = root / "plan" / "plan.json"
    if not plan_file.exists():
        return
    plan = read_json(plan_file)
    ext = read_extrinsics(root / "plan" / "extrinsics.json")
    kin_file = root / "heads" / "kinematics.json"
    inst = instance_from_config(cfg, intr, ext, kinematics=read_kinematics(kin_file)
                                if kin_file.exists() else None)
    X = inst.grid()
    for k, (label, poses) in enumerate((
            ("before", {n: (0.0, 0.0) for n in inst.cameras}),
            ("after", {n: (p["pan_deg"], p["tilt_deg"]) for n, p in plan["poses"].items()}))):
        viz.step("stage", 2 + k)
        seen = evaluate(inst, poses)["covered_points"]
        viz.points("world/coverage", X[seen], colors=np.array(_GREEN if k else _BLUE),
                   radius_m=0.03)
        viz.text("coverage/summary", f"coverage {label}: {seen.mean():.1%} of the grid")


def _heads(viz: Viz, intr: dict, root: Path) -> None:
    kin_file, apply_file = root / "heads" / "kinematics.json", root / "apply" / "result.json"
    if not (kin_file.exists() and apply_file.exists()):
        return
    kins = {n: HeadKinematics.from_dict(d) for n, d in read_json(kin_file)["heads"].items()}
    moves = read_json(apply_file)["cameras"]
    for step in range(11):
        viz.step("stage", 4)
        viz.step("heads", step)
        for cam, m in moves.items():
            kin = kins.get(m["head"])
            if kin is None:
                continue
            f = step / 10
            pan = math.radians(f * m["measured_pan_deg"])
            tilt = math.radians(f * m["measured_tilt_deg"])
            R, t = kin.rt_cam_world(pan, tilt)
            viz.camera(f"world/cameras/{cam}", intr[cam].K, intr[cam].image_size, R, t)
