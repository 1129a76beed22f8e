"""Coverage planning benchmark: exactness on the paper's settings, quality and bounds at scale.

Run:  .venv/bin/python bench/coverage.py [--quick] [--only office,hall] [--json FILE]

Sections (numbers go to docs/benchmarks/coverage.md):
1. the paper's Table 2 settings: compact MILP (proven optimal) vs the paper's product-variable
   BIP (same solver, time-limited);
2. office (12 cameras, 17,589 points, 9 x 9 poses), M = 1, 30 s: coverage, bound, gap, and the
   best coverage known (long runs, HiGHS on the MILP, the exact LP relaxation);
3. hall (40 cameras, 128,061 points, 11 x 11 poses), M = 1, 60 s;
4. office with M = 2, 30 s: plain greedy vs the solver, and the bound;
4b. office with M = 2 and a minimum angle between the two rays (``--angle-deg``), 30 s:
   found coverage, bound, gap, and what a plan made without the angle gets under it;
5. furnished rooms (10-50 boxes): what ignoring the obstacles claims vs what it gets;
6. the LP relaxation's integrality gap on an instance small enough to prove optimal.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.files import write_json
from rig.coverage import synthetic as S
from rig.coverage.bound import lagrangian_bound, lp_bound
from rig.coverage.evaluate import evaluate_plan
from rig.coverage.heuristic import Search, greedy, local_search, solve_heuristic
from rig.coverage.instance import CoverageInstance
from rig.coverage.milp import solve_milp
from rig.coverage.solve import solve
from rig.coverage.visibility import build_table


def log(*a) -> None:
    print(*a, flush=True)


def paper_bip(table, time_limit_s: float) -> tuple[str, float, float | None, float]:
    """Hörster & Lienhart eqs. 39-44 with product variables v (only where g = 1: smaller than
    the paper's, which has one v per (point, camera, pose)). Returns status, coverage, bound,
    seconds."""
    T = table
    M = T.min_cameras
    K, J = T.A.shape
    N = T.n_cameras
    G = T.A.tocoo()
    V = G.nnz                             # one v per (class j, row k) with g = 1
    nx, nc = K, J
    # variable order: x (K), c (J), v (V)
    cost = np.concatenate([np.zeros(nx), -T.weights, np.zeros(V)])
    iv = np.arange(V)
    rows, cols, vals, lo, hi = [], [], [], [], []
    r = 0
    # (40) c + x - 2 v >= 0 ; (41) c + x - v <= 1
    for coeff_v, lb, ub in ((-2.0, 0.0, np.inf), (-1.0, -np.inf, 1.0)):
        rr = r + iv
        rows += [rr, rr, rr]
        cols += [nx + G.col, G.row, nx + nc + iv]
        vals += [np.ones(V), np.ones(V), np.full(V, coeff_v)]
        lo.append(np.full(V, lb))
        hi.append(np.full(V, ub))
        r += V
    # (42) sum_v v - M c >= 0 per class
    rows += [r + G.col, r + np.arange(J)]
    cols += [nx + nc + iv, nx + np.arange(J)]
    vals += [np.ones(V), np.full(J, -float(M))]
    lo.append(np.zeros(J))
    hi.append(np.full(J, np.inf))
    r += J
    # (43) one pose per camera
    cam = np.repeat(np.arange(N), np.diff(T.offsets))
    rows.append(r + cam)
    cols.append(np.arange(K))
    vals.append(np.ones(K))
    lo.append(np.ones(N))
    hi.append(np.ones(N))
    r += N
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(r, nx + nc + V))
    t0 = time.monotonic()
    res = milp(cost, integrality=np.ones(nx + nc + V), bounds=Bounds(0, 1),
               constraints=[LinearConstraint(A, np.concatenate(lo), np.concatenate(hi))],
               options={"time_limit": time_limit_s, "mip_rel_gap": 0.0})
    dt = time.monotonic() - t0
    cov = -res.fun / T.total_weight if res.x is not None else float("nan")
    b = getattr(res, "mip_dual_bound", None)
    return ("optimal" if res.status == 0 else "time limit"), cov, \
        (None if b is None else -b / T.total_weight), dt


def section_table2(paper_limit_s: float) -> list[dict]:
    out = []
    for spacing, samples in ((2.0, 5), (2.0, 7), (1.25, 5), (1.0, 3), (0.5, 7)):
        inst = S.table2(spacing, samples)
        t0 = time.monotonic()
        plan = solve(inst, time_limit_s=10.0)
        dt = time.monotonic() - t0
        T = build_table(inst)
        st, pcov, pb, pdt = paper_bip(T, paper_limit_s)
        row = {"spacing": spacing, "samples": samples, "points": plan["total"],
               "initial": plan["initial_coverage"], "coverage": plan["coverage"],
               "optimal": plan["optimal"], "seconds_total": dt,
               "seconds_milp": plan.get("seconds_milp"), "paper_bip_status": st,
               "paper_bip_coverage": pcov, "paper_bip_bound": pb, "paper_bip_seconds": pdt}
        log("table2", json.dumps(row))
        out.append(row)
    return out


def run_plan(inst: CoverageInstance, limit_s: float, seed: int = 0) -> dict:
    t0 = time.monotonic()
    plan = solve(inst, time_limit_s=limit_s, seed=seed)
    plan["wall_s"] = time.monotonic() - t0
    ev = evaluate_plan(inst, plan)
    plan["evaluator_agrees"] = (ev["covered"] == plan["covered"]
                                and ev["coverage"] == plan["coverage"])
    plan.pop("poses")
    return plan


def best_known(T, runs: list[tuple[float, int]], init=None) -> float:
    """Best covered weight over long heuristic runs (seconds, seed)."""
    best = -1.0
    for secs, seed in runs:
        _, v, _ = solve_heuristic(T, secs, seed=seed, init=init)
        best = max(best, v)
    return best


def section_large(name: str, inst: CoverageInstance, limit_s: float, long_runs, milp_s: float,
                  lp_s: float, long_bound_s: float = 0.0) -> dict:
    plan = run_plan(inst, limit_s)
    log(name, "plan", json.dumps(plan))
    T = build_table(inst)
    tw = T.total_weight
    best = max(plan["covered_weight"], best_known(T, long_runs))
    row = {"plan": plan, "best_known": best / tw,
           "of_best_known": plan["covered_weight"] / best,
           "bound_gap": plan["upper_bound"] / plan["coverage"] - 1}
    if milp_s > 0:
        r = solve_milp(T, milp_s)
        row["highs_milp"] = {"seconds": milp_s, "coverage": r.value / tw,
                             "bound": None if r.bound is None else r.bound / tw}
    if lp_s > 0:
        t0 = time.monotonic()
        lp = lp_bound(T, lp_s)
        row["lp"] = {"seconds": time.monotonic() - t0, "bound": None if lp is None else lp / tw}
    if long_bound_s > 0:
        b, _, st = lagrangian_bound(T, long_bound_s, lower=best)
        row["long_lagrangian"] = {"seconds": long_bound_s, "iterations": st["iterations"],
                                  "bound": b / tw}
    log(name, json.dumps({k: v for k, v in row.items() if k != "plan"}))
    return row


def _greedy_baselines(T) -> tuple[float, float]:
    """Covered weight of plain greedy, and of greedy + 60 s of single-camera local search."""
    s = Search(T, greedy(T))
    plain = s.value
    local_search(s, time.monotonic() + 60, pairs=False)
    return plain, s.value


def section_m2(limit_s: float, long_runs) -> dict:
    inst = S.office(M=2)
    T = build_table(inst)
    tw = T.total_weight
    plain, searched = _greedy_baselines(T)
    plan = run_plan(inst, limit_s)
    best = max(plan["covered_weight"], best_known(T, long_runs))
    row = {"plain_greedy": plain / tw, "greedy_plus_local_search": searched / tw, "plan": plan,
           "best_known": best / tw, "bound_gap_of_plan": plan["upper_bound"] / plan["coverage"] - 1,
           "bound_gap_of_plain_greedy": plan["upper_bound"] / (plain / tw) - 1}
    log("m2", json.dumps(row))
    return row


def section_m2_angle(limit_s: float, angle_deg: float, long_runs, bound_s: float,
                     milp_s: float) -> dict:
    """Office, M = 2 with a minimum angle between the two rays (rig/coverage/angles.py)."""
    from rig.coverage.angles import bound_table
    from rig.coverage.evaluate import evaluate

    inst = S.office(M=2)
    inst.min_ray_angle_deg = angle_deg
    t0 = time.monotonic()
    T = build_table(inst)
    t_table = time.monotonic() - t0
    tw = T.total_weight
    plain, searched = _greedy_baselines(T)
    plan = run_plan(inst, limit_s)
    best = max(plan["covered_weight"], best_known(T, long_runs))
    # the plan made without the angle, judged with it: what ignoring the constraint gets
    free = S.office(M=2)
    plan_free = solve(free, time_limit_s=limit_s)
    true_free = evaluate(inst, {n: (p["pan_deg"], p["tilt_deg"])
                                for n, p in plan_free["poses"].items()})["coverage"]
    # the bound: the relaxation (bound_table) vs the plain M = 2 table, same time, same target
    B = bound_table(T)
    b_rel, _, st_rel = lagrangian_bound(B, bound_s, lower=best)
    b_free, _, st_free = lagrangian_bound(build_table(free), bound_s, lower=best)
    row = {"min_ray_angle_deg": angle_deg, "points": T.total_count, "classes": T.A.shape[1],
           "seconds_table": t_table, "nonzeros": T.A.nnz, "nonzeros_relaxed": B.A.nnz,
           "plain_greedy": plain / tw, "greedy_plus_local_search": searched / tw, "plan": plan,
           "best_known": best / tw, "of_best_known": plan["covered_weight"] / best,
           "bound_gap_of_plan": plan["upper_bound"] / plan["coverage"] - 1,
           "free_plan_claims": plan_free["coverage"], "free_plan_with_angle": true_free,
           "long_bound_relaxed": b_rel / tw, "long_bound_ignoring_angle": b_free / tw,
           "bound_seconds": bound_s, "bound_iterations": [st_rel["iterations"],
                                                          st_free["iterations"]]}
    # a check of the search against HiGHS on the exact MILP, on a coarser office it can handle
    small = S.office(M=2, spacing=0.5)
    small.min_ray_angle_deg = angle_deg
    Ts = build_table(small)
    _, v_small, _ = solve_heuristic(Ts, 5.0)
    r = solve_milp(Ts, milp_s)
    row["office_0.5m"] = {"points": Ts.total_count, "search_5s": v_small / Ts.total_weight,
                          "highs_seconds": milp_s, "highs_coverage": r.value / Ts.total_weight,
                          "highs_optimal": r.optimal, "highs_bound":
                          None if r.bound is None else r.bound / Ts.total_weight}
    log("m2_angle", json.dumps(row))
    return row


def section_obstacles(limit_s: float) -> list[dict]:
    out = []
    for n_boxes in (10, 20, 30, 50):
        for seed in (0, 1):
            inst = S.furnished_room(n_boxes, seed=seed)
            blind = CoverageInstance(inst.room_min, inst.room_max, inst.grid_spacing, 1,
                                     inst.cameras)
            aware = solve(inst, time_limit_s=limit_s)
            plan_blind = solve(blind, time_limit_s=limit_s)
            true_blind = evaluate_plan(inst, plan_blind)["coverage"]
            row = {"boxes": n_boxes, "seed": seed, "claimed_ignoring": plan_blind["coverage"],
                   "true_of_ignoring_plan": true_blind, "aware_plan": aware["coverage"],
                   "overstated_points": 100 * (plan_blind["coverage"] - true_blind)}
            log("obstacles", json.dumps(row))
            out.append(row)
    return out


def section_integrality(milp_s: float) -> list[dict]:
    out = []
    for M in (1,):
        inst = S.office(range_m=4.5, spacing=1.0, M=M)
        T = build_table(inst)
        tw = T.total_weight
        _, v, _ = solve_heuristic(T, 5.0)
        r = solve_milp(T, milp_s)
        lp = lp_bound(T, 60)
        b, _, _ = lagrangian_bound(T, 5.0, lower=v)
        row = {"M": M, "points": T.total_count, "heuristic_5s": v / tw, "milp": r.value / tw,
               "milp_optimal": r.optimal, "milp_seconds": r.seconds,
               "lp_bound": lp / tw, "lagrangian_5s": b / tw,
               "lp_gap_over_optimum": lp / r.value - 1 if r.optimal else None}
        log("integrality", json.dumps(row))
        out.append(row)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short reference runs (smoke test)")
    ap.add_argument("--json", default="out/bench_coverage.json")
    ap.add_argument("--no-reference", action="store_true",
                    help="skip the slow reference runs (HiGHS MILP/LP, long bound)")
    ap.add_argument("--angle-deg", type=float, default=20.0,
                    help="office_m2_angle: minimum angle between the two rays (default 20)")
    ap.add_argument("--only", help="comma-separated sections: table2,office,hall,office_m2,"
                                   "office_m2_angle,"
                                   "obstacles,integrality")
    args = ap.parse_args()
    q = args.quick
    res: dict = {"started": time.strftime("%Y-%m-%d %H:%M:%S")}
    only = set(args.only.split(",")) if args.only else None

    def want(name: str) -> bool:
        return only is None or name in only

    if want("table2"):
        res["table2"] = section_table2(5.0 if q else 60.0)
    ref = not (q or args.no_reference)
    if want("office"):
        res["office"] = section_large("office", S.office(), 30.0,
                                      [(10, 1)] if q else [(120, 1)],
                                      120.0 if ref else 0, 300.0 if ref else 0)
    if want("hall"):
        res["hall"] = section_large("hall", S.hall(), 60.0, [(20, 1)] if q else [(180, 1)],
                                    0, 0, 240.0 if ref else 0)
    if want("office_m2"):
        res["office_m2"] = section_m2(30.0, [(10, 1)] if q else [(120, 1)])
    if want("office_m2_angle"):
        res["office_m2_angle"] = section_m2_angle(30.0, args.angle_deg,
                                                  [(10, 1)] if q else [(120, 1), (120, 2)],
                                                  10.0 if q else 60.0, 10.0 if q else 120.0)
    if want("obstacles"):
        res["obstacles"] = section_obstacles(3.0 if q else 10.0)
    if want("integrality"):
        res["integrality"] = section_integrality(30.0 if q else 300.0)
    write_json(args.json, res)
    log("wrote", args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
