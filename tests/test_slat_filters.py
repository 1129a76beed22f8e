"""SLAT filters against ground truth: KF, BK, batch cross-check, outlier gating, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_rig
from slat_helpers import small_tower

from track.batch import batch_map
from track.gauge import errors
from track.scenario import read_scenario, write_scenario
from track.slat import run_bk, run_kf
from track.stopping import status


@pytest.fixture(scope="module")
def tower_runs():
    sc, truth = small_tower()
    kf = run_kf(sc)
    return sc, truth, kf, batch_map(sc, kf)


def test_kf_poses_every_seen_camera_within_noise(tower_runs):
    sc, truth, kf, _ = tower_runs
    seen = {sc.camera_names[c] for c in set(sc.cam.tolist())}
    assert set(kf.poses) == seen
    e = errors(kf.poses, kf.gauge, truth)
    # 3 px at ~2-8 m with f = 450 px is 1-5 cm per observation; many observations average
    assert e["rms_m"] < 0.06
    assert e["inside95"] >= 0.8
    assert e["rms_yaw_deg"] < 2.0


def test_kf_agrees_with_batch_map(tower_runs):
    _, truth, kf, batch = tower_runs
    ek, eb = errors(kf.poses, kf.gauge, truth), errors(batch.poses, batch.gauge, truth)
    assert eb["rms_m"] < 0.06
    assert ek["rms_m"] <= 1.5 * eb["rms_m"] + 0.005
    # the two estimates are close to each other, camera by camera
    for n, (m, _) in kf.poses.items():
        assert np.linalg.norm(m[:2] - batch.poses[n][0][:2]) < 0.1


def test_bk_close_to_kf(tower_runs):
    sc, truth, kf, _ = tower_runs
    bk = run_bk(sc, clique_size=3)
    e = errors(bk.poses, bk.gauge, truth)
    assert set(bk.poses) == set(kf.poses)
    assert e["rms_m"] < 0.08
    # with every camera in one clique BK is the joint KF (message passing is exact)
    whole = run_bk(sc, clique_size=len(sc.cameras))
    assert whole.info["cliques"] == 1
    for n, (m, P) in kf.poses.items():
        np.testing.assert_allclose(whole.poses[n][0], m, atol=1e-8)
        np.testing.assert_allclose(whole.poses[n][1], P, atol=1e-10)


def test_false_detections_are_gated_out():
    sc, truth = small_tower(seed=4, false_rate=0.03)
    res = run_kf(sc)
    false = np.zeros(sc.t.size, bool)
    false[truth["false_rows"]] = True
    assert false.sum() > 10
    # most false rows are rejected, almost every true row is used
    assert (~res.accepted[false]).mean() >= 0.8
    assert res.accepted[~false].mean() >= 0.97
    assert errors(res.poses, res.gauge, truth)["rms_m"] < 0.08


def test_stopping_rule_marks_unseen_and_uncertain_cameras(tower_runs):
    sc, _, kf, _ = tower_runs
    poses = dict(kf.poses)
    poses.pop(next(n for n in poses if n != kf.gauge))
    st = status(poses, sc.camera_names, max_radius_m=1e-6)
    assert not any(s.done for s in st if s.name != kf.gauge)
    assert sum(not s.seen for s in st) == 1
    st = status(kf.poses, sc.camera_names, max_radius_m=10.0, max_yaw_deg=90)
    assert all(s.done for s in st)


def test_cli_sim_and_slat(tmp_path):
    sc, _ = small_tower()
    scen = tmp_path / "scen"
    write_scenario(scen, sc)
    assert read_scenario(scen).t.size == sc.t.size
    out = tmp_path / "poses.json"
    run_rig("slat", scen, "--out", out, "--plot", tmp_path / "p.png", "--rerun",
            tmp_path / "p.rrd", "-q", check=True)
    assert (tmp_path / "p.rrd").stat().st_size > 1000
    doc = json.loads(out.read_text())
    assert set(doc["cameras"]) == {sc.camera_names[c] for c in set(sc.cam.tolist())}
    g = doc["cameras"][doc["gauge"]]
    assert (g["x"], g["y"], g["yaw"]) == (0.0, 0.0, 0.0)
    assert len(doc["trajectory"]) == sc.steps
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
    # the summary names the cameras that still need the marker (here: all but the gauge)
    p = run_rig("slat", scen, "--out", out, "--stop-radius", "1e-6", check=True)
    todo = json.loads(out.read_text())["still_need_marker"]
    assert todo and f"{len(todo)} still need the marker ({todo[0]}, " in p.stdout + p.stderr


def test_cli_errors_are_one_line(tmp_path):
    p = run_rig("slat", tmp_path / "missing", "--out", tmp_path / "o.json")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "error:" in p.stderr
    scen = tmp_path / "bad"
    scen.mkdir()
    sc, _ = small_tower()
    write_scenario(scen, sc)
    (scen / "observations.csv").write_text("t,camera,u,v\n0,nosuchcam,1,2\n")
    p = run_rig("slat", scen, "--out", tmp_path / "o.json")
    assert p.returncode == 2 and "observations.csv:2" in p.stderr and "nosuchcam" in p.stderr
    (scen / "observations.csv").write_text("t,cam,u,v\n")
    p = run_rig("slat", scen, "--out", tmp_path / "o.json")
    assert p.returncode == 2 and "header" in p.stderr
    p = run_rig("slat", scen, "--out", tmp_path / "o.json", "--method", "nope")
    assert p.returncode == 2


def test_camera_seen_once_is_a_ring(tmp_path):
    sc, truth = small_tower()
    names = sc.camera_names
    gauge = int(sc.cam[0])
    once = next(c for c in range(len(names)) if c != gauge and (sc.cam == c).sum() > 5)
    rows = np.flatnonzero(sc.cam == once)
    keep = np.ones(sc.t.size, bool)
    keep[rows[1:]] = False
    from track.scenario import Scenario

    sub = Scenario(sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std, sc.cameras,
                   sc.t[keep], sc.cam[keep], sc.uv[keep])
    res = run_kf(sub)
    n = names[once]
    assert np.sqrt(res.poses[n][1][2, 2]) > 1.0          # yaw unknown: about uniform
    s = res.region_samples(n, 500)
    m_anchor = res.rop[n][0][:2]
    r = np.linalg.norm(s - m_anchor, axis=1)
    # samples spread all round the anchor at nearly one radius: a ring, not a blob
    ang = np.arctan2(*(s - m_anchor).T[::-1])
    assert np.ptp(ang) > 5.0 and r.std() < 0.2 * r.mean()
    # and the true camera lies on that ring
    from track.gauge import truth_in_gauge

    t = truth_in_gauge(truth, res.gauge)[n][:2]
    assert abs(np.linalg.norm(t - m_anchor) - r.mean()) < 3 * r.std() + 0.1
    from rig.viz_slat import plot_png

    plot_png(tmp_path / "ring.png", res)
    assert (tmp_path / "ring.png").stat().st_size > 1000


def test_cli_bk_lags_and_cliques(tmp_path):
    """``--lags`` (0: the paper's BK) and ``--cliques`` reach BK and are refused for the
    other methods."""
    sc, _ = small_tower()
    short = sc.first_steps(120)
    scen = tmp_path / "scen"
    write_scenario(scen, short)
    docs = {}
    for lags, cliques in (("0", "chain"), ("4", "chain"), ("4", "tree")):
        out = tmp_path / f"bk{lags}{cliques}.json"
        run_rig("slat", scen, "--out", out, "--method", "bk", "--lags", lags,
                "--cliques", cliques, "-q", check=True)
        d = docs[lags, cliques] = json.loads(out.read_text())
        assert d["bk_lags"] == int(lags) and d["bk_cliques"] == cliques
        assert set(d["cameras"]) == {sc.camera_names[c] for c in set(short.cam.tolist())}
    # the lags and the cliques change the estimate (the lags keep couplings the paper's
    # roll-up drops; other cliques drop other couplings)
    xy = {k: np.array([[c["x"], c["y"]] for c in d["cameras"].values()]) for k, d in docs.items()}
    assert np.abs(xy["0", "chain"] - xy["4", "chain"]).max() > 1e-6
    assert np.abs(xy["4", "tree"] - xy["4", "chain"]).max() > 1e-6
    for bad, what in ((("--method", "bk", "--lags", "-1"), ">= 0"),
                      (("--lags", "2"), "--method bk only"),
                      (("--cliques", "tree"), "--method bk only"),
                      (("--method", "bk", "--distributed", "--cliques", "tree"),
                       "got --method bk --distributed"),
                      (("--method", "bk", "--cliques", "ring"), "invalid choice")):
        p = run_rig("slat", scen, "--out", tmp_path / "x.json", *bad)
        assert p.returncode == 2 and p.stderr.count("\n") == 1 and what in p.stderr, p.stderr
    assert not (tmp_path / "x.json").exists()
