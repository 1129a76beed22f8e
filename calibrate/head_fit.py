"""Head kinematics from calibrated poses at several pan/tilt angles.

The paper recalibrates a camera after every move of its head. Here the head's geometry
(:class:`drivers.kinematics.HeadKinematics`: mount, pan axis, tilt axis, camera on the tilt
link) is fitted once to camera poses measured at a few commanded angles; the pose at any other
angle is then predicted by ``HeadKinematics.rt_cam_world(pan, tilt)``.

Gauge: the base frame is chosen so that the pan axis is its z axis through its origin. The
tilt axis direction (2 angles off the base's y) and a point on it (the two coordinates across
it) are free, as are the base pose and the camera mount (6 each). Two combinations are not
observable (base yaw against the tilt axis' azimuth, base height against the tilt axis
height); they do not change any prediction and the damped solver leaves them at the start.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from calibrate.intrinsics_file import Intrinsics
from drivers.errors import CalibrationError
from drivers.kinematics import R0_SLAT, HeadKinematics, axis_angle, to_T

__all__ = ["HeadSample", "fit_head", "samples_from_board"]


@dataclass
class HeadSample:
    """A measured camera pose (world-to-camera) at commanded joint angles."""

    pan_rad: float
    tilt_rad: float
    R_cam_world: np.ndarray
    t_cam_world: np.ndarray


def _T_world_cam(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return to_T(R.T, -R.T @ t)


def _unpack(p: np.ndarray) -> HeadKinematics:
    T_wb = to_T(cv2.Rodrigues(p[0:3])[0], p[3:6])
    axis = axis_angle((1, 0, 0), p[6]) @ axis_angle((0, 0, 1), p[7]) @ np.array([0, 1.0, 0])
    # The tilt axis point, in the plane through the origin across the axis.
    e1 = np.cross(axis, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    point = p[8] * e1 + p[9] * e2
    T_tc = to_T(cv2.Rodrigues(p[10:13])[0], p[13:16])
    return HeadKinematics(T_world_base=T_wb, tilt_axis=axis, tilt_point=point, T_tilt_cam=T_tc)


def fit_head(samples: list[HeadSample], *, rot_sigma_rad: float = 1e-3,
             pos_sigma_m: float = 1e-3) -> tuple[HeadKinematics, dict]:
    """Fit a head's kinematics to measured poses (at least 4, with both joints moving).

    Residuals are the rotation (axis-angle) and the centre error of each sample, divided by
    ``rot_sigma_rad`` and ``pos_sigma_m``. Returns the model and the fit's RMS errors.
    """
    if len(samples) < 4:
        raise CalibrationError(f"head fit needs at least 4 poses, got {len(samples)}")
    pans = np.array([s.pan_rad for s in samples])
    tilts = np.array([s.tilt_rad for s in samples])
    if np.ptp(pans) < np.radians(5) or np.ptp(tilts) < np.radians(5):
        raise CalibrationError("head fit needs poses spread over at least 5 deg of pan and of "
                               "tilt")
    meas = [_T_world_cam(np.asarray(s.R_cam_world, float), np.asarray(s.t_cam_world, float))
            for s in samples]
    # Start: an ideal head whose base is set from the first sample.
    s0 = samples[0]
    ideal = HeadKinematics(T_tilt_cam=to_T(R0_SLAT, np.zeros(3)))
    T_wb0 = meas[0] @ np.linalg.inv(ideal.T_world_cam(s0.pan_rad, s0.tilt_rad))
    p0 = np.concatenate([cv2.Rodrigues(T_wb0[:3, :3])[0].ravel(), T_wb0[:3, 3], [0, 0, 0, 0],
                         cv2.Rodrigues(R0_SLAT)[0].ravel(), np.zeros(3)])

    def resid(p: np.ndarray) -> np.ndarray:
        kin = _unpack(p)
        out = []
        for s, T in zip(samples, meas):
            Tp = kin.T_world_cam(s.pan_rad, s.tilt_rad)
            dR = cv2.Rodrigues(Tp[:3, :3].T @ T[:3, :3])[0].ravel()
            out.append(dR / rot_sigma_rad)
            out.append((Tp[:3, 3] - T[:3, 3]) / pos_sigma_m)
        return np.concatenate(out)

    sol = least_squares(resid, p0, method="trf", x_scale="jac", max_nfev=500)
    kin = _unpack(sol.x)
    r = sol.fun.reshape(-1, 2, 3)
    rot = np.linalg.norm(r[:, 0], axis=1) * rot_sigma_rad
    pos = np.linalg.norm(r[:, 1], axis=1) * pos_sigma_m
    report = {"samples": len(samples), "rms_rot_deg": float(np.degrees(np.sqrt(np.mean(rot**2)))),
              "rms_pos_m": float(np.sqrt(np.mean(pos**2))),
              "max_rot_deg": float(np.degrees(rot.max())), "max_pos_m": float(pos.max())}
    return kin, report


def samples_from_board(sightings: list[tuple[float, float, np.ndarray, np.ndarray]],
                       intr: Intrinsics) -> list[HeadSample]:
    """Camera poses in a static board's frame from frames taken at several head angles.

    Parameters
    ----------
    sightings : ``(pan_rad, tilt_rad, object_xyz (N, 3), image_xy (N, 2))`` per frame: the
        commanded angles and the board corners detected in that frame (e.g. by
        :func:`calibrate.views.detector_for`).
    intr : the camera's intrinsics.

    The board is the world here; :func:`fit_head` on the result gives the head in that frame
    (compose with the board's pose in the room to move it there).
    """
    out = []
    for pan, tilt, obj, img in sightings:
        obj = np.asarray(obj, float)
        img = np.asarray(img, float)
        flags = cv2.SOLVEPNP_IPPE if np.allclose(obj[:, 2], 0) else cv2.SOLVEPNP_ITERATIVE
        ok, rvec, tvec = cv2.solvePnP(obj, img, intr.K, intr.dist, flags=flags)
        if not ok:
            continue
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, intr.K, intr.dist, rvec, tvec)
        out.append(HeadSample(float(pan), float(tilt), cv2.Rodrigues(rvec)[0], tvec.ravel()))
    return out
