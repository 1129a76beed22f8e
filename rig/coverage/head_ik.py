"""Pan-tilt head inverse kinematics for the paper's pan/tilt (design section 3).

A plan's angles rotate the camera about its own axes (``Ry(pan) @ Rx(tilt) @ R0``); a real head
pans about its base axis and tilts about the carried axis. :func:`joint_targets` finds the joint
angles, within the limits, whose optical axis matches the planned one.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from calibrate.extrinsics_file import CameraPose
from drivers.files import read_json
from drivers.kinematics import HeadKinematics, to_T
from drivers.validate import Where, mapping, require

__all__ = ["anchored_kinematics", "joint_targets", "read_kinematics"]


def anchored_kinematics(pose: CameraPose, pan_rad: float, tilt_rad: float) -> HeadKinematics:
    """An ideal head whose camera has ``pose`` at joint angles (pan_rad, tilt_rad)."""
    ideal = HeadKinematics.ideal()
    T_base_cam = ideal.T_world_cam(pan_rad, tilt_rad)
    T_world_base = pose.T_world_cam @ np.linalg.inv(T_base_cam)
    R, t = T_world_base[:3, :3], T_world_base[:3, 3]
    U, _, Vt = np.linalg.svd(R)                      # re-orthonormalise the product
    return HeadKinematics(T_world_base=to_T(U @ Vt, t), T_tilt_cam=ideal.T_tilt_cam)


def joint_targets(kin: HeadKinematics, R_target: np.ndarray, limits: Mapping[str, tuple],
                  start: tuple[float, float]) -> tuple[float, float, float]:
    """Joint (pan_rad, tilt_rad) within ``limits`` whose optical axis best matches R_target.

    Returns (pan_rad, tilt_rad, axis_error_rad).
    """
    axis = R_target[2]               # optical axis in the world (rows of R_cam_world)
    xaxis = R_target[0]

    def residual(q: np.ndarray) -> np.ndarray:
        R = kin.R_cam_world(q[0], q[1])
        return np.concatenate([R[2] - axis, 0.05 * (R[0] - xaxis)])

    lo = np.array([limits["pan"][0], limits["tilt"][0]])
    hi = np.array([limits["pan"][1], limits["tilt"][1]])
    x0 = np.clip(np.asarray(start, float), lo, hi)
    best = None
    # a few starts: the residual is periodic and the limits may cut the basin
    for dx in ((0, 0), (0.5, 0.5), (-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5)):
        s = np.clip(x0 + np.asarray(dx), lo, hi)
        r = least_squares(residual, s, bounds=(lo - 1e-12, hi + 1e-12) if np.all(hi > lo)
                          else (-np.inf, np.inf), xtol=1e-12, ftol=1e-12, gtol=1e-12)
        if best is None or r.cost < best.cost:
            best = r
    q = np.clip(best.x, lo, hi)
    R = kin.R_cam_world(q[0], q[1])
    err = float(np.arccos(np.clip(R[2] @ axis, -1.0, 1.0)))
    return float(q[0]), float(q[1]), err


def read_kinematics(path: str | Path) -> dict[str, HeadKinematics]:
    """``{"heads": {"h0": HeadKinematics.to_dict(), ...}}`` -> head name -> kinematics."""
    at = Where(str(path))
    doc = mapping(read_json(path, kind="kinematics file"), at)
    out = {}
    for name, d in mapping(require(doc, "heads", at), at / "heads").items():
        try:
            out[name] = HeadKinematics.from_dict(dict(mapping(d, at / "heads" / name)))
        except (ValueError, TypeError) as exc:
            raise (at / "heads" / name).error(str(exc)) from None
    return out
