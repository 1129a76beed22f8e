"""Solvers against brute force: MILP optimal, heuristic feasible, bounds never below optimum."""

from __future__ import annotations

import time

import numpy as np
import pytest
from coverage_helpers import brute_force, tiny_instance

from rig.coverage.bound import dual_value, lagrangian_bound, lp_bound
from rig.coverage.evaluate import evaluate, evaluate_plan
from rig.coverage.heuristic import Search, greedy, solve_heuristic
from rig.coverage.milp import solve_milp
from rig.coverage.solve import solve
from rig.coverage.synthetic import office, table2
from rig.coverage.visibility import build_table

CASES = [
    dict(seed=0), dict(seed=1, boxes=3), dict(seed=2, weighted=True),
    dict(seed=3, M=2), dict(seed=4, M=2, boxes=2, weighted=True),
    dict(seed=5, n_cams=4, M=3, n_tilt=2),
]


@pytest.fixture(scope="module", params=range(len(CASES)))
def case(request):
    inst = tiny_instance(**CASES[request.param])
    best, _ = brute_force(inst)
    return inst, best, build_table(inst)


def test_milp_matches_brute_force(case):
    _inst, best, T = case
    r = solve_milp(T, 30)
    assert r.optimal
    assert r.value / T.total_weight == pytest.approx(best, abs=1e-12)
    assert r.bound >= r.value - 1e-9


def test_heuristic_and_bounds(case):
    _inst, best, T = case
    opt = best * T.total_weight
    choice, value, _ = solve_heuristic(T, 0.5, seed=1)
    assert value <= opt + 1e-9
    assert value == pytest.approx(T.value(choice))
    b, lam, _ = lagrangian_bound(T, 0.5, lower=value)
    assert b >= opt - 1e-9
    lp = lp_bound(T, 30)
    assert lp is not None and lp >= opt - 1e-9
    assert b >= lp - 1e-6 * max(1.0, lp)        # the LP is the best Lagrangian bound
    rng = np.random.default_rng(0)
    for _ in range(20):                            # any prices in the box give a bound
        lam = rng.uniform(0, 1, T.weights.size) * T.weights / T.min_cameras
        assert dual_value(T, lam)[0] >= opt - 1e-9


def test_solve_plan_is_checked_by_the_evaluator(case):
    inst, best, _T = case
    for method in ("auto", "heuristic"):
        plan = solve(inst, time_limit_s=2.0, method=method)
        ev = evaluate_plan(inst, plan)
        assert plan["covered"] == ev["covered"] and plan["total"] == ev["total"]
        assert plan["coverage"] == pytest.approx(ev["coverage"], rel=1e-12, abs=1e-15)
        assert plan["upper_bound"] >= best - 1e-12
        assert plan["coverage"] <= best + 1e-12
        if plan["optimal"]:
            assert plan["coverage"] == pytest.approx(best, abs=1e-12)
        init = evaluate(inst, {n: (0.0, 0.0) for n in inst.cameras})
        assert plan["initial_coverage"] == init["coverage"]


def test_unit_weight_claims_are_exactly_the_evaluators():
    inst = table2(1.0, 5)
    plan = solve(inst, time_limit_s=5.0)
    ev = evaluate_plan(inst, plan)
    assert plan["coverage"] == ev["coverage"]            # bit-for-bit, not approximately
    assert plan["optimal"] and plan["upper_bound"] == plan["coverage"]


@pytest.mark.parametrize("spacing,samples", [(2.0, 5), (2.0, 7), (1.25, 5), (1.0, 3)])
def test_paper_table2_settings_proven_optimal(spacing, samples):
    inst = table2(spacing, samples)
    plan = solve(inst, time_limit_s=10.0)
    assert plan["optimal"] and plan["method"] == "milp"
    assert plan["coverage"] > plan["initial_coverage"]


def test_greedy_then_search_improves_and_is_consistent():
    T = build_table(office(spacing=0.5))
    g = greedy(T)
    s = Search(T, g)
    v0 = s.value
    choice, value, _ = solve_heuristic(T, 1.0, seed=0)
    assert value >= v0
    # incremental counts stay equal to a recount
    s = Search(T, choice)
    for n in range(T.n_cameras):
        s.best_response(n)
    assert np.array_equal(s.cnt, T.counts_of(s.choice))


def test_time_limit_is_respected():
    inst = office(spacing=0.5)
    t0 = time.monotonic()
    plan = solve(inst, time_limit_s=1.5, method="heuristic")
    assert time.monotonic() - t0 < 1.5 + 1.5     # plus the initial-pose evaluation
    assert plan["upper_bound"] >= plan["coverage"]


def test_m2_surrogate_greedy_beats_nothing():
    inst = tiny_instance(7, n_cams=4, M=2, n_tilt=2)
    T = build_table(inst)
    _choice, value, _ = solve_heuristic(T, 0.5)
    best, _ = brute_force(inst)
    assert value / T.total_weight == pytest.approx(best, abs=0.05)


def test_empty_visibility():
    inst = tiny_instance(0)
    for c in inst.cameras.values():
        c.range_m = 1e-3
    plan = solve(inst, time_limit_s=1.0)
    assert plan["coverage"] == 0.0 and plan["optimal"] and plan["upper_bound"] == 0.0
