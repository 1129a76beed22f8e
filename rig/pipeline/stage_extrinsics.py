"""Stage 2: the cameras' extrinsics from scene features (paper section 2.4), in the room frame.

Each camera grabs a few frames of the room (on a simulated rig the screen is put away and the
marker keeps moving, so keypoints on it are dropped as unstable); the scene route poses every
camera it can link, in a relative frame. The similarity transform that best maps the linked
cameras' centres onto their tape-measured ``position_m`` gives metric scale and the room frame
(three or more non-collinear cameras). The bundle-adjusted points, with SIFT descriptors from
these frames, are kept as the map the verify stage relocalizes moved cameras against.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from calibrate.extrinsics_file import CameraPose, Extrinsics, write_extrinsics
from calibrate.relocalize import PointMap, build_map, densify
from calibrate.scene_route import scene_extrinsics
from drivers.errors import CalibrationError
from drivers.files import write_bytes
from rig.pipeline import stage_intrinsics
from rig.pipeline.runner import Context
from rig.pipeline.session import Session
from rig.progress import progress

log = logging.getLogger("rig.pipeline")

FRAMES = 3          # frames per camera (keypoints must be stable across them)
FRAME_STEP_S = 0.7  # time between them: things that move, move


def inputs(options: dict[str, Any]) -> Any:
    cfg = options["config"]
    return {"scene": cfg.scene, "target": cfg.calibration.extrinsics_target,
            "cameras": {n: [c.url, c.position_m] for n, c in cfg.cameras.items()}}


def _frames(session: Session) -> dict[str, list[np.ndarray]]:
    if session.simulated:
        session.world.hide_screen()
    out: dict[str, list[np.ndarray]] = {n: [] for n in session.cameras}
    for k in progress(range(FRAMES), "scene frames", total=FRAMES):
        if session.simulated:
            session.world.advance(FRAME_STEP_S) if k else None
        for n, cam in session.cameras.items():
            out[n].append(cam.grab().image)
    return out


def floor_plane(points: np.ndarray, centres: np.ndarray, *, seed: int = 0
                ) -> tuple[np.ndarray, float, int]:
    """The floor in a reconstruction: unit normal n (3,) and offset d with n.X = d on it, n
    pointing to the cameras (RANSAC over the points, then least squares on the inliers)."""
    rng = np.random.default_rng(seed)
    unit = np.median(np.linalg.norm(centres - centres.mean(0), axis=1)) or 1.0
    thresh = 0.004 * unit
    best = (None, 0.0, -1)
    for _ in range(400):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-12:
            continue
        n /= np.linalg.norm(n)
        d = n @ a
        if np.mean(centres @ n - d) < 0:
            n, d = -n, -d
        if np.any(centres @ n - d <= 0):      # the floor is below every camera
            continue
        side = points @ n - d
        if np.mean(side < -thresh) > 0.02:    # and nothing is below the floor
            continue
        count = int(np.sum(np.abs(side) < thresh))
        if count > best[2]:
            best = (n, d, count)
    n, d, count = best
    if n is None or count < max(20, 0.15 * len(points)):
        raise CalibrationError("no floor plane below the cameras in the reconstructed points "
                               f"(best: {max(count, 0)} of {len(points)} points)")
    inl = points[np.abs(points @ n - d) < thresh]
    m = inl.mean(0)
    n_ls = np.linalg.svd(inl - m)[2][2]
    n_ls = n_ls if n_ls @ n > 0 else -n_ls
    return n_ls, float(n_ls @ m), len(inl)


def _to_room(ext_rel: dict[str, CameraPose], points: np.ndarray, cfg
             ) -> tuple[float, np.ndarray, np.ndarray, dict]:
    """Similarity (s, R, t) from a relative reconstruction to the room frame.

    The floor (design section 3: z up, floor at z = 0) fixes the vertical and the height
    exactly; the measured camera positions fix yaw, the horizontal position and the scale (a
    2-D similarity, which stays well posed when the cameras stand in a row on one wall).
    """
    names = [n for n in ext_rel if cfg.cameras[n].position_m is not None]
    if len(names) < 2:
        raise CalibrationError(f"{len(names)} linked camera(s) have a measured position_m; "
                               "2 or more are needed to put the rig into the room frame")
    src = np.array([ext_rel[n].centre_world for n in names])
    dst = np.array([cfg.cameras[n].position_m for n in names])
    n, d, count = floor_plane(points, src)
    # Level: the rotation taking the floor normal to +z (Rodrigues between the two vectors).
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(n, z), float(n @ z)
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R_level = np.eye(3) + V + V @ V / (1 + c)
    lev = (R_level @ src.T).T
    s2, R2, t2 = _similarity_2d(lev[:, :2], dst[:, :2])
    R = np.eye(3)
    R[:2, :2] = R2
    R = R @ R_level
    # Heights from the floor: the level frame's floor is at z = d, so z_room = s (z - d).
    t = np.array([t2[0], t2[1], -s2 * d])
    resid = np.linalg.norm((s2 * (R @ src.T)).T + t - dst, axis=1)
    return s2, R, t, {"cameras": names, "residual_m": resid.tolist(), "scale": s2,
                      "floor_points": count}


def _similarity_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Umeyama in the plane: s, R (2, 2), t (2,) minimising |s R src + t - dst|."""
    ms, md = src.mean(0), dst.mean(0)
    A, B = src - ms, dst - md
    U, S, Vt = np.linalg.svd(B.T @ A / len(src))
    D = np.diag([1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (A ** 2).sum(1).mean())
    return s, R, md - s * R @ ms


def run(ctx: Context) -> dict[str, Any]:
    session: Session = ctx.options["session"]
    cfg = session.config
    intr = stage_intrinsics.load(ctx.state.folder("intrinsics"))
    frames = _frames(session)
    for n, imgs in frames.items():
        _, png = cv2.imencode(".png", imgs[0])
        write_bytes(ctx.work / "frames" / f"{n}.png", png.tobytes())
    groups = _solve_groups(frames, intr)
    if not groups:
        raise CalibrationError("the scene features linked no three cameras")
    room: dict[str, CameraPose] = {}
    points, fits, rms, rejected = [], [], [], []
    for g, (sol, _) in enumerate(groups):
        rel = {n: CameraPose(np.asarray(R), np.asarray(t)) for n, (R, t) in sol.poses.items()}
        s, R_room_rel, t_room_rel, fit = _to_room(rel, np.asarray(sol.points), cfg)
        for n, p in rel.items():
            # x_cam = R_c X_rel + t_c, X_room = s R X_rel + t  =>  x_cam = R_c R^T (X_room - t)/s
            # + t_c; scaling camera coordinates by s keeps the image: R' = R_c R^T,
            # t' = s t_c - R' t.
            Rn = p.R_cam_world @ R_room_rel.T
            room[n] = CameraPose(Rn, s * p.t_cam_world - Rn @ t_room_rel)
        points.append((s * (R_room_rel @ np.asarray(sol.points).T)).T + t_room_rel)
        fits.append({**fit, "group": g, "rms_px": sol.rms_px})
        rms.append(sol.rms_px)
        rejected += [{"cameras": c, "reason": r} for c, r in sol.rejected]
    why = {n: r for sol, _ in groups for n, r in sol.unlinked.items()}
    unlinked = {n: why.get(n, "in no group of three cameras that share enough points")
                for n in frames if n not in room}
    points_room = np.concatenate(points)
    ext = Extrinsics(room, "metric", float(max(rms)), {
        "unlinked": unlinked, "groups": [sorted(g[0].poses) for g in groups],
        "room_fit": fits, "rejected_triplets": rejected})
    write_extrinsics(ctx.work / "extrinsics.json", ext)
    views = []
    for n, pose in room.items():
        i = intr[n]
        xc = (pose.R_cam_world @ points_room.T).T + pose.t_cam_world
        front = np.flatnonzero(xc[:, 2] > 0.1)
        xy, _ = cv2.projectPoints(points_room[front], cv2.Rodrigues(pose.R_cam_world)[0],
                                  pose.t_cam_world, i.K, i.dist)
        xy = xy.reshape(-1, 2)
        inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] < i.image_size[0] - 1) & \
                 (xy[:, 1] < i.image_size[1] - 1)
        views.append((frames[n][0], front[inside], xy[inside]))
    pmap = build_map(points_room, views)
    # Denser: every pair of one group, triangulated with the bundle-adjusted poses.
    pairs = [(a, b) for g in groups for i, a in enumerate(sorted(g[0].poses))
             for b in sorted(g[0].poses)[i + 1:]]
    extra = densify({n: frames[n][0] for n in room},
                    {n: (p.R_cam_world, p.t_cam_world) for n, p in room.items()},
                    {n: (intr[n].K, intr[n].dist) for n in room}, pairs)
    pmap = PointMap(np.concatenate([pmap.xyz_world, extra.xyz_world]),
                    np.concatenate([pmap.desc, extra.desc]))
    pmap.save(ctx.work / "map.npz")
    log.info("extrinsics: %d cameras linked in %d group(s), %d unlinked, %d map points",
             len(room), len(groups), len(unlinked), len(pmap.xyz_world))
    return {"linked": sorted(room), "groups": ext.extra["groups"], "unlinked": unlinked,
            "rms_px": rms, "room_fit_residual_m": [f["residual_m"] for f in fits],
            "map_points": len(pmap.xyz_world)}


def _solve_groups(frames: dict[str, list[np.ndarray]], intr: dict) -> list:
    """Scene solutions of every group of three or more cameras that link among themselves:
    the cameras one solution leaves unlinked are tried again on their own."""
    groups, left = [], dict(frames)
    while len(left) >= 3:
        try:
            sol, stats = scene_extrinsics(left, {n: intr[n] for n in left})
        except CalibrationError as exc:
            log.info("extrinsics: %s stay unlinked: %s", ", ".join(sorted(left)), exc)
            break
        groups.append((sol, stats))
        left = {n: f for n, f in left.items() if n not in sol.poses}
    return groups


def load_map(folder: Path) -> PointMap:
    return PointMap.load(folder / "map.npz")
