"""Build a coverage instance from a calibrated rig (``rig plan --rig CONFIG``).

Per camera: the centre and the initial rotation ``R0`` come from the extrinsics (metric scale
required: the room is in metres), the pyramid from the intrinsics (fov from K and the image
size, range from ``coverage.sampling_px_per_cm2`` or ``coverage.range``), and the candidate
pan/tilt angles from the head's joint limits sampled no finer than a servo tick.

Angles in the instance and the plan are the paper's (design section 3): rotations of the camera
about its own axes relative to ``R0``, so pan/tilt = 0 is the calibrated pose and
``initial_coverage`` is the coverage the rig has now. For the ideal head of
``drivers.kinematics`` (vertical pan axis, horizontal tilt axis) at small angles the paper's pan
is minus the joint pan and the paper's tilt minus the joint tilt; ``rig apply`` converts exactly
through the head's kinematics (:mod:`rig.coverage.apply`).

Default inputs in the rig's state folder: ``STATE/intrinsics/<camera>.json`` (or the camera's
``intrinsics`` file from the config) and ``STATE/extrinsics/extrinsics.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibrate.extrinsics_file import CameraPose, Extrinsics, read_extrinsics
from calibrate.intrinsics_file import Intrinsics, read_intrinsics, read_intrinsics_dir
from drivers.errors import ConfigError, FormatError
from drivers.kinematics import HeadKinematics
from rig.config import RigConfig, load_config
from rig.coverage.head_ik import anchored_kinematics, joint_targets, read_kinematics
from rig.coverage.instance import CoverageCamera, CoverageInstance
from rig.coverage.visibility import (
    fov_from_intrinsics,
    pose_rotation,
    range_from_resolution,
    sample_angles,
)

__all__ = ["default_paths", "instance_from_config", "instance_from_rig", "joint_state",
           "reachable_samples"]

_DEFAULT_LIMIT_DEG = 45.0     # joints without configured limits: the paper's +-45 deg


def default_paths(cfg: RigConfig) -> tuple[Path, Path]:
    """(intrinsics folder, extrinsics file) of the rig's state folder."""
    return cfg.state_dir / "intrinsics", cfg.state_dir / "extrinsics" / "extrinsics.json"


def joint_state(ext: Extrinsics, head: str) -> tuple[float, float]:
    """Joint (pan_deg, tilt_deg) the head had when the extrinsics were calibrated.

    Taken from the extrinsics' optional ``"heads": {"h0": {"pan_deg", "tilt_deg"}}`` (written by
    ``rig apply``); (0, 0) when absent.
    """
    h = ext.extra.get("heads", {}).get(head) if isinstance(ext.extra.get("heads"), dict) else None
    if not isinstance(h, dict):
        return 0.0, 0.0
    return float(h.get("pan_deg", 0.0)), float(h.get("tilt_deg", 0.0))


def _limits(cfg: RigConfig, head: str | None, which: str, at_deg: float) -> tuple[float, float]:
    """Paper-angle range reachable from joint angle ``at_deg`` (ideal head: paper = -joint)."""
    if head is None:
        return -_DEFAULT_LIMIT_DEG, _DEFAULT_LIMIT_DEG
    j = getattr(cfg.heads[head], which)
    lo = j.min_deg if j.min_deg is not None else -_DEFAULT_LIMIT_DEG
    hi = j.max_deg if j.max_deg is not None else _DEFAULT_LIMIT_DEG
    return -(hi - at_deg), -(lo - at_deg)


def _joint_limits_rad(cfg: RigConfig, head: str) -> dict[str, tuple[float, float]]:
    out = {}
    for which in ("pan", "tilt"):
        j = getattr(cfg.heads[head], which)
        lo = j.min_deg if j.min_deg is not None else -_DEFAULT_LIMIT_DEG
        hi = j.max_deg if j.max_deg is not None else _DEFAULT_LIMIT_DEG
        out[which] = (np.deg2rad(lo), np.deg2rad(hi))
    return out


def reachable_samples(cfg: RigConfig, head: str, extrinsics: Extrinsics, pose: CameraPose,
                      tol_deg: float = 0.25, kin: HeadKinematics | None = None,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(pans_deg, tilts_deg): the paper-angle grid, every combination of which the head can
    point at within its joint limits (checked on the grid's border through the kinematics
    ``kin``, default an ideal head anchored on ``pose``; the ranges shrink towards the current
    pose until it holds)."""
    cov = cfg.coverage
    pan_at, tilt_at = joint_state(extrinsics, head)
    if kin is None:
        kin = anchored_kinematics(pose, np.deg2rad(pan_at), np.deg2rad(tilt_at))
    limits = _joint_limits_rad(cfg, head)
    pan_rng = _limits(cfg, head, "pan", pan_at)
    tilt_rng = _limits(cfg, head, "tilt", tilt_at)
    for shrink in (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.0):
        pans = sample_angles(pan_rng[0] * shrink, pan_rng[1] * shrink, cov.pan_samples)
        tilts = sample_angles(tilt_rng[0] * shrink, tilt_rng[1] * shrink, cov.tilt_samples)
        border = {(p, t) for p in pans for t in (tilts[0], tilts[-1])}
        border |= {(p, t) for p in (pans[0], pans[-1]) for t in tilts}
        worst = 0.0
        for p, t in border:
            R = pose_rotation(pose.R_cam_world, np.deg2rad(p), np.deg2rad(t))
            _, _, err = joint_targets(kin, R, limits, (np.deg2rad(pan_at - p),
                                                       np.deg2rad(tilt_at - t)))
            worst = max(worst, np.rad2deg(err))
            if worst > tol_deg:
                break
        if worst <= tol_deg:
            return pans, tilts
    return np.array([0.0]), np.array([0.0])


def instance_from_config(cfg: RigConfig, intrinsics: dict[str, Intrinsics],
                         extrinsics: Extrinsics,
                         kinematics: dict[str, HeadKinematics] | None = None,
                         ) -> CoverageInstance:
    """The coverage instance of rig ``cfg`` with its calibration (``kinematics``: head name ->
    calibrated head model, used to keep every candidate pose reachable)."""
    cov = cfg.coverage
    if extrinsics.scale != "metric":
        raise FormatError("the extrinsics have relative scale; coverage needs metres (calibrate "
                          "with a known-size target seen by two cameras)")
    cams = {}
    for name, cc in cfg.cameras.items():
        if name not in intrinsics:
            raise FormatError(f"no intrinsics for camera {name!r}")
        if name not in extrinsics.cameras:
            raise FormatError(f"no extrinsics for camera {name!r}")
        intr, pose = intrinsics[name], extrinsics.cameras[name]
        hfov, vfov = fov_from_intrinsics(intr.K, intr.image_size)
        if cov.range is not None:
            range_m = cov.range
        elif cov.sampling_px_per_cm2 is not None:
            range_m = range_from_resolution(intr.K, cov.sampling_px_per_cm2)
        else:
            raise ConfigError("set coverage.sampling_px_per_cm2 (required resolution) or "
                              "coverage.range", file=str(cfg.path), field="coverage")
        if cc.head is None:
            pans = tilts = np.array([0.0])      # a fixed camera has one pose
        else:
            pans, tilts = reachable_samples(cfg, cc.head, extrinsics, pose,
                                            kin=(kinematics or {}).get(cc.head))
        cams[name] = CoverageCamera(
            position=pose.centre_world, R0=pose.R_cam_world, hfov_rad=hfov, vfov_rad=vfov,
            range_m=range_m, pan_rad=np.deg2rad(pans), tilt_rad=np.deg2rad(tilts),
            pan_deg=pans, tilt_deg=tilts)
    room = cfg.room
    points = weights = None
    if cov.weights:
        # weighted places: the grid as explicit points with per-point weights (max of boxes)
        inst = CoverageInstance(room.min, room.max, cov.grid_spacing, cov.min_cameras, cams)
        points = inst.grid()
        weights = np.ones(points.shape[0])
        for lo, hi, wgt in cov.weights:
            inside = np.all((points >= lo) & (points <= hi), axis=1)
            weights[inside] = np.maximum(weights[inside], wgt)
    return CoverageInstance(room.min, room.max, cov.grid_spacing, cov.min_cameras, cams,
                            points=points, weights=weights, obstacles=list(room.obstacles),
                            min_overlap=cov.min_overlap, min_ray_angle_deg=cov.min_ray_angle_deg)


def instance_from_rig(config: str | Path, intrinsics: str | Path | None = None,
                      extrinsics: str | Path | None = None,
                      kinematics: str | Path | None = None) -> CoverageInstance:
    """Load the config and its calibration files, then :func:`instance_from_config`."""
    cfg = load_config(config)
    intr_dir, ext_path = default_paths(cfg)
    intr_dir = Path(intrinsics) if intrinsics else intr_dir
    ext_path = Path(extrinsics) if extrinsics else ext_path
    intr: dict[str, Intrinsics] = {}
    for name, cc in cfg.cameras.items():
        if cc.intrinsics is not None:
            intr[name] = read_intrinsics(cc.intrinsics)
    missing = [n for n in cfg.cameras if n not in intr]
    if missing:
        found = read_intrinsics_dir(intr_dir)
        intr.update({n: found[n] for n in missing if n in found})
    kins = read_kinematics(kinematics) if kinematics else None
    return instance_from_config(cfg, intr, read_extrinsics(ext_path), kins)
