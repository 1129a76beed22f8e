"""Stage 5: drive every head to its planned pan/tilt; confirm arrival from the encoders.

The plan's angles become joint targets through each head's kinematics (fitted by the heads
stage when it ran, else an ideal head anchored on the calibrated pose); all heads move together
and the new camera poses follow from the kinematics at the measured joint angles.
"""

from __future__ import annotations

import math
from typing import Any

from rig.coverage.apply import apply_plan
from rig.pipeline.runner import Context


def inputs(options: dict[str, Any]) -> Any:
    cfg = options["config"]
    return {"heads": {n: [h.bus, h.pan_id, h.tilt_id, h.pan, h.tilt, h.arrival_tolerance_deg]
                      for n, h in cfg.heads.items()}}


def run(ctx: Context) -> dict[str, Any]:
    cfg = ctx.options["config"]
    plan_dir = ctx.state.folder("plan")
    kin = ctx.state.folder("heads") / "kinematics.json"
    rep = apply_plan(plan_dir / "plan.json", cfg, extrinsics=plan_dir / "extrinsics.json",
                     out=ctx.work / "extrinsics.json",
                     kinematics=kin if kin.exists() else None)
    arrived = 0
    for r in rep["cameras"].values():
        tol = cfg.heads[r["head"]].arrival_tolerance_deg
        r["arrived"] = (abs(r["measured_pan_deg"] - r["joint_pan_deg"]) <= tol
                        and abs(r["measured_tilt_deg"] - r["joint_tilt_deg"]) <= tol)
        arrived += bool(r["arrived"])
    return {"commanded": len(rep["cameras"]), "arrived": arrived, "cameras": rep["cameras"],
            "max_axis_error_deg": max((r["axis_error_deg"] for r in rep["cameras"].values()),
                                      default=0.0),
            "kinematics": "fitted" if kin.exists() else "ideal, anchored on the calibration",
            "tolerance_rad": {n: math.radians(h.arrival_tolerance_deg)
                              for n, h in cfg.heads.items()}}
