"""Stage 6: check from images that every moved camera is where the kinematics say.

Each moved camera grabs a new frame and is relocalized against the extrinsics stage's map
(SIFT, RANSAC PnP, refinement); the rotation and position differences to the pose the apply
stage predicted are the verification.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from calibrate.extrinsics_file import read_extrinsics
from calibrate.relocalize import relocalize
from drivers.errors import CalibrationError
from rig.pipeline import stage_extrinsics, stage_intrinsics
from rig.pipeline.runner import Context
from rig.pipeline.session import Session

log = logging.getLogger("rig.pipeline")


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (deg) of the rotation taking R_a to R_b."""
    c = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def inputs(options: dict[str, Any]) -> Any:
    return None


def run(ctx: Context) -> dict[str, Any]:
    session: Session = ctx.options["session"]
    intr = stage_intrinsics.load(ctx.state.folder("intrinsics"))
    pmap = stage_extrinsics.load_map(ctx.state.folder("extrinsics"))
    predicted = read_extrinsics(ctx.state.folder("apply") / "extrinsics.json")
    moved = ctx.state.result("apply")["cameras"]
    out: dict[str, Any] = {"cameras": {}}
    for name in moved:
        frame = session.cameras[name].grab().image
        i = intr[name]
        try:
            R, t, st = relocalize(frame, i.K, i.dist, pmap)
        except CalibrationError as exc:
            out["cameras"][name] = {"ok": False, "reason": str(exc)}
            log.warning("verify %s: %s", name, exc)
            continue
        p = predicted.cameras[name]
        out["cameras"][name] = {
            "ok": True, "rot_err_deg": rotation_error_deg(p.R_cam_world, R),
            "pos_err_m": float(np.linalg.norm(p.centre_world - (-R.T @ t))), **st}
    errs = [c["rot_err_deg"] for c in out["cameras"].values() if c.get("ok")]
    out["rot_err_deg_max"] = max(errs) if errs else None
    out["verified"] = len(errs)
    return out
