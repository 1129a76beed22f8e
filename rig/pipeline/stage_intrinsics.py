"""Stage 1: every camera's intrinsics from the LCD pattern (or a board).

On a simulated rig the pipeline is the person waving the screen: it puts the world's LCD, which
shows the rig's own pattern, at poses in front of each camera in turn. On a real rig the screen
shows the pattern (``rig display``) and the person waves it while the live calibration says
what is still missing; frames are grabbed until it is satisfied.
"""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from calibrate.intrinsics import LiveCalibration, View, calibrate_views, select_views
from calibrate.intrinsics_file import Intrinsics, read_intrinsics, write_intrinsics
from calibrate.pattern import generate_pattern, read_pattern, write_pattern
from calibrate.targets import PatternTarget, parse_target
from calibrate.views import detector_for
from drivers.camera import EndOfStream
from drivers.errors import CalibrationError, UsageError
from drivers.files import write_bytes
from drivers.kinematics import axis_angle, to_T
from rig.pipeline.runner import Context
from rig.pipeline.session import Session
from rig.progress import progress

log = logging.getLogger("rig.pipeline")

VIEWS_SIM = 48          # screen poses shown to each simulated camera
LIVE_TIMEOUT_S = 300.0  # a real camera: give up after this long without a good calibration
MAX_VIEWS = 60


def inputs(options: dict[str, Any]) -> Any:
    cfg = options["config"]
    return {"target": cfg.calibration.intrinsics_target, "scene": cfg.scene,
            "cameras": {n: [c.url, str(c.intrinsics) if c.intrinsics else None]
                        for n, c in cfg.cameras.items()},
            "views": options.get("intrinsics_views", VIEWS_SIM)}


def _target(ctx: Context, session: Session):
    spec = session.config.calibration.intrinsics_target
    if spec:
        return parse_target(spec)
    if not session.simulated:
        raise UsageError("set [calibration] intrinsics_target (a pattern folder from "
                         "'rig pattern', chessboard:... or charuco:...)",
                         where=str(session.config.path))
    # The simulated LCD: a pattern made for its exact panel, shown 1:1.
    geo = session.world.screen_geometry() or {}
    spec_w, spec_h = geo.get("width_px", 1920), geo.get("height_px", 1080)
    pitch_mm = 1000 * geo.get("pixel_pitch_m", 0.00018)
    folder = ctx.work / "pattern"
    write_pattern(folder, generate_pattern(spec_w, spec_h, pitch_mm, seed=7))
    return PatternTarget(folder / "pattern.json")


SWEEP_THUMBNAILS = 4    # frames of each camera's sweep kept for the picture


def _keep(work: Path, camera: str, k: int, image) -> None:
    if k < SWEEP_THUMBNAILS:
        ok, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])
        if ok:
            write_bytes(work / "sweeps" / f"{camera}_{k}.jpg", jpg.tobytes())


def screen_poses(world, camera: str, n: int, seed: int, *,
                 fill: tuple[float, float] = (0.35, 0.8),
                 tilt_deg: tuple[float, float] = (10.0, 40.0), span: float = 0.95
                 ) -> list[np.ndarray]:
    """Where the simulated person holds the screen: ``n`` poses (4, 4) ``T_world_screen``.

    The screen's centre is on the ray of a pixel drawn over the central ``span`` of the image
    (so the views reach the corners, where distortion is largest), at the distance where it
    covers ``fill`` of the image width, turned ``tilt_deg`` away from facing the camera about a
    random in-plane axis and rolled up to 15 deg, upright as the camera sees it.
    """
    R, t = world.camera_pose(camera)
    c = -R.T @ t
    spec = world.camera_spec(camera)
    K, (w, h) = spec.K, spec.image_size
    geo = world.screen_geometry()
    p = geo["pixel_pitch_m"]
    W, H = geo["width_px"] * p, geo["height_px"] * p
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        d = W * K[0, 0] / (rng.uniform(*fill) * w)
        u, v = (rng.uniform((1 - span) / 2, (1 + span) / 2, 2) * (w, h))
        ray = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        centre = c + R.T @ (ray / np.linalg.norm(ray) * d)
        az = rng.uniform(0, 2 * np.pi)
        Rs = R.T @ axis_angle([0, 0, 1], np.radians(rng.uniform(-15, 15))) @ axis_angle(
            [np.cos(az), np.sin(az), 0], np.radians(rng.uniform(*tilt_deg)))
        # The screen frame: origin at the image's top-left corner, x along its rows, y down
        # its columns, z away from the viewer (the lit side faces -z).
        out.append(to_T(Rs, centre - Rs @ [W / 2, H / 2, 0]))
    return out


def _views_sim(session: Session, camera: str, detect, n: int, work: Path) -> list[View]:
    world = session.world
    views = []
    seed = sum(camera.encode())   # stable across runs (hash() of a str is not)
    for k, T in enumerate(screen_poses(world, camera, n, seed)):
        world.set_screen_pose(T)
        frame = session.cameras[camera].grab()
        _keep(work, camera, k, frame.image)
        v = detect(frame.image, f"{camera}/{k:03d}")
        if v is not None:
            views.append(v)
    return views


def _views_live(session: Session, camera: str, detect) -> list[View]:
    """Grab until the live calibration is satisfied, the time is up, or (a recording) the
    stream ends; then what was gathered is used if it suffices."""
    cam = session.cameras[camera]
    live = LiveCalibration((cam.width, cam.height))
    t0, last = time.monotonic(), ""
    log.info("%s: wave the pattern screen in front of the camera", camera)
    while time.monotonic() - t0 < LIVE_TIMEOUT_S:
        try:
            frame = cam.grab()
        except EndOfStream:
            if len(live.views) >= 3:
                log.info("%s: end of the recording after %d good views", camera,
                         len(live.views))
                return live.views
            raise CalibrationError(f"the recording ended with {len(live.views)} good views "
                                   "(need 3 or more)", where=camera) from None
        v = detect(frame.image, f"{camera}/{frame.index:06d}")
        if v is None:
            continue
        st = live.add(v)
        if st.message != last:
            log.info("%s: %d views, coverage %.0f%%: %s", camera, st.views,
                     100 * st.coverage, st.message)
            last = st.message
        if st.done:
            return live.views
    raise CalibrationError(f"no good calibration within {LIVE_TIMEOUT_S:.0f} s ({last})",
                           where=camera)


def run(ctx: Context) -> dict[str, Any]:
    session: Session = ctx.options["session"]
    out: dict[str, Any] = {"cameras": {}}
    todo = []
    for name, cc in session.config.cameras.items():
        if cc.intrinsics is not None:
            intr = read_intrinsics(cc.intrinsics)
            shutil.copyfile(cc.intrinsics, ctx.work / f"{name}.json")
            out["cameras"][name] = {"source": str(cc.intrinsics), "rms_px": intr.extra.get(
                "rms_px")}
        else:
            todo.append(name)
    if not todo:
        return out
    target = _target(ctx, session)
    if isinstance(target, PatternTarget) and session.simulated:
        pat = read_pattern(target.path)
        session.world.set_screen_image(pat.image, pat.pixel_pitch_m)
    detect = detector_for(target)
    for name in progress(todo, "intrinsics", total=len(todo)):
        cam = session.cameras[name]
        size = (cam.width, cam.height)
        if session.simulated:
            views = _views_sim(session, name, detect,
                               ctx.options.get("intrinsics_views", VIEWS_SIM), ctx.work)
        else:
            views = _views_live(session, name, detect)
        if len(views) > MAX_VIEWS:
            views = [views[i] for i in select_views(views, size, MAX_VIEWS)]
        res = calibrate_views(views, size)
        intr = Intrinsics(name, size, res.K, res.dist, {
            "rms_px": res.rms_px, "views_used": res.views_used, "std": res.std,
            "target": getattr(target, "spec", str(target))})
        write_intrinsics(ctx.work / f"{name}.json", intr)
        out["cameras"][name] = {"rms_px": res.rms_px, "views_used": res.views_used,
                                "views_seen": len(views), "k3": res.k3}
        log.info("%s: rms %.3f px from %d views", name, res.rms_px, res.views_used)
    if session.simulated:
        session.world.hide_screen()
    return out


def load(state_folder: Path) -> dict[str, Intrinsics]:
    """The intrinsics the stage wrote, by camera."""
    return {p.stem: read_intrinsics(p) for p in sorted(state_folder.glob("*.json"))
            if p.name != "result.json"}
