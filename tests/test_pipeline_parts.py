"""The pipeline's own geometry: the room frame from the floor and measured positions, SLAT
poses in the room, change-gated marker detection, relocalization, the report's gauge."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from calibrate.extrinsics_file import CameraPose
from calibrate.relocalize import build_map, relocalize
from drivers.errors import CalibrationError
from drivers.kinematics import axis_angle
from rig.config import CameraConfig
from rig.pipeline.report import _rotation_gauge
from rig.pipeline.stage_extrinsics import _to_room, floor_plane
from rig.pipeline.stage_slat import slat_pose, to_room
from rig.pipeline.stage_verify import rotation_error_deg
from track.marker_background import ChangeGatedMarker


def _look(centre, target):
    """World-to-camera R looking from centre at target, image y pointing down."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def test_slat_pose_worked_example():
    # docs/architecture.md: camera at (1, 2, 2.5), yaw 90 deg, tilt 30 deg sees (1, 5, 0.768)
    # on its optical axis.
    p = slat_pose(1.0, 2.0, np.radians(90), 2.5, np.radians(30))
    x = p.R_cam_world @ np.array([1.0, 5.0, 2.5 - 3 * np.tan(np.radians(30))]) + p.t_cam_world
    assert np.allclose(x[:2] / x[2], 0, atol=1e-12)
    assert np.allclose(p.centre_world, [1, 2, 2.5])
    assert np.allclose(p.R_cam_world.T[:, 2], [0, np.cos(np.radians(30)), -0.5])


def test_room_frame_from_floor_and_positions():
    rng = np.random.default_rng(3)
    centres = np.array([[2.4, 0.2, 2.6], [4.0, 0.2, 2.6], [5.6, 0.2, 2.6]])  # in a row
    poses = {f"c{i}": CameraPose(_look(c, [c[0], 3.0, 0.0]), None) for i, c in
             enumerate(centres)}
    for p, c in zip(poses.values(), centres):
        p.t_cam_world = -p.R_cam_world @ c
    floor = np.column_stack([rng.uniform(0, 8, 300), rng.uniform(0, 6, 300), np.zeros(300)])
    wall = np.column_stack([rng.uniform(0, 8, 80), np.full(80, 6.0), rng.uniform(0, 3, 80)])
    pts = np.concatenate([floor, wall])
    # The same rig in an arbitrary relative frame: X_rel = (R X + t) / s.
    s, R, t = 0.37, axis_angle([0.3, -1, 0.5], 1.1), np.array([0.4, -2.0, 1.0])
    rel = {n: CameraPose(p.R_cam_world @ R.T, (p.t_cam_world - p.R_cam_world @ R.T @ t) / s)
           for n, p in poses.items()}
    pts_rel = ((R @ pts.T).T + t) / s
    cfg = type("C", (), {"cameras": {n: CameraConfig(n, "sim://x", position_m=c)
                                     for n, c in zip(poses, centres)}})
    s2, R2, t2, fit = _to_room(rel, pts_rel, cfg)
    assert fit["floor_points"] >= 295
    for n, p in rel.items():
        c_room = s2 * R2 @ p.centre_world + t2
        assert np.allclose(c_room, poses[n].centre_world, atol=1e-6)
        R_room = p.R_cam_world @ R2.T
        assert rotation_error_deg(R_room, poses[n].R_cam_world) < 1e-4   # arccos near 1
    floor_room = (s2 * (R2 @ pts_rel[:300].T)).T + t2
    assert np.abs(floor_room[:, 2]).max() < 1e-6


def test_floor_plane_needs_a_floor_below_the_cameras():
    pts = np.random.default_rng(0).uniform(0, 1, (50, 3)) + np.array([0, 0, 5.0])
    with pytest.raises(CalibrationError, match="floor"):
        floor_plane(pts, np.array([[0, 0, 1.0], [1, 0, 1.0]]))


def test_slat_gauge_to_room():
    rng = np.random.default_rng(1)
    room = {f"c{i}": rng.uniform(0, 6, 3) for i in range(4)}
    a = 0.7
    Rg = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    gauge = {n: {"xy": Rg.T @ (c[:2] - [1.0, 2.0])} for n, c in room.items()}
    R, t, dyaw = to_room(gauge, room)
    assert dyaw == pytest.approx(a)
    for n, c in room.items():
        assert np.allclose(R @ gauge[n]["xy"] + t, c[:2])
    assert to_room({"c0": gauge["c0"]}, room) is None


def test_change_gated_marker_ignores_static_red():
    rng = np.random.default_rng(2)
    bg = rng.integers(60, 120, (120, 160, 3), dtype=np.uint8)
    cv2.circle(bg, (30, 30), 8, (30, 30, 220), -1)       # a red poster on the wall
    frames = []
    for k in range(5):
        f = bg.copy()
        cv2.circle(f, (60 + 15 * k, 80), 5, (40, 40, 230), -1)
        frames.append(f)
    det = ChangeGatedMarker.from_frames(frames)
    for k, f in enumerate(frames):
        uv = det.detect(f)
        assert uv is not None and np.allclose(uv, [60 + 15 * k, 80], atol=0.5)
    assert det.detect(bg) is None
    with pytest.raises(ValueError, match="3 or more"):
        ChangeGatedMarker.from_frames(frames[:2])


def test_relocalize_against_a_textured_plane():
    from mocks.world.render import render_plane_view

    rng = np.random.default_rng(5)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (600, 800), dtype=np.uint8), (0, 0), 1.2)
    pitch = 0.005
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    dist = np.array([-0.1, 0.02, 0, 0, 0])

    def view(rvec, centre):
        R = cv2.Rodrigues(np.asarray(rvec, float))[0]
        t = -R @ np.asarray(centre, float)
        return R, t, render_plane_view(tex, pitch, R, t, K, dist, (640, 480), supersample=2)

    R1, t1, img1 = view([0.05, -0.04, 0.0], [2.0, 1.5, -2.5])
    R2, t2, img2 = view([0.12, 0.06, 0.05], [2.2, 1.4, -2.6])
    xy = (np.argwhere(rng.random((60, 80)) < 0.5)[:, ::-1] * 10 + 5.0) * pitch
    X = np.column_stack([xy, np.zeros(len(xy))])
    uv, _ = cv2.projectPoints(X, cv2.Rodrigues(R1)[0], t1, K, dist)
    uv = uv.reshape(-1, 2)
    inside = np.all((uv > 0) & (uv < [639, 479]), axis=1)
    # The map: every keypoint of view 1 on the plane, with its 3-D point (ray meets z = 0).
    kp = cv2.SIFT_create(3000).detect(img1, None)
    kxy = np.array([k.pt for k in kp])
    n = cv2.undistortPoints(kxy.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    rays = (R1.T @ np.column_stack([n, np.ones(len(n))]).T).T
    c1 = -R1.T @ t1
    Xk = c1 + rays * (-c1[2] / rays[:, 2])[:, None]
    pmap = build_map(Xk, [(img1, np.arange(len(Xk)), kxy)])
    assert len(pmap.xyz_world) > 500 and inside.any()
    R, t, st = relocalize(img2, K, dist, pmap)
    assert rotation_error_deg(R, R2) < 0.02
    assert np.linalg.norm(-R.T @ t - (-R2.T @ t2)) < 0.005
    assert st["rms_px"] < 0.5
    with pytest.raises(CalibrationError):
        relocalize(np.zeros((480, 640), np.uint8), K, dist, pmap)


def test_rotation_gauge_recovers_rig_rotation():
    rng = np.random.default_rng(4)
    G = axis_angle(rng.normal(size=3), 0.8)
    true = [axis_angle(rng.normal(size=3), rng.uniform(0, 3)) for _ in range(5)]
    est = [R @ G.T for R in true]        # the same cameras seen from a rotated world
    assert np.allclose(_rotation_gauge(est, true), G, atol=1e-9)


def test_camera_config_is_frozen_dataclass():
    c = CameraConfig("c", "sim://x")
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.url = "y"


def test_densify_triangulates_matches_on_the_plane():
    from calibrate.relocalize import densify
    from mocks.world.render import render_plane_view

    rng = np.random.default_rng(6)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (600, 800), dtype=np.uint8), (0, 0), 1.2)
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    dist = np.array([-0.1, 0.02, 0, 0, 0])
    poses, images = {}, {}
    for name, rvec, centre in (("a", [0.05, -0.04, 0.0], [1.8, 1.5, -2.5]),
                               ("b", [0.02, 0.10, 0.03], [2.3, 1.4, -2.4])):
        R = cv2.Rodrigues(np.asarray(rvec, float))[0]
        t = -R @ np.asarray(centre, float)
        poses[name] = (R, t)
        images[name] = render_plane_view(tex, 0.005, R, t, K, dist, (640, 480), supersample=2)
    pmap = densify(images, poses, {"a": (K, dist), "b": (K, dist)}, [("a", "b")])
    assert len(pmap.xyz_world) > 400 and len(pmap.desc) == len(pmap.xyz_world)
    assert np.median(np.abs(pmap.xyz_world[:, 2])) < 0.002   # the texture lies on z = 0
    assert np.mean(np.abs(pmap.xyz_world[:, 2]) < 0.01) > 0.98


def test_the_walk_ends_once_the_live_estimate_knows_every_camera(caplog):
    """The SLAT stage's walk on the demo rig: the live KF tells the walker what is left and,
    with tracking.stop_when_done, ends the walk at the first step every camera is known
    (intrinsics from the world's truth here: the stage's own input in a run)."""
    import logging
    import types
    from pathlib import Path

    from rig.config import load_config
    from rig.pipeline import stage_slat
    from rig.pipeline.session import Session

    cfg = load_config(Path(__file__).parents[1] / "rig" / "demo" / "sim-rig.toml")
    cfg = dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking,
                                                                stop_when_done=True))
    with caplog.at_level(logging.INFO, logger="rig.pipeline"), Session(cfg) as s:
        gt = s.world.ground_truth()["cameras"]
        intr = {n: types.SimpleNamespace(K=np.array(g["K"]), dist=np.array(g["dist"]),
                                         image_size=tuple(g["image_size"]))
                for n, g in gt.items()}
        cams = stage_slat._cameras(s, intr, list(s.cameras))
        ts, _, _, info = stage_slat._observe(s, cams)
    said = [r.getMessage() for r in caplog.records if r.getMessage().startswith("SLAT, step")]
    assert any("walk to cam" in m for m in said), said
    assert said[-1].endswith("the walk can stop")
    assert info["known_live"] == len(cams)
    assert info["steps_walked"] < cfg.tracking.steps     # it did stop early
    assert max(ts) < info["steps_walked"]
    assert f"SLAT, step {info['steps_walked']}/" in said[-1]


def _fake_clock(monkeypatch, t0: float) -> list[float]:
    """The SLAT stage's clock, under the test's control: sleeping advances it."""
    from rig.pipeline import stage_slat

    clock = [t0]
    monkeypatch.setattr(stage_slat.time, "monotonic", lambda: clock[0])
    monkeypatch.setattr(stage_slat.time, "sleep", lambda s: clock.__setitem__(0, clock[0] + s))
    return clock


def _real_walk(cam, steps: int):
    """A one-camera real-rig session (no world) walking ``steps`` steps of 0.25 s, and its
    SLAT camera (64 x 48 pixels)."""
    import types
    from pathlib import Path

    from rig.config import load_config
    from track.scenario import ScenarioCamera

    cfg = load_config(Path(__file__).parents[1] / "rig" / "demo" / "sim-rig.toml")
    cfg = dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, steps=steps,
                                                                step_s=0.25))
    session = types.SimpleNamespace(config=cfg, cameras={"cam0": cam}, simulated=False,
                                    world=None)
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    return session, {"cam0": ScenarioCamera(K, np.zeros(5), (64, 48), 2.4, np.radians(35.0))}


def test_a_real_walk_steps_on_a_fixed_clock(monkeypatch):
    """On a real rig the walk's steps start every step_s whatever the grabbing, detection and
    live filter take (a fake clock: each grab takes 30 ms), and a step whose time has passed
    gets no frames."""
    import types

    from rig.pipeline import stage_slat

    clock = _fake_clock(monkeypatch, 100.0)
    starts = []

    class Cam:
        def grab(self):
            starts.append(clock[0])
            clock[0] += 0.6 if len(starts) == slow else 0.03
            img = np.full((48, 64, 3), 110, np.uint8)
            if slow:     # a red marker moving 5 px per grab
                cv2.circle(img, (9 + 5 * len(starts), 24), 3, (0, 0, 255), -1)
            return types.SimpleNamespace(image=img)

    session, cams = _real_walk(Cam(), 6)
    slow = 0
    ts, _, _, info = stage_slat._observe(session, cams)
    np.testing.assert_allclose(starts, 100.0 + 0.25 * np.arange(6), atol=1e-9)
    assert ts == [] and info["steps_walked"] == 6 and info["known_live"] == 0
    assert info["steps_without_frames"] == 0
    # the third grab takes 0.6 s and ends at 101.1: step 3 (100.75) has passed by more than
    # half a step and gets no frames (grabbed now, they would be taken for its time); step 4
    # (101.0) is grabbed at once, 0.4 steps late, as a recording's timestamps are rounded
    slow, starts[:] = 3, []
    clock[0] = 100.0
    ts, _, _, info = stage_slat._observe(session, cams)
    np.testing.assert_allclose(starts, [100.0, 100.25, 100.5, 101.1, 101.25], atol=1e-9)
    assert info["steps_walked"] == 6 and info["steps_without_frames"] == 1
    assert ts == [0, 1, 2, 4, 5]      # each detection at the step its frame was grabbed for


def test_the_walker_sees_the_advice_on_the_walk_page(monkeypatch, caplog):
    """On a real rig the walk serves the walker's page (its URL in the log): during the walk
    it shows each step and what the log says is left; when the walk ends it says so, and the
    stage stops serving it. With walk_page = "off" there is none."""
    import json
    import logging
    import types
    import urllib.error
    import urllib.request

    from rig.pipeline import stage_slat

    pages = []

    class Page(stage_slat.WalkPage):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            pages.append(self)

    def fetch():
        with urllib.request.urlopen(pages[0].url() + "walk.json", timeout=5) as r:
            return json.loads(r.read())

    monkeypatch.setattr(stage_slat, "WalkPage", Page)
    monkeypatch.setattr(stage_slat, "ADVICE_EVERY_S", 0.5)    # advice every 2 steps
    _fake_clock(monkeypatch, 0.0)
    seen = []

    class Cam:
        def grab(self):
            seen.append(fetch())
            return types.SimpleNamespace(image=np.zeros((48, 64, 3), np.uint8))

    session, cams = _real_walk(Cam(), 6)
    with caplog.at_level(logging.INFO, logger="rig.pipeline"):
        _, _, _, info = stage_slat._observe(session, cams)
    assert len(pages) == 1 and any(pages[0].url() in r.getMessage() for r in caplog.records)
    assert [s["step"] for s in seen] == [0, 1, 2, 3, 4, 5]
    assert seen[2]["advice"] == "0/1 cameras known; not seen yet: cam0" == info["advice"]
    assert not any(s["ended"] for s in seen) and seen[0]["marker"] == "#ff0000"
    last = pages[0].state()
    assert last["ended"] and last["step"] == 6 and last["advice"] == info["advice"]
    with pytest.raises(urllib.error.URLError):
        fetch()                        # no longer served
    pages.clear()
    session.config = dataclasses.replace(session.config, tracking=dataclasses.replace(
        session.config.tracking, walk_page="off"))
    seen.clear()
    Cam.grab = lambda self: types.SimpleNamespace(image=np.zeros((48, 64, 3), np.uint8))
    stage_slat._observe(session, cams)
    assert pages == []


def test_the_walk_waits_for_the_walkers_page(monkeypatch, caplog):
    """With walk_page_wait_s the walk starts once the page is opened (here by a browser 0.3 s
    after the stage starts serving it); no page within the time: a warning, and the walk
    starts anyway."""
    import logging
    import threading
    import types
    import urllib.request

    from rig.pipeline import stage_slat

    events, pages, serving = [], [], threading.Event()

    class Page(stage_slat.WalkPage):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            pages.append(self)
            serving.set()

        def _get(self, path):
            if path == "walk.json":
                events.append("opened")    # before the page counts as opened
            return super()._get(path)

    def browser():
        # real waits: the stage's clock (time.sleep included) is the fake one here
        serving.wait(30)
        threading.Event().wait(0.3)
        urllib.request.urlopen(pages[0].url() + "walk.json", timeout=5).read()

    class Cam:
        def grab(self):
            events.append("grab")
            return types.SimpleNamespace(image=np.zeros((48, 64, 3), np.uint8))

    monkeypatch.setattr(stage_slat, "WalkPage", Page)
    _fake_clock(monkeypatch, 0.0)
    session, cams = _real_walk(Cam(), 3)
    session.config = dataclasses.replace(session.config, tracking=dataclasses.replace(
        session.config.tracking, walk_page_wait_s=30.0))
    opener = threading.Thread(target=browser)
    opener.start()
    stage_slat._observe(session, cams)
    opener.join()
    assert events == ["opened", "grab", "grab", "grab"]
    events.clear()
    pages.clear()
    session.config = dataclasses.replace(session.config, tracking=dataclasses.replace(
        session.config.tracking, walk_page_wait_s=0.2))
    with caplog.at_level(logging.WARNING, logger="rig.pipeline"):
        stage_slat._observe(session, cams)
    assert events == ["grab", "grab", "grab"]
    assert any("not opened within 0.2 s" in r.getMessage() for r in caplog.records)


def test_a_busy_walk_page_port_is_a_config_error():
    """The walker's page on a port another program holds: a one-line error naming the field,
    before any step is walked."""
    import socket

    from drivers.errors import ConfigError
    from rig.pipeline import stage_slat

    grabs = []

    class Cam:
        def grab(self):
            grabs.append(1)

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        session, cams = _real_walk(Cam(), 4)
        session.config = dataclasses.replace(session.config, tracking=dataclasses.replace(
            session.config.tracking, walk_page_port=held.getsockname()[1]))
        with pytest.raises(ConfigError) as e:
            stage_slat._observe(session, cams)
    msg = str(e.value)
    assert "tracking.walk_page_port" in msg and "cannot serve the walker's page" in msg, msg
    assert "\n" not in msg and grabs == []


def test_a_failing_live_estimate_does_not_lose_the_walk(monkeypatch, caplog):
    """The live KF failing mid-walk (injected at its 3rd step) costs the advice, not the walk:
    every step is still grabbed and the stage's final detection runs."""
    import logging
    import types

    from rig.pipeline import stage_slat
    from track.live import LiveSlat

    calls = []

    def failing_step(self, detections):
        calls.append(1)
        if len(calls) == 3:
            raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(LiveSlat, "step", failing_step)
    _fake_clock(monkeypatch, 0.0)      # no step is late, however loaded the machine
    grabs = []

    class Cam:
        def grab(self):
            grabs.append(1)
            return types.SimpleNamespace(image=np.zeros((48, 64, 3), np.uint8))

    session, cams = _real_walk(Cam(), 8)
    with caplog.at_level(logging.WARNING, logger="rig.pipeline"):
        _, _, _, info = stage_slat._observe(session, cams)
    assert len(grabs) == 8 and len(calls) == 3
    assert info["steps_walked"] == 8 and info["known_live"] is None
    assert "failed at step 3" in info["advice"]
    assert any("live estimate failed" in r.getMessage() and "SVD" in r.getMessage()
               for r in caplog.records)


def test_the_walkers_advice_is_in_the_picture(tmp_path):
    """What the SLAT stage told the walker goes into the run's rerun recording, on the walk's
    own timeline."""
    import json

    from rig.pipeline.visualise import _slat
    from rig.viz import Viz, load_rrd_entities

    (tmp_path / "slat").mkdir()
    (tmp_path / "slat" / "poses.json").write_text(json.dumps(
        {"trajectory": [[0.0, 0.0], [0.1, 0.0]], "cameras": {}}))
    (tmp_path / "slat" / "result.json").write_text(json.dumps(
        {"live": {"said": [[7, "0/2 cameras known; not seen yet: cam0, cam1"],
                           [14, "2/2 cameras known: the walk can stop"]]}}))
    with Viz(tmp_path / "r.rrd") as viz:
        _slat(viz, tmp_path)
    assert {"/slat/advice", "/world/slat/trajectory"} <= load_rrd_entities(tmp_path / "r.rrd")
