"""The upper bounds (LP by row generation, pair relaxation, smoothed dual) against brute force
and the full LP."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from coverage_helpers import brute_force, tiny_instance

import rig.coverage.lp_bound as LB
import rig.coverage.pairs as PB
import rig.coverage.smooth_bound as SB
from rig.coverage.bound import dual_value, lp_bound
from rig.coverage.milp import solve_milp
from rig.coverage.solve import solve
from rig.coverage.visibility import build_table

CASES = [
    dict(seed=0), dict(seed=1, boxes=3), dict(seed=2, weighted=True),
    dict(seed=6, n_cams=4, n_pan=3, n_tilt=2), dict(seed=8, n_cams=4, n_pan=3, n_tilt=2),
    dict(seed=3, M=2), dict(seed=4, M=2, boxes=2, weighted=True),
    dict(seed=5, n_cams=4, M=3, n_tilt=2),
]


@pytest.fixture(scope="module", params=range(len(CASES)))
def case(request):
    inst = tiny_instance(**CASES[request.param])
    best, _ = brute_force(inst)
    T = build_table(inst)
    return inst, best * T.total_weight, T


def far() -> float:
    return time.monotonic() + 60.0


def test_row_generation_reaches_the_full_lp(case):
    _inst, opt, T = case
    b, _lp, converged, _ = LB.lp_relaxation(T, far())
    assert converged
    full = lp_bound(T, 30)
    assert b == pytest.approx(full, rel=1e-7, abs=1e-7)
    assert b >= opt - 1e-9
    # the same from a good choice's start state (its uncovered classes LINEAR)
    choice = solve_milp(T, 30).choice
    b2, _, converged2, _ = LB.lp_relaxation(T, far(), choice)
    assert converged2 and b2 == pytest.approx(full, rel=1e-7, abs=1e-7)


def test_tight_bound_never_below_the_optimum(case):
    _inst, opt, T = case
    r = LB.tight_bound(T, far(), solve_milp(T, 30).choice)
    assert r.bound >= opt - 1e-9
    assert r.bound <= r.lp_bound + 1e-9
    if T.min_cameras == 1:
        assert "pair_rounds" in r.stats and r.pair_converged


def test_pair_value_is_a_bound_for_any_prices_and_pairing():
    rng = np.random.default_rng(0)
    for seed in (0, 6, 8):
        inst = tiny_instance(seed, n_cams=4, n_pan=3, n_tilt=2)
        opt = brute_force(inst)[0]
        T = build_table(inst)
        for groups in ([(0, 1), (2, 3)], [(0, 2), (1,), (3,)], [(3, 1), (0, 2)]):
            for _ in range(15):
                lam = rng.uniform(0, 1, T.weights.size) * T.weights
                pv, _ = PB.pair_value(T, groups, lam)
                assert pv >= opt * T.total_weight - 1e-9
                # at the same prices a pair never counts more than its two cameras alone
                assert pv <= dual_value(T, lam)[0] * (1 + 1e-9)


def table_optimum(T) -> float:
    """Best covered weight over every choice (enumerated on the table)."""
    return max(T.value(np.array(c)) for c in
               itertools.product(*[range(T.n_poses(n)) for n in range(T.n_cameras)]))


@pytest.mark.parametrize("seed,spacing", [(0, 1.0), (10, 1.0), (1, 0.5), (4, 0.5), (10, 0.5)])
def test_pairs_tighten_the_lp_and_stay_above_the_optimum(seed, spacing):
    inst = tiny_instance(seed, n_cams=4, n_pan=3, n_tilt=3, spacing=spacing)
    T = build_table(inst)
    opt = table_optimum(T)
    r = LB.tight_bound(T, far())
    assert r.lp_converged and r.pair_converged
    assert r.lp_bound > opt + 0.4              # these instances have an integrality gap
    assert opt - 1e-9 <= r.bound < r.lp_bound - 0.1


def test_a_bound_cut_short_is_still_valid(case, monkeypatch):
    _inst, opt, T = case
    monkeypatch.setattr(LB, "ROWS_PER_ROUND", 1)          # many rounds: stopped early
    monkeypatch.setattr(PB, "COLS_PER_PAIR", 1)
    for secs in (0.0, 0.05, 0.2):
        r = LB.tight_bound(T, time.monotonic() + secs)
        assert r.bound >= opt - 1e-9


@pytest.mark.parametrize("kw", [CASES[0], CASES[3], CASES[6]])
def test_solve_reports_the_lp_path_and_falls_back_without_highs(kw, monkeypatch):
    inst = tiny_instance(**kw)
    T = build_table(inst)
    opt = brute_force(inst)[0] * T.total_weight
    plan = solve(inst, time_limit_s=1.0, method="heuristic")
    assert plan["upper_bound"] >= opt / T.total_weight - 1e-12
    # None: the search proved it; M >= 2 takes the smoothed dual (no pair stage there)
    expect = ("lp", "lp+pairs") if T.min_cameras == 1 else ("smoothed",)
    assert plan.get("bound_method") in (*expect, None)
    import rig.coverage.solve as S

    monkeypatch.setattr(S, "lp_available", lambda: False)
    plan = solve(inst, time_limit_s=1.0, method="heuristic")
    assert plan["upper_bound"] >= opt / T.total_weight - 1e-12
    assert plan.get("bound_method") in ("smoothed", None)


# --- the smoothed dual (rig/coverage/smooth_bound.py) ---

FINE = (3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6)


def test_smoothed_bound_is_above_the_optimum_and_reaches_the_lp(case):
    _inst, opt, T = case
    b, lam, st = SB.smooth_bound(T, 30.0, eps_stages=FINE, stall=1e-3)
    assert b >= opt - 1e-9
    assert np.all((lam >= 0) & (lam <= T.weights / T.min_cameras + 1e-15))
    assert b == pytest.approx(dual_value(T, lam)[0], rel=1e-12)
    # min L is the LP optimum: the smoothed descent gets within 1e-4 of the total weight
    full = lp_bound(T, 30)
    assert full - 1e-7 <= b <= full + 1e-4 * T.total_weight
    # the fractional choice from the prices is LP-feasible: below the LP, and close to it
    assert full - 0.05 * T.total_weight <= st["lp_lower"] <= full + 1e-7


def test_smoothed_value_is_above_the_exact_dual(case):
    _inst, opt, T = case
    S = SB.SmoothDual(T)
    rng = np.random.default_rng(1)
    for tau in (10.0, 1.0, 0.01):
        for _ in range(5):
            lam = rng.uniform(S.lo, S.hi)
            f, _ = S.value_grad(lam, tau)
            exact = dual_value(T, lam)[0]
            assert exact >= opt - 1e-9
            assert exact - 1e-9 <= f <= exact + tau * S.log_k + 1e-9
            assert S.best_val <= exact + 1e-9


@pytest.mark.parametrize("tau", [5.0, 0.5])
def test_smoothed_gradient_matches_finite_differences(case, tau):
    _inst, _opt, T = case
    S = SB.SmoothDual(T)
    rng = np.random.default_rng(2)
    lam = rng.uniform(0.2, 0.8, T.weights.size) * T.weights / T.min_cameras
    _, g = S.value_grad(lam, tau)
    h = 1e-6
    for j in rng.choice(T.weights.size, size=min(12, T.weights.size), replace=False):
        e = np.zeros_like(lam)
        e[j] = h
        fd = (S.value_grad(lam + e, tau)[0] - S.value_grad(lam - e, tau)[0]) / (2 * h)
        assert g[j] == pytest.approx(fd, rel=1e-5, abs=1e-6)
    # and along a random direction
    d = rng.normal(size=lam.size)
    fd = (S.value_grad(lam + h * d, tau)[0] - S.value_grad(lam - h * d, tau)[0]) / (2 * h)
    assert g @ d == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_smoothed_bound_cut_short_is_still_valid(case):
    _inst, opt, T = case
    for secs, stages, window in ((0.0, SB.EPS_STAGES, 20), (0.01, (3e-2,), 1),
                                 (0.05, (1.0, 1e-6), 2), (5.0, (0.1,), 3)):
        b, lam, st = SB.smooth_bound(T, secs, eps_stages=stages, window=window)
        assert b >= opt - 1e-9
        assert st["lp_lower"] <= b + 1e-9
        assert b == pytest.approx(dual_value(T, lam)[0], rel=1e-12)


def test_smoothed_bound_stops_at_the_known_value(case):
    _inst, opt, T = case
    # a known value above every bound: the first evaluation already reaches it
    b, _, st = SB.smooth_bound(T, 30.0, lower=2.0 * T.total_weight)
    assert st["evaluations"] == 1 and b >= opt - 1e-9


def test_restricted_smoothed_dual_agrees_with_the_full_one(case):
    _inst, _opt, T = case
    S = SB.SmoothDual(T)
    rng = np.random.default_rng(3)
    lam = rng.uniform(S.lo, S.hi)
    f, g = S.value_grad(lam, 0.7)
    free = rng.random(lam.size) < 0.4
    x = S.restrict(lam, free)
    assert np.array_equal(S.full(x), lam)
    fr, gr = S.value_grad(x, 0.7)
    assert fr == pytest.approx(f, rel=1e-12, abs=1e-12)
    assert np.allclose(gr, g[free], rtol=1e-12, atol=1e-12)


def test_active_set_stages_reach_the_same_bound(case):
    _inst, opt, T = case
    b_full, _, _ = SB.smooth_bound(T, 30.0, eps_stages=FINE, stall=1e-3, reduce_from=99)
    b_red, _, st = SB.smooth_bound(T, 30.0, eps_stages=FINE, stall=1e-3, reduce_from=1)
    assert b_red >= opt - 1e-9
    assert b_red == pytest.approx(b_full, abs=1e-4 * T.total_weight)
    assert max(st["stage_variables"][1:]) <= T.weights.size
