"""Stage 4: the coverage-optimal pan/tilt of every camera (Hörster & Lienhart section 3).

The camera poses are the extrinsics stage's, completed by SLAT's room poses for the cameras the
scene features could not link; the instance is built from the config's room and coverage
requirements and solved within ``plan_time_limit_s``.
"""

from __future__ import annotations

from typing import Any

from calibrate.extrinsics_file import Extrinsics, read_extrinsics, write_extrinsics
from drivers.errors import CalibrationError
from drivers.files import write_json
from rig.coverage.from_rig import instance_from_config
from rig.coverage.head_ik import read_kinematics
from rig.coverage.solve import solve
from rig.pipeline import stage_intrinsics, stage_slat
from rig.pipeline.runner import Context

PLAN_TIME_LIMIT_S = 20.0


def inputs(options: dict[str, Any]) -> Any:
    cfg = options["config"]
    return {"room": cfg.room, "coverage": cfg.coverage,
            "heads": {n: [h.pan, h.tilt] for n, h in cfg.heads.items()},
            "time_limit_s": options.get("plan_time_limit_s", PLAN_TIME_LIMIT_S)}


def calibrated_poses(ctx: Context) -> Extrinsics:
    """Extrinsics of every camera: scene/board extrinsics, then SLAT for the rest."""
    ext = read_extrinsics(ctx.state.folder("extrinsics") / "extrinsics.json")
    slat = stage_slat.load_room_poses(ctx.state.folder("slat")) \
        if ctx.state.folder("slat").is_dir() else {}
    cams = dict(ext.cameras)
    source = {n: "extrinsics" for n in cams}
    for n, pose in slat.items():
        if n not in cams:
            cams[n] = pose
            source[n] = "slat"
    missing = [n for n in ctx.options["config"].cameras if n not in cams]
    if missing:
        raise CalibrationError(f"no pose for camera(s) {', '.join(missing)}: neither scene "
                               "features nor the tracked marker linked them")
    return Extrinsics(cams, ext.scale, ext.rms_px, {**ext.extra, "source": source})


def run(ctx: Context) -> dict[str, Any]:
    cfg = ctx.options["config"]
    intr = stage_intrinsics.load(ctx.state.folder("intrinsics"))
    ext = calibrated_poses(ctx)
    write_extrinsics(ctx.work / "extrinsics.json", ext)
    kin_file = ctx.state.folder("heads") / "kinematics.json"
    kins = read_kinematics(kin_file) if kin_file.exists() else None
    instance = instance_from_config(cfg, intr, ext, kinematics=kins)
    plan = solve(instance, time_limit_s=ctx.options.get("plan_time_limit_s", PLAN_TIME_LIMIT_S))
    write_json(ctx.work / "plan.json", plan)
    return {"coverage": plan["coverage"], "kinematics": kins is not None,
            "initial_coverage": plan["initial_coverage"],
            "optimal": plan["optimal"], "upper_bound": plan["upper_bound"],
            "poses": plan["poses"], "sources": ext.extra["source"]}
