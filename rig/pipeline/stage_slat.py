"""Stage 3: SLAT, the cameras' (x, y, yaw) from a marker carried through the room.

The marker is detected in every camera at every time step; the detections become a SLAT
scenario (design section 4) with each camera's calibrated intrinsics and its measured height and
tilt (``position_m``, ``tilt_deg`` in the config); the Boyen-Koller filter (or the one the config
names) poses every camera that saw the marker. The result is in the paper's gauge; when the
extrinsics stage posed two or more of these cameras, a rigid 2-D fit on them carries the SLAT
poses into the room frame, so cameras without shared views get room poses too.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from calibrate.extrinsics_file import CameraPose, read_extrinsics
from drivers.errors import CalibrationError, ConfigError, SolverError
from drivers.files import read_json, write_json
from drivers.kinematics import R0_SLAT
from rig.display import WalkPage
from rig.pipeline import stage_intrinsics
from rig.pipeline.runner import Context
from rig.pipeline.session import Session
from rig.progress import progress
from track.gauge import align_rigid
from track.live import LiveSlat
from track.marker import MarkerSpec
from track.marker_background import ChangeGatedMarker, clear_of_border
from track.scenario import Scenario, ScenarioCamera, write_result, write_scenario
from track.slat import solve

log = logging.getLogger("rig.pipeline")

ADVICE_EVERY_S = 5.0   # how often the walker is told what is left (walk time)
BACKGROUND_EVERY = 10  # steps between the live detector's background updates


def inputs(options: dict[str, Any]) -> Any:
    cfg = options["config"]
    return {"tracking": cfg.tracking, "scene": cfg.scene,
            "cameras": {n: [c.url, c.position_m, c.tilt_deg] for n, c in cfg.cameras.items()}}


def _observe(session: Session, cams: dict[str, ScenarioCamera]
             ) -> tuple[list[int], list[int], list[np.ndarray], dict[str, Any]]:
    """(t, camera index, uv) of every detection, time step by time step, and what the live
    estimate said.

    While the marker is walked, :class:`track.live.LiveSlat` runs on each step's detections
    (against a background of the frames so far) and the walker is told every
    ``ADVICE_EVERY_S`` which cameras still need the marker and where they look, in the log and,
    on a real rig, on the walker's page (:class:`rig.display.WalkPage`); with
    ``tracking.stop_when_done`` the walk ends once every camera is known. The frames are
    kept until the walk ends: each camera's background for the final detection is the
    per-pixel median of frames spread over the whole walk, gating the colour detection to
    what moved.
    """
    tr = session.config.tracking
    spec = MarkerSpec.parse(tr.marker)
    names = list(cams)
    page = None if session.simulated else _walk_page(session, spec)
    try:
        if page is not None:
            _wait_opened(page, tr.walk_page_wait_s)
        return _walk(session, names, spec, _LiveAdvice(cams, tr, page))
    finally:
        if page is not None:
            page.stop()


def _walk_page(session: Session, spec: MarkerSpec) -> WalkPage | None:
    """The walker's page, serving (None with ``walk_page = "off"``)."""
    tr = session.config.tracking
    if tr.walk_page == "off":
        return None
    try:
        page = WalkPage(spec, steps=tr.steps, port=tr.walk_page_port,
                        lan=tr.walk_page == "lan").start()
    except OSError as exc:
        raise ConfigError(f"cannot serve the walker's page on port {tr.walk_page_port}: "
                          f"{exc.strerror or exc}", file=str(session.config.path),
                          field="tracking.walk_page_port") from None
    log.info("the walker's page (the marker and what is left): %s; open it on the screen "
             "you carry, tap it for full screen", page.url())
    return page


def _wait_opened(page: WalkPage, wait_s: float) -> None:
    """Give the walker up to ``wait_s`` to open the page before the walk starts."""
    if wait_s <= 0:
        return
    log.info("the walk starts when the page is opened (at most %g s from now)", wait_s)
    if not page.wait_opened(wait_s):
        log.warning("the walker's page was not opened within %g s: the walk starts "
                    "without it", wait_s)


def _walk(session: Session, names: list[str], spec: MarkerSpec, advice: _LiveAdvice
          ) -> tuple[list[int], list[int], list[np.ndarray], dict[str, Any]]:
    tr = session.config.tracking
    frames: dict[str, list[np.ndarray]] = {n: [] for n in names}
    steps: list[int] = []                # the time step of each grab
    live_det: dict[str, ChangeGatedMarker | None] = dict.fromkeys(names)
    t0 = None
    if session.simulated:
        session.world.hide_screen()      # the person now carries the marker, not the screen
        t0 = session.world.time_s
    start = time.monotonic()
    for k in progress(range(tr.steps), "tracking the marker", total=tr.steps):
        if session.simulated:
            session.world.set_time(t0 + k * tr.step_s)
        else:
            # steps on a fixed clock: the detection and the live filter take part of each,
            # and a step whose moment has passed (a slow re-linearisation) gets no frames
            # rather than frames the motion model would take for a later time
            late = time.monotonic() - (start + k * tr.step_s)
            if late > 0.5 * tr.step_s:
                advice.step(k, {})
                continue
            time.sleep(max(0.0, -late))
        steps.append(k)
        seen = {}
        for name in names:
            img = session.cameras[name].grab().image
            f = frames[name]
            f.append(img)
            if len(f) % BACKGROUND_EVERY == 1 and len(f) >= 3:
                live_det[name] = ChangeGatedMarker.from_walk(f, spec)
            uv = live_det[name].detect(img) if live_det[name] is not None else None
            if uv is not None and clear_of_border(uv, img.shape):
                seen[name] = uv
        if advice.step(k, seen) and tr.stop_when_done:
            log.info("every camera is known after %d of %d steps: the walk ends", k + 1,
                     tr.steps)
            break
    advice.end()
    ts, cs, uvs = [], [], []
    for i, name in enumerate(names):
        f = frames.pop(name)
        det = ChangeGatedMarker.from_walk(f, spec)
        for j, img in enumerate(f):
            uv = det.detect(img)
            if uv is not None and clear_of_border(uv, img.shape):
                ts.append(steps[j])
                cs.append(i)
                uvs.append(uv)
    order = np.argsort(ts, kind="stable")
    info = {**advice.info(), "steps_walked": advice.steps,
            "steps_without_frames": advice.steps - len(steps)}
    return [ts[j] for j in order], [cs[j] for j in order], [uvs[j] for j in order], info


class _LiveAdvice:
    """The live estimate during the walk and what the walker is told (every
    ``ADVICE_EVERY_S``, and when the last camera becomes known), in the log and on ``page``
    (each step). It is advice: if it fails, it says so once and goes quiet, and the walk goes
    on."""

    def __init__(self, cams: dict[str, ScenarioCamera], tr, page: WalkPage | None = None
                 ) -> None:
        self.page = page
        self.live: LiveSlat | None = LiveSlat(cams, tr.marker_height_m, tr.pixel_noise_std,
                                              tr.velocity_noise_std,
                                              max_radius_m=tr.done_radius_m)
        self.total = tr.steps
        self.every = max(1, round(ADVICE_EVERY_S / tr.step_s))
        self.steps, self.advice, self.done = 0, "", False
        self.said: list[tuple[int, str]] = []       # (step, what the walker was told)

    def step(self, k: int, seen: dict[str, np.ndarray]) -> bool:
        """Step k's detections in (the steps before it without any); True once every camera
        is known."""
        done = self._step(k, seen)
        if self.page is not None:
            self.page.show(step=k + 1, advice=self.advice or None, done=done)
        return done

    def end(self) -> None:
        """The walk is over (the page says so until the stage stops serving it)."""
        if self.page is not None:
            self.page.show(step=self.steps, advice=self.advice or None, done=self.done,
                           ended=True)

    def _step(self, k: int, seen: dict[str, np.ndarray]) -> bool:
        if self.live is None:
            self.steps = k + 1
            return False
        try:
            while self.steps <= k:
                self.live.step(seen if self.steps == k else {})
                self.steps += 1
            done, was_done = self.live.done(), self.done
            self.done = done
            if (k % self.every == self.every - 1 and not done) or (done and not was_done):
                self.advice = self.live.advice()
                self.said.append((k + 1, self.advice))
                log.info("SLAT, step %d/%d: %s", k + 1, self.total, self.advice)
        except (SolverError, np.linalg.LinAlgError) as exc:
            # losing the advice must not lose the walk
            log.warning("SLAT, step %d: the live estimate failed (%s); walking on without "
                        "advice for the %d steps left", k + 1, exc, self.total - k - 1)
            self.live, self.done = None, False
            self.advice = f"the live estimate failed at step {k + 1}"
            self.said.append((k + 1, self.advice))
            self.steps = k + 1
        return self.done

    def info(self) -> dict[str, Any]:
        return {"advice": self.advice, "said": [list(x) for x in self.said],
                "known_live": None if self.live is None
                else sum(s.done for s in self.live.status())}


def _cameras(session: Session, intr: dict, names: list[str]) -> dict[str, ScenarioCamera]:
    cams = {}
    for name in names:
        cc = session.config.cameras[name]
        if cc.position_m is None or cc.tilt_deg is None:
            raise ConfigError("SLAT needs each camera's measured position_m (its height) and "
                              "tilt_deg", file=str(session.config.path),
                              field=f"cameras.{name}")
        i = intr[name]
        cams[name] = ScenarioCamera(i.K, i.dist, i.image_size, float(cc.position_m[2]),
                                    float(np.radians(cc.tilt_deg)))
    return cams


def _scenario(session: Session, cams: dict[str, ScenarioCamera], ts, cs, uvs) -> Scenario:
    tr = session.config.tracking
    return Scenario(tr.marker_height_m, tr.pixel_noise_std, tr.velocity_noise_std, cams,
                    np.asarray(ts, np.int64), np.asarray(cs, np.int64),
                    np.asarray(uvs, float).reshape(-1, 2))


def slat_pose(x: float, y: float, yaw: float, height: float, tilt_rad: float) -> CameraPose:
    """The world-to-camera pose of a SLAT camera (design section 3)."""
    cz, sz, ct, st = np.cos(yaw), np.sin(yaw), np.cos(tilt_rad), np.sin(tilt_rad)
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    Ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    R_world_cam = Rz @ Ry @ R0_SLAT
    c = np.array([x, y, height])
    return CameraPose(R_world_cam.T, -R_world_cam.T @ c)


def to_room(poses: dict[str, Any], room_centres: dict[str, np.ndarray]
            ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The rigid 2-D map (R, t, yaw offset) from the SLAT gauge to the room, fitted on the
    cameras posed in both; None with fewer than two such cameras."""
    common = [n for n in poses if n in room_centres]
    if len(common) < 2:
        return None
    est = np.array([poses[n]["xy"] for n in common])
    ref = np.array([room_centres[n][:2] for n in common])
    R, t = align_rigid(est, ref)
    return R, t, float(np.arctan2(R[1, 0], R[0, 0]))


def run(ctx: Context) -> dict[str, Any]:
    session: Session = ctx.options["session"]
    tr = session.config.tracking
    intr = stage_intrinsics.load(ctx.state.folder("intrinsics"))
    cams = _cameras(session, intr, list(session.cameras))
    ts, cs, uvs, live = _observe(session, cams)
    if not ts:
        raise CalibrationError("no camera saw the marker (check [tracking] marker colour)")
    sc = _scenario(session, cams, ts, cs, uvs)
    write_scenario(ctx.work / "scenario", sc)
    res = solve(sc, tr.method, clique_size=tr.clique_size)
    write_result(ctx.work / "poses.json", res.pose_json(), res.trajectory, gauge=res.gauge,
                 method=res.method)
    poses = {n: {"xy": m[:2].tolist(), "yaw": float(m[2]), "cov": np.asarray(P).tolist()}
             for n, (m, P) in res.poses.items()}
    out: dict[str, Any] = {"method": res.method, "gauge": res.gauge,
                           "detections": len(ts), "steps": live["steps_walked"], "live": live,
                           "cameras": poses}
    ext_path = ctx.state.folder("extrinsics") / "extrinsics.json"
    if ext_path.exists():
        ext = read_extrinsics(ext_path)
        fit = to_room(poses, {n: p.centre_world for n, p in ext.cameras.items()})
        if fit is not None:
            R, t, dyaw = fit
            room = {}
            for n, p in poses.items():
                xy = R @ np.asarray(p["xy"]) + t
                cc = session.config.cameras[n]
                pose = slat_pose(xy[0], xy[1], p["yaw"] + dyaw, float(cc.position_m[2]),
                                 float(np.radians(cc.tilt_deg)))
                room[n] = {"R": pose.R_cam_world, "t": pose.t_cam_world, "xy": xy,
                           "yaw": p["yaw"] + dyaw}
            write_json(ctx.work / "room_poses.json", room)
            out["room_frame"] = True
            out["gauge_to_room"] = {"R": R.tolist(), "t": t.tolist(), "yaw_rad": dyaw}
    return out


def load_room_poses(folder: Path) -> dict[str, CameraPose]:
    """The SLAT cameras' room poses (empty when SLAT could not be tied to the room)."""
    p = folder / "room_poses.json"
    if not p.exists():
        return {}
    return {n: CameraPose(np.asarray(v["R"]), np.asarray(v["t"]))
            for n, v in read_json(p).items()}
