"""Live SLAT: the online filter fed one step at a time, and what it tells the walker."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import SolverError
from track import synth
from track.engine import OnlineFilter
from track.kf import JointKF
from track.live import LiveSlat
from track.observation import models_from_scenario
from track.slat import run_kf


def _feed(live: LiveSlat, sc, steps: int) -> None:
    names = sc.camera_names
    for k in range(steps):
        rows = np.flatnonzero(sc.t == k)
        live.step({names[sc.cam[r]]: sc.uv[r] for r in rows})


@pytest.fixture(scope="module")
def tower():
    return synth.generate("tower", 1)


def _live(sc) -> LiveSlat:
    return LiveSlat(sc.cameras, sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std)


def test_step_by_step_is_the_recorded_run(tower):
    """Fed the scenario's rows as they come, the live filter ends where run_kf ends (the same
    engine, re-linearisations included), and its scenario is the one it was fed."""
    sc, _ = tower
    live = _live(sc)
    _feed(live, sc, sc.steps)
    ref = run_kf(sc)
    got = live.poses()
    assert set(got) == set(ref.poses)
    for n, (m, P) in ref.poses.items():
        np.testing.assert_allclose(got[n][0], m, atol=1e-12)
        np.testing.assert_allclose(got[n][1], P, atol=1e-12)
    assert live.filter.result().relinearised == ref.run.relinearised
    back = live.scenario()
    np.testing.assert_array_equal(back.t, sc.t)
    np.testing.assert_array_equal(back.cam, sc.cam)
    np.testing.assert_array_equal(back.uv, sc.uv)


def test_the_walker_is_sent_to_the_cameras_still_unsure(tower):
    """Part-way round, the advice names the unsure cameras nearest first, each with a point
    that camera really looks at (checked against its true pose), and the unseen ones."""
    sc, truth = tower
    live = _live(sc)
    _feed(live, sc, 60)
    st = {s.name: s for s in live.status()}
    unseen = [n for n, s in st.items() if not s.seen]
    assert unseen, "the test needs a camera the marker has not reached by step 60"
    targets = live.next_targets()
    assert sorted(n for n, _, _ in targets) == sorted(n for n, s in st.items()
                                                     if s.seen and not s.done)
    assert targets, "the test needs a seen camera that is still unsure at step 60"
    dist = [d for _, _, d in targets]
    assert dist == sorted(dist)
    # the target in the gauge frame, carried into the world by the gauge's true pose
    g = truth["cameras"][live.names[live.filter.gauge]]
    c, s = np.cos(g["yaw"]), np.sin(g["yaw"])
    for n, xy, _ in targets:
        w = np.array([g["x"] + c * xy[0] - s * xy[1], g["y"] + s * xy[0] + c * xy[1]])
        p = truth["cameras"][n]
        m = live.models[n]
        uv, ok = m.project(w[None], np.array([[p["x"], p["y"], p["yaw"]]]))
        assert ok[0] and m.in_image(uv, margin_px=0.0)[0], f"{n}: target {w} is out of view"
    line = live.advice()
    assert line.startswith(f"{sum(s.done for s in st.values())}/{len(st)} cameras known")
    assert targets[0][0] in line and unseen[0] in line


def test_a_finished_walk_says_stop(tower):
    sc, _ = tower
    live = LiveSlat(sc.cameras, sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std,
                    max_radius_m=10.0, max_yaw_deg=90.0)
    assert not live.done() and "not seen yet" in live.advice()
    _feed(live, sc, sc.steps)
    assert live.done()
    assert live.advice().endswith("the walk can stop")


def test_bad_detections_are_refused_with_what_was_expected(tower):
    sc, _ = tower
    live = _live(sc)
    with pytest.raises(ValueError, match=r"unknown camera.*nosuch"):
        live.step({"nosuch": np.zeros(2)})
    models = models_from_scenario(sc)
    f = OnlineFilter(models, JointKF(models, 3.0, 0.01), 3.0)
    with pytest.raises(ValueError, match="step 0: 2 cameras for 1 pixels"):
        f.step([0, 1], np.zeros((1, 2)))
    with pytest.raises(ValueError, match="camera index out of"):
        f.step([len(models)], np.zeros((1, 2)))
    with pytest.raises(ValueError, match="step 0: non-finite pixel for camera 1"):
        f.step([0, 1], [[10.0, 20.0], [np.nan, 3.0]])
    f.step([], np.zeros((0, 2)))
    with pytest.raises(SolverError, match="nothing to localise"):
        f.result()
