"""``rig apply PLAN --rig CONFIG``: drive every head to its planned pan/tilt, then record where
the cameras now are.

1. The plan's angles are the paper's (design section 3): the camera should end up with
   world-to-camera rotation ``Ry(pan) @ Rx(tilt) @ R0``, R0 the calibrated rotation.
2. Each head's kinematics (``drivers.kinematics.HeadKinematics``; from a kinematics file, else an
   ideal head anchored on the calibrated pose at the joint angles it was calibrated at) gives the
   joint angles whose optical axis matches the target (least squares within the joint limits,
   image x-axis as the tie-breaker for roll); ``PanTiltHead`` turns them into servo ticks
   through each joint's offset and direction and refuses targets outside the limits.
3. ``move_heads`` moves all heads together (one Sync Write per bus) and confirms arrival from
   the encoders (moving flag clear, present position within tolerance).
4. The camera poses are recomputed through the kinematics at the *measured* joint angles and
   written (atomically) as extrinsics, with the joint angles under ``"heads"``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from calibrate.extrinsics_file import CameraPose, Extrinsics, read_extrinsics, write_extrinsics
from drivers.dynamixel.head import PanTiltHead, move_heads
from drivers.errors import FormatError, LimitError
from drivers.files import read_json
from drivers.registry import open_device
from drivers.validate import Where, mapping, number, require
from rig.config import RigConfig, load_config
from rig.coverage.from_rig import default_paths, joint_state
from rig.coverage.head_ik import anchored_kinematics, joint_targets, read_kinematics
from rig.coverage.visibility import pose_rotation

__all__ = ["apply_plan"]


def _plan_poses(plan: Any, where: str) -> dict[str, tuple[float, float]]:
    at = Where(where)
    poses = mapping(require(mapping(plan, at), "poses", at), at / "poses")
    return {n: (number(require(p, "pan_deg", at / "poses" / n), at / "poses" / n / "pan_deg"),
                number(require(p, "tilt_deg", at / "poses" / n), at / "poses" / n / "tilt_deg"))
            for n, p in poses.items()}


def apply_plan(plan_path: str | Path, config: str | Path | RigConfig, *,
               extrinsics: str | Path | None = None, out: str | Path | None = None,
               kinematics: str | Path | None = None,
               max_axis_error_deg: float = 1.0) -> dict[str, Any]:
    """Move the heads to ``plan_path``'s poses and write the updated extrinsics.

    Returns a report: per camera the plan's angles, joint targets, measured joint angles,
    servo goal ticks and the optical-axis error of the reachable pose; ``"extrinsics"``: the
    file written.
    """
    cfg = config if isinstance(config, RigConfig) else load_config(config)
    poses = _plan_poses(read_json(plan_path, kind="plan"), str(plan_path))
    ext_path = Path(extrinsics) if extrinsics else default_paths(cfg)[1]
    ext = read_extrinsics(ext_path)
    kins = read_kinematics(kinematics) if kinematics else {}
    buses: dict[str, Any] = {}
    moves, report = [], {}
    try:
        for name, cc in cfg.cameras.items():
            if name not in poses:
                raise FormatError(f"the plan has no pose for camera {name!r}",
                                  file=str(plan_path))
            if cc.head is None:
                continue
            if name not in ext.cameras:
                raise FormatError(f"no extrinsics for camera {name!r}", file=str(ext_path))
            hc = cfg.heads[cc.head]
            pan0_deg, tilt0_deg = joint_state(ext, cc.head)
            pose = ext.cameras[name]
            kin = kins.get(cc.head) or anchored_kinematics(pose, math.radians(pan0_deg),
                                                           math.radians(tilt0_deg))
            if hc.bus not in buses:
                buses[hc.bus] = open_device("buses", hc.bus)
            head = PanTiltHead(buses[hc.bus], hc)
            pan_deg, tilt_deg = poses[name]
            R_target = pose_rotation(pose.R_cam_world, math.radians(pan_deg),
                                     math.radians(tilt_deg))
            p, t, err = joint_targets(kin, R_target, head.limits_rad(),
                                      (math.radians(pan0_deg - pan_deg),
                                       math.radians(tilt0_deg - tilt_deg)))
            if math.degrees(err) > max_axis_error_deg:
                raise LimitError(f"camera {name}: the planned view is {math.degrees(err):.2f} deg "
                                 "away from anything the head can reach within its joint limits",
                                 device=f"head {cc.head}")
            moves.append((head, p, t))
            report[name] = {"head": cc.head, "plan_pan_deg": pan_deg, "plan_tilt_deg": tilt_deg,
                            "joint_pan_deg": math.degrees(p), "joint_tilt_deg": math.degrees(t),
                            "goal_ticks": list(head.goal_ticks(p, t)),
                            "axis_error_deg": math.degrees(err), "_kin": kin}
        measured = move_heads(moves) if moves else []
    finally:
        for b in buses.values():
            b.close()
    new_cams = dict(ext.cameras)
    heads_state = dict(ext.extra.get("heads", {})) if isinstance(ext.extra.get("heads"),
                                                                  dict) else {}
    for (head, _, _), (pm, tm), name in zip(moves, measured,
                                            [n for n in report]):
        kin = report[name].pop("_kin")
        R, t = kin.rt_cam_world(pm, tm)
        new_cams[name] = CameraPose(R, t)
        heads_state[head.config.name] = {"pan_deg": math.degrees(pm), "tilt_deg": math.degrees(tm)}
        report[name].update(measured_pan_deg=math.degrees(pm), measured_tilt_deg=math.degrees(tm),
                            centre=(-R.T @ t).tolist())
    new_ext = Extrinsics(new_cams, ext.scale, ext.rms_px, {**ext.extra, "heads": heads_state})
    target = Path(out) if out else ext_path
    write_extrinsics(target, new_ext)
    return {"cameras": report, "extrinsics": str(target)}
