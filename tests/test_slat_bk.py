"""Boyen-Koller filter: clique structure and calibration of its 95 % regions (issue 8)."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from track import synth
from track.bk import LAGS, BKFilter
from track.engine import run_filter
from track.gauge import errors
from track.junction_tree import build_junction_tree
from track.observation import models_from_scenario
from track.slat import _result
from track.synth import tower


@cache
def _room():
    # 16 cameras, ~7 of them see the object at each step: where BK's projection loses most
    return synth.mixed_room(seed=1, false_rate=0.0, steps_wp=6)


def _bk(sc, strategy: str, conservative: bool = False, lags: int = 0):
    models = models_from_scenario(sc)
    g = int(sc.cam[np.argmin(sc.t)])
    tree = build_junction_tree(sc.t, sc.cam, len(sc.cameras), 3, root=g, exclude=(g,),
                               strategy=strategy)
    bk = BKFilter(models, tree, sc.pixel_noise_std, sc.velocity_noise_std,
                  conservative=conservative, lags=lags)
    run = run_filter(sc.t, sc.cam, sc.uv, models, bk, sc.pixel_noise_std, steps=sc.steps)
    return _result("bk", sc, run)


def test_conservative_rollup_keeps_95_percent_regions_honest():
    sc, truth = _room()
    plain = errors(_bk(sc, "blocks", False).poses, _bk_gauge(sc), truth)
    safe_res = _bk(sc, "blocks", True)
    safe = errors(safe_res.poses, safe_res.gauge, truth)
    # measured 53 % vs 93 % (15 cameras): the plain projection counts the cliques' shared
    # evidence on the object once per clique; the bound of the dropped coupling does not
    assert plain["inside95"] < 0.75
    assert safe["inside95"] >= 0.85
    assert safe["rms_m"] < 0.06
    assert set(safe_res.poses) == {sc.camera_names[c] for c in set(sc.cam.tolist())}


def _bk_gauge(sc) -> str:
    return sc.camera_names[int(sc.cam[np.argmin(sc.t)])]


def test_conservative_rollup_needs_cliques_that_share_only_the_object():
    sc, _ = _room()
    g = int(sc.cam[np.argmin(sc.t)])
    tree = build_junction_tree(sc.t, sc.cam, len(sc.cameras), 3, root=g, exclude=(g,),
                               strategy="tree")
    with pytest.raises(ValueError, match="share no camera"):
        BKFilter(models_from_scenario(sc), tree, 3.0, 0.01, conservative=True)


@pytest.mark.parametrize("strategy", ["tree", "chain", "blocks", "spectral"])
def test_cliques_hold_every_camera_but_the_gauge_and_none_is_empty(strategy):
    rng = np.random.default_rng(5)
    n = 12
    t = np.sort(rng.integers(0, 300, 600))
    cam = rng.integers(0, n, 600)
    g = int(cam[0])
    for k in (2, 3, 4):
        tree = build_junction_tree(t, cam, n, k, root=g, exclude=(g,), strategy=strategy)
        tree.check()
        assert all(0 < len(c) <= k for c in tree.cliques)
        assert set(tree.cameras()) == set(cam.tolist()) - {g}
        if strategy == "blocks":
            assert not any(tree.separator(a, b) for a, b in tree.edges)


def test_past_positions_in_the_separators_keep_bk_calibrated():
    # a short walk in the mixed room (~7 cameras see the object per step): the paper's BK
    # (lags 0) counts their shared evidence on the object once per clique
    sc, truth = synth.mixed_room(seed=3, false_rate=0.0, steps_wp=5)
    old = errors(_bk(sc, "chain", lags=0).poses, _bk_gauge(sc), truth)
    new = errors(_bk(sc, "chain", lags=LAGS).poses, _bk_gauge(sc), truth)

    def mean_d2(e):
        return float(np.mean([c["d2"] for c in e["per_camera"].values()]))

    # measured: mean d2 of the true positions (2 when calibrated, chi-square 2 dof) 3.0 with
    # the old roll-up, 1.2 with the past positions; every camera inside its 95 % ellipse
    assert mean_d2(new) <= 2.5 < mean_d2(old)
    assert new["inside95"] >= 0.9
    assert new["rms_m"] <= 1.05 * old["rms_m"]


def test_past_positions_are_exact_within_one_clique():
    """With every camera in one clique the past positions are exact copies and the roll-up
    marginalises the oldest exactly: the lags change nothing."""
    sc, _ = tower(seed=3, laps=1)
    sub = sc.first_steps(120)
    models = models_from_scenario(sub)
    g = int(sub.cam[np.argmin(sub.t)])
    tree = build_junction_tree(sub.t, sub.cam, len(sub.cameras), len(sub.cameras), root=g,
                               exclude=(g,))
    assert len(tree.cliques) == 1
    out = []
    for lags in (0, 3):
        bk = BKFilter(models, tree, sub.pixel_noise_std, sub.velocity_noise_std, lags=lags)
        out.append(_result("bk", sub, run_filter(sub.t, sub.cam, sub.uv, models, bk,
                                                 sub.pixel_noise_std, steps=sub.steps)))
    assert out[0].poses.keys() == out[1].poses.keys()
    for n, (m, P) in out[0].poses.items():
        np.testing.assert_allclose(out[1].poses[n][0], m, atol=1e-6)
        np.testing.assert_allclose(out[1].poses[n][1], P, atol=1e-8)
    bk = out[1].run.backend
    # the newest past position is the object's position one step before the last
    assert bk.beliefs[0].mean.size == 4 + 5 * len(tree.cliques[0]) + 6


def test_message_survives_an_eigh_that_does_not_converge(monkeypatch):
    """numpy's eigh can fail on a well-conditioned separator; absorb then uses scipy's."""
    from track import bk as bkmod

    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 4 + 10 + 4))
    b = bkmod.CliqueBelief([3, 5], rng.normal(size=18), X.T @ X / 40, lags=2)
    sep_mean = b.mean[b.sep_idx([5])] + 0.1
    sep_cov = 0.5 * b.cov[np.ix_(b.sep_idx([5]), b.sep_idx([5]))]
    ref = bkmod.CliqueBelief(b.cams, b.mean.copy(), b.cov.copy(), 2)
    bkmod.absorb(ref, [5], sep_mean, sep_cov)

    def no_convergence(*a, **k):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")

    monkeypatch.setattr(np.linalg, "eigh", no_convergence)
    bkmod.absorb(b, [5], sep_mean, sep_cov)
    np.testing.assert_allclose(b.mean, ref.mean, atol=1e-10)
    np.testing.assert_allclose(b.cov, ref.cov, atol=1e-10)
    # the separator now carries the message exactly
    np.testing.assert_allclose(b.cov[np.ix_(b.sep_idx([5]), b.sep_idx([5]))], sep_cov,
                               atol=1e-10)
