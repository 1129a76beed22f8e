"""``solve(instance, time_limit_s) -> plan``: the entry point of ``rig plan``.

Strategy (measured in docs/benchmarks/coverage.md):

1. Build the visibility table (design section 3 with occlusion; points merged into classes).
2. Small instances (the table has few nonzeros): the compact MILP with HiGHS, proven optimal.
3. Otherwise, or when the MILP runs out of time: greedy + local search + perturbation restarts
   for a third of the remaining time, then the upper bound for most of the rest, then the
   search again with whatever time is left. The bound: with M = 1 and up to LP_MAX_NNZ table
   nonzeros the LP relaxation by row generation and then the tighter pair relaxation
   (:mod:`rig.coverage.lp_bound`, HiGHS; it stops when converged, the search then gets the
   rest); beyond, or with M >= 2 (no pair stage; the restricted LPs of M = 2 are slow), the
   Lagrangian dual minimised smoothly (:mod:`rig.coverage.smooth_bound`, L-BFGS-B; it reaches
   the LP value to about 1e-4 and stops; measured in docs/benchmarks/coverage_bound.md).
   Without highspy the smoothed bound is used everywhere.

``optimal`` is true only when proven (HiGHS at zero gap, or a bound the found coverage reaches);
``upper_bound`` is a proven bound on the coverage any poses from the candidate samples can reach.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rig.coverage.angles import bound_table
from rig.coverage.bound import dual_value
from rig.coverage.constraints import VisionGraph
from rig.coverage.evaluate import evaluate
from rig.coverage.heuristic import solve_heuristic
from rig.coverage.instance import CoverageInstance
from rig.coverage.lp_bound import available as lp_available
from rig.coverage.lp_bound import tight_bound
from rig.coverage.milp import solve_milp
from rig.coverage.smooth_bound import smooth_bound
from rig.coverage.visibility import VisibilityTable, build_table

__all__ = ["MILP_MAX_NNZ", "plan_from_choice", "solve"]

MILP_MAX_NNZ = 200_000      # HiGHS proves these in seconds; beyond, the heuristic wins
# The smoothed dual bound: it stops when its last smoothing stage converges (hall: 13-14 s at
# load 4), so it may have most of the time after the first search; the search gets the rest.
SEARCH_SHARE = 0.35         # of the time left after the table
BOUND_SHARE = 0.8           # of the time left after the first search
# With the LP and pair bounds (tables up to LP_MAX_NNZ nonzeros): the bound stops when it has
# converged, so it may have most of the time; the search gets whatever it leaves.
LP_MAX_NNZ = 4_000_000
LP_SEARCH_SHARE = 0.25
LP_BOUND_SHARE = 0.95


def _proven(table: VisibilityTable, value: float, bound: float) -> bool:
    """The bound proves ``value`` optimal (integer weights: the bound rounds down to it)."""
    w = table.weights
    if np.all(w == np.round(w)):
        return np.floor(bound + 1e-7) <= value + 0.5
    return bound <= value * (1 + 1e-12) + 1e-12


def plan_from_choice(instance: CoverageInstance, table: VisibilityTable, choice: np.ndarray,
                     value: float, bound: float | None, optimal: bool,
                     extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The plan document (design section 4) for one local pose index per camera."""
    poses = {name: {"pan_deg": float(table.pan_deg[n][choice[n]]),
                    "tilt_deg": float(table.tilt_deg[n][choice[n]])}
             for n, name in enumerate(table.names)}
    init = evaluate(instance, {name: (c.initial_pan_deg, c.initial_tilt_deg)
                               for name, c in instance.cameras.items()})
    tw = table.total_weight
    ub = None
    if bound is not None:
        ub = 1.0 if tw <= 0 else min(1.0, max(bound, value) / tw)
    plan = {
        "coverage": value / tw if tw > 0 else 0.0,
        "covered": table.covered_count(choice),
        "total": table.total_count,
        "initial_coverage": init["coverage"],
        "poses": poses,
        "optimal": bool(optimal),
        "upper_bound": ub,
        "min_cameras": table.min_cameras,
        "covered_weight": value,
        "total_weight": tw,
    }
    if table.min_ray_angle_deg is not None:
        plan["min_ray_angle_deg"] = table.min_ray_angle_deg
    if extra:
        plan.update(extra)
    return plan


def solve(instance: CoverageInstance, time_limit_s: float = 60.0, seed: int = 0,
          progress: Callable[[int, int], None] | None = None,
          method: str = "auto") -> dict[str, Any]:
    """Best pan/tilt per camera within ``time_limit_s`` (wall clock, table included).

    ``method``: "auto", "milp" (exact only) or "heuristic" (search + bound only).
    The table is always built first; if that alone uses up the time, the plan is the greedy
    start after one local search, with the (weak but valid) bound of each camera's best pose.
    """
    t0 = time.monotonic()
    deadline = t0 + time_limit_s
    table = build_table(instance, progress=progress)
    t_table = time.monotonic() - t0
    extra: dict[str, Any] = {"seconds_table": round(t_table, 3), "classes": int(table.A.shape[1]),
                             "nonzeros": int(table.A.nnz)}
    M = table.min_cameras
    W = table.weights
    if table.A.shape[1] == 0:
        choice = np.zeros(table.n_cameras, dtype=np.int64)
        return plan_from_choice(instance, table, choice, 0.0, 0.0, True,
                                {**extra, "method": "trivial"})
    # the MILP has no model of the vision-graph constraint: constrained instances are searched
    use_milp = method == "milp" or (method == "auto" and table.A.nnz <= MILP_MAX_NNZ)
    if use_milp and instance.min_overlap == 0:
        left = max(0.05, deadline - time.monotonic())
        r = solve_milp(table, left if method == "milp" else 0.6 * left)
        extra.update(method="milp", milp_status=r.status, seconds_milp=round(r.seconds, 3))
        if r.choice is not None and (r.optimal or method == "milp"):
            return plan_from_choice(instance, table, r.choice, r.value, r.bound, r.optimal, extra)
        milp_choice, milp_bound = r.choice, r.bound
    else:
        milp_choice, milp_bound = None, None
    # Search, bound, search.
    left = max(0.0, deadline - time.monotonic())
    mo = instance.min_overlap
    btable = bound_table(table)     # with a ray angle: a relaxation without it (angles.py)
    # mid-size M = 1 tables: the exact LP by row generation and the pair bound (HiGHS); beyond,
    # the restricted LPs grow too slow (the hall), and with M >= 2 there is no pair stage and the
    # smoothed dual reaches the LP value sooner (office M = 2: 1.8 s against 23 s)
    use_lp = btable.A.nnz <= LP_MAX_NNZ and M == 1 and lp_available()
    share = LP_SEARCH_SHARE if use_lp else SEARCH_SHARE
    choice, value, st = solve_heuristic(table, share * left, seed=seed, init=milp_choice,
                                        min_overlap=mo)
    bound_trivial, _ = dual_value(btable, W / M)     # clipped to btable's W / M
    bound = bound_trivial if milp_bound is None else min(bound_trivial, milp_bound)
    left = max(0.0, deadline - time.monotonic())
    if left > 0 and not _proven(table, value, bound):
        if use_lp:
            r = tight_bound(btable, time.monotonic() + LP_BOUND_SHARE * left, choice,
                            stop_at=value)
            bound = min(bound, r.bound)
            st_b = {k: v for k, v in r.stats.items() if k != "pair_groups"}
            extra.update(bound_method="lp+pairs" if "pair_rounds" in r.stats else "lp",
                         lp_converged=r.lp_converged, pair_converged=r.pair_converged,
                         lp_upper_bound=min(1.0, r.lp_bound / table.total_weight), **st_b)
        else:
            b, _, bst = smooth_bound(btable, BOUND_SHARE * left, lower=value)
            bound = min(bound, b)
            # lp_lower: a fractional choice's coverage, so the LP value (of the table the bound
            # uses) lies between the two; far above the coverage found, the gap is the LP's own
            extra.update(bound_method="smoothed", bound_evaluations=bst["evaluations"],
                         bound_stages=bst["stages"], seconds_bound=round(bst["seconds"], 3),
                         lp_lower_bound=bst["lp_lower"] / table.total_weight)
    left = max(0.0, deadline - time.monotonic())
    if left > 0.05 and not _proven(table, value, bound):
        c2, v2, st2 = solve_heuristic(table, left, seed=seed + 1, init=choice, stop_at=bound,
                                      min_overlap=mo)
        if v2 > value and st2.get("components", 1) <= st.get("components", 1):
            choice, value = c2, v2
        st["restarts"] += st2["restarts"]
    extra.update(method="heuristic" if milp_choice is None else "milp+heuristic",
                 restarts=st["restarts"], seconds=round(time.monotonic() - t0, 3))
    proven = _proven(table, value, bound)
    if mo > 0:
        connected = VisionGraph(table, mo).n_components(choice) == 1
        extra.update(min_overlap=mo, vision_graph_connected=connected)
        proven = proven and connected
    return plan_from_choice(instance, table, choice, value, bound, proven, extra)
