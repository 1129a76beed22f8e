"""Re-linearising the past at loop closures (track.relinearise, the engine's triggers)."""

from __future__ import annotations

import numpy as np
import pytest
from slat_helpers import small_tower

from track.batch import batch_map
from track.gauge import errors
from track.motion import OBJECT_DIM
from track.relinearise import LaplaceState, laplace_state, rebuild
from track.rop import to_absolute_gaussian
from track.slat import run_bk, run_kf
from track.synth import grid


def _random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def test_laplace_state_over_the_whole_run_is_the_batch_map():
    """The window ending at the last step is the batch MAP: same camera means and covariances,
    and the object state is (p_T, p_T - p_{T-1}) plus one step of velocity noise."""
    sc, _ = small_tower()
    kf = run_kf(sc, relinearise=False)
    b = batch_map(sc, kf)
    names = sc.camera_names
    gauge = names.index(kf.gauge)
    cams = [names.index(n) for n in kf.poses if names.index(n) != gauge]
    t0 = kf.run.first_step
    used = kf.accepted & (sc.t >= t0)
    step = int(sc.t[used].max())
    s = laplace_state(sc, [m for m in _models(sc)], used, step, t0, gauge,
                      kf.trajectory[t0:step + 1], cams,
                      np.array([kf.poses[names[c]][0] for c in cams]), lags=3)
    for c in cams:
        i = s.camera(c)
        np.testing.assert_allclose(s.mean[i[:2]], b.poses[names[c]][0][:2], atol=1e-6)
        np.testing.assert_allclose(s.cov[np.ix_(i, i)], b.poses[names[c]][1], rtol=1e-5,
                                   atol=1e-12)
    np.testing.assert_allclose(s.mean[:2], b.trajectory[step], atol=1e-6)
    np.testing.assert_allclose(s.mean[2:4], b.trajectory[step] - b.trajectory[step - 1],
                               atol=1e-6)
    lag = s.lag_index()
    np.testing.assert_allclose(s.mean[lag[:2]], b.trajectory[step - 1], atol=1e-6)
    np.testing.assert_allclose(s.mean[lag[4:6]], b.trajectory[step - 3], atol=1e-6)
    # Var(v) = Var(p_T - p_{T-1}) + sigma_v^2: the velocity noise of the step ahead
    assert np.all(np.diag(s.cov)[2:4] > sc.velocity_noise_std ** 2)
    assert np.all(np.linalg.eigvalsh(s.cov) > -1e-12)


def _models(sc):
    from track.observation import models_from_scenario

    return models_from_scenario(sc)


def test_rebuild_settled_blocks_are_the_map_pose_and_young_blocks_keep_their_conditional():
    rng = np.random.default_rng(4)
    n = OBJECT_DIM + 5 * 3                     # object, cameras 0, 1 (settled), 2 (young)
    mean, cov = rng.normal(size=n), _random_spd(rng, n, 0.2)

    def blk(c):
        return np.arange(OBJECT_DIM + 5 * c, OBJECT_DIM + 5 * c + 5)

    m_obj = OBJECT_DIM + 3 * 2
    S = _random_spd(rng, m_obj, 0.05)
    # the state's object marginal equals the filter's: the young block must not change
    S[:4, :4] = cov[:4, :4]
    smean = rng.normal(size=m_obj)
    smean[:4] = mean[:4]
    state = LaplaceState([0, 1], smean, S, 0, np.zeros(0, bool))
    young_before = mean[blk(2)].copy(), cov[np.ix_(blk(2), blk(2))].copy()
    m2, c2 = mean.copy(), cov.copy()
    rebuild(m2, c2, [0, 1, 2], blk, state)
    for c in (0, 1):
        mu, P = to_absolute_gaussian(m2[blk(c)], c2[np.ix_(blk(c), blk(c))])
        i = state.camera(c)
        np.testing.assert_allclose(mu, state.mean[i], atol=1e-9)
        np.testing.assert_allclose(P, state.cov[np.ix_(i, i)], rtol=2e-3, atol=1e-12)
    np.testing.assert_allclose(m2[:4], state.mean[:4])
    np.testing.assert_allclose(c2[:4, :4], state.cov[:4, :4])
    np.testing.assert_allclose(m2[blk(2)], young_before[0], atol=1e-12)
    np.testing.assert_allclose(c2[np.ix_(blk(2), blk(2))], young_before[1], atol=1e-12)
    assert np.min(np.linalg.eigvalsh(0.5 * (c2 + c2.T))) > -1e-10
    # a new object estimate moves the young block along its regression on the object
    state.mean[:2] += 0.3
    m3, c3 = mean.copy(), cov.copy()
    rebuild(m3, c3, [0, 1, 2], blk, state)
    K = cov[np.ix_(blk(2), range(4))] @ np.linalg.inv(cov[:4, :4])
    np.testing.assert_allclose(m3[blk(2)], mean[blk(2)] + K @ (state.mean[:4] - mean[:4]),
                               atol=1e-10)


@pytest.fixture(scope="module")
def small_grid():
    """A 3 x 6 overhead grid, walked twice round: a loop whose chain the plain KF bends
    wrongly (seed chosen so that the plain filter's error is several times the batch's)."""
    return grid(seed=GRID_SEED, rows=3, cols=6)


GRID_SEED = 0


def test_relinearising_at_loop_closures_brings_the_kf_to_the_batch(small_grid):
    sc, truth = small_grid
    plain = run_kf(sc, relinearise=False)
    relin = run_kf(sc)
    batch = batch_map(sc, relin)
    ep, er, eb = (errors(r.poses, r.gauge, truth) for r in (plain, relin, batch))
    assert relin.run.relinearised                      # the trigger fired
    assert not plain.run.relinearised
    assert set(relin.poses) == set(plain.poses)
    # the fault: without re-linearisation the loop closes on a wrongly bent chain
    assert ep["rms_m"] > 2.0 * eb["rms_m"]
    assert er["rms_m"] <= 1.3 * eb["rms_m"]
    assert er["inside95"] >= 0.85


def test_bk_relinearises_like_the_kf(small_grid):
    # The chain cliques: this checks the re-linearisation, not the cliques. On this one draw
    # the default tree cliques land at 1.73x the batch (100 % inside); over nine draws of
    # such grids the two strategies average the same ratio, 1.12 (docs/benchmarks/slat.md,
    # "Cliques").
    sc, truth = small_grid
    bk = run_bk(sc, clique_size=3, cliques="chain")
    batch = batch_map(sc, bk)
    e, eb = errors(bk.poses, bk.gauge, truth), errors(batch.poses, batch.gauge, truth)
    assert bk.run.relinearised
    assert e["rms_m"] <= 1.5 * eb["rms_m"]
    assert e["inside95"] >= 0.85


def _engine_run(sc, relinearise: bool, backend=None, **kw):
    from track.engine import run_filter
    from track.kf import JointKF
    from track.slat import _result

    models = _models(sc)
    kf = (backend or JointKF)(models, sc.pixel_noise_std, sc.velocity_noise_std)
    run = run_filter(sc.t, sc.cam, sc.uv, models, kf, sc.pixel_noise_std, steps=sc.steps,
                     relinearise_velocity_std=sc.velocity_noise_std if relinearise else None,
                     **kw)
    return run, _result("kf", sc, run)


def test_a_closure_the_gate_refuses_is_readmitted_by_the_map(small_grid):
    """With the drift trigger off, the closing camera's and the gauge's pixels fail the gate:
    the plain filter rejects them and inflates its covariance; re-linearising with those rows
    in the MAP's start takes them in and closes the loop."""
    sc, truth = small_grid
    plain, p = _engine_run(sc, False, relinearise_shift=np.inf)
    relin, r = _engine_run(sc, True, relinearise_shift=np.inf)
    assert (~plain.accepted).sum() >= 5 and plain.inflations > 0
    causes = {c for _, c in relin.relinearised}
    assert causes and causes <= {"gate", "gauge"}
    assert relin.inflations == 0
    assert (~relin.accepted).sum() == 0            # no genuine row is lost at the closure
    assert errors(p.poses, p.gauge, truth)["rms_m"] > 0.5
    assert errors(r.poses, r.gauge, truth)["rms_m"] < 0.05


@pytest.mark.parametrize("seed, cause", [(0, "gate"), (8, "gauge")])
def test_a_closure_within_the_cool_down_runs_before_a_reset_or_fading_memory(seed, cause):
    """The fault (the grid, seed 1, noise draw 1001: docs/benchmarks/slat.md): a loop closes a
    few steps after another re-linearisation, inside the cool-down. Held back, the closing
    cameras were reset, or (the gauge's pixels) the whole covariance inflated, and the chain
    stayed bent. A cool-down longer than the walk makes the second closure such a one: it
    must still run, once its rejections would reset or inflate (held back, these two runs
    inflated 2 and 3 times and ended 0.195 and 0.172 m off)."""
    sc, truth = grid(seed=seed, rows=3, cols=6)
    run, r = _engine_run(sc, True, relinearise_shift=np.inf, relinearise_every=10 ** 6)
    assert [c for _, c in run.relinearised][1:] == [cause]
    assert run.inflations == 0
    assert (~run.accepted).sum() <= 1
    e = errors(r.poses, r.gauge, truth)
    assert e["rms_m"] < 0.05 and e["inside95"] >= 0.85


def test_a_camera_fading_memory_widens_stays_in_the_map(small_grid):
    """The fault: the whole covariance inflated 256-fold (fading memory at its limit) at step
    300. Settled cameras whose yaw that widens past the threshold must stay in the MAP: out
    of it, they failed the gate on their next pass and three were reset (0.036 m against
    0.021 m); in it, the run ends where the unfaded one does."""
    from track.kf import JointKF

    class Faded(JointKF):
        steps = 0

        def predict(self) -> None:
            super().predict()
            self.steps += 1
            if self.steps == 300:
                self.cov *= 256.0

    sc, truth = small_grid
    (plain, p), (faded, f) = (_engine_run(sc, True, backend=b) for b in (JointKF, Faded))
    ep, ef = errors(p.poses, p.gauge, truth), errors(f.poses, f.gauge, truth)
    assert faded.reinitialised == plain.reinitialised
    assert ef["rms_m"] <= 1.1 * ep["rms_m"] and ef["inside95"] >= 0.85


def test_a_camera_the_map_leaves_wide_is_young_again():
    """The mixed room, seed 2, first 100 steps: the MAP of the 6-step window at the first
    closure leaves a camera's yaw at 217 degrees sd. Kept in the later MAPs as settled (as
    if fading memory had widened it), its (x, y, yaw) Gaussian means nothing: the KF ended
    9.6 m off with 267 rows rejected. Judged again by the MAP's covariance it is young
    again: 0.129 m, 18 rows rejected."""
    from track.synth import generate

    sc, truth = generate("mixed", 2)
    kf = run_kf(sc.first_steps(100))
    assert errors(kf.poses, kf.gauge, truth)["rms_m"] < 0.5
    assert (~kf.accepted).sum() < 40


def test_a_closure_the_gate_lets_through_needs_the_drift_trigger():
    """Seed 3: the loop closes inside the gate, so only the cameras' drift from where their
    rows were linearised shows it."""
    sc, truth = grid(seed=3, rows=3, cols=6)
    gate_only, g = _engine_run(sc, True, relinearise_shift=np.inf)
    both, b = _engine_run(sc, True)
    assert not gate_only.relinearised
    assert any(c == "moved" for _, c in both.relinearised)
    eg, eb = errors(g.poses, g.gauge, truth), errors(b.poses, b.gauge, truth)
    assert eg["rms_m"] > 2 * eb["rms_m"] and eg["inside95"] < 0.5
    assert eb["inside95"] >= 0.85


def test_cli_relinearises_by_default_and_not_when_asked(small_grid, tmp_path):
    import json

    from conftest import run_rig

    from track.scenario import write_scenario

    sc, truth = small_grid
    scen = tmp_path / "scen"
    write_scenario(scen, sc)
    err = {}
    for flag in ((), ("--no-relinearise",)):
        out = tmp_path / f"poses{len(flag)}.json"
        run_rig("slat", scen, "--out", out, "-q", *flag, check=True)
        doc = json.loads(out.read_text())
        poses = {n: (np.array([c["x"], c["y"], c["yaw"]]), np.array(c["cov"]))
                 for n, c in doc["cameras"].items()}
        err[flag] = errors(poses, doc["gauge"], truth)["rms_m"]
        assert (doc["relinearised"] > 0) == (not flag)
    assert err[()] < 0.05 < err[("--no-relinearise",)]


def test_a_diverging_map_leaves_the_filter_running(small_grid, monkeypatch, caplog):
    """The fault: the MAP solve fails at every closure. The filter goes on with its own
    Gaussian (the paper's filter, in effect), logs why, and poses every camera."""
    import track.relinearise as rl
    from drivers.errors import SolverError

    def boom(*a, **k):
        raise SolverError("batch MAP diverged")

    sc, _ = small_grid
    _, p = _engine_run(sc, False)
    monkeypatch.setattr(rl, "solve_window", boom)
    with caplog.at_level("WARNING", logger="track.relinearise"):
        run, r = _engine_run(sc, True)
    assert not run.relinearised
    assert "re-linearisation skipped (batch MAP diverged)" in caplog.text
    assert set(r.poses) == set(p.poses)
    for n, (m, _) in p.poses.items():
        np.testing.assert_allclose(r.poses[n][0], m, atol=1e-9)
