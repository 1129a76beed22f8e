"""M-fold coverage with a minimum angle between two viewing rays (``min_ray_angle_deg``).

Against brute force on tiny instances: the evaluator matches the definition written with
arccos, the MILP reaches the brute-force optimum, the search never claims more than the
evaluator gives, every bound is at least the optimum; bad values are refused with the field.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from coverage_helpers import brute_force

from drivers.errors import FormatError
from drivers.validate import Where
from rig.coverage.angles import bound_table, pair_counts
from rig.coverage.bound import dual_value, lagrangian_bound, lp_bound
from rig.coverage.evaluate import evaluate, evaluate_plan
from rig.coverage.heuristic import Search, greedy, solve_heuristic
from rig.coverage.instance import CoverageCamera, CoverageInstance, instance_doc, parse_instance
from rig.coverage.milp import solve_milp
from rig.coverage.solve import solve
from rig.coverage.synthetic import look_rotation, table2
from rig.coverage.visibility import build_table


def facing_instance(seed: int, n_cams: int = 3, M: int = 2, angle: float | None = 30.0,
                    boxes: int = 0, weighted: bool = False) -> CoverageInstance:
    """A 4 x 3 x 2 m room, 1 m grid (60 points), wall cameras roughly facing its centre,
    3 x 3 poses each: overlapping views, so the angle rule decides many points."""
    rng = np.random.default_rng(seed)
    lo, hi = np.zeros(3), np.array([4.0, 3.0, 2.0])
    cams = {}
    for i in range(n_cams):
        t = rng.uniform(0.2, 0.8)
        pos = [np.array([4 * t, 0, 0]), np.array([4, 3 * t, 0]), np.array([4 * t, 3, 0]),
               np.array([0, 3 * t, 0])][int(rng.integers(4))]
        pos[2] = rng.uniform(1.5, 2.0)
        d = np.array([2.0, 1.5]) - pos[:2]
        yaw = np.degrees(np.arctan2(d[1], d[0])) + rng.uniform(-40, 40)
        pans = np.sort(rng.choice(np.arange(-40, 41, 10), 3, replace=False)).astype(float)
        tilts = np.sort(rng.choice(np.arange(-30, 31, 10), 3, replace=False)).astype(float)
        cams[f"c{i}"] = CoverageCamera(
            position=pos, R0=look_rotation(np.deg2rad(yaw), np.deg2rad(rng.uniform(10, 35))),
            hfov_rad=np.deg2rad(rng.uniform(40, 60)), vfov_rad=np.deg2rad(rng.uniform(30, 45)),
            range_m=rng.uniform(3.0, 4.5), pan_rad=np.deg2rad(pans),
            tilt_rad=np.deg2rad(tilts), pan_deg=pans, tilt_deg=tilts)
    obstacles = []
    for _ in range(boxes):
        a = np.array([rng.uniform(0.5, 3.0), rng.uniform(0.5, 2.0), 0.0])
        obstacles.append((a, a + np.array([rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.0),
                                           rng.uniform(0.5, 1.2)])))
    inst = CoverageInstance(lo, hi, 1.0, M, cams, obstacles=obstacles, min_ray_angle_deg=angle)
    if weighted:
        inst.points = inst.grid()
        inst.weights = rng.integers(1, 5, inst.points.shape[0]).astype(float)
    return inst


def covered_by_definition(inst: CoverageInstance, poses: dict) -> np.ndarray:
    """(P,) the rule written the slow way: per point, arccos of each pair of seeing rays."""
    names = list(inst.cameras)
    sees = {}
    for n in names:        # one camera at a time, M = 1, no angle: the plain geometry
        single = CoverageInstance(inst.room_min, inst.room_max, inst.grid_spacing, 1,
                                  {n: inst.cameras[n]}, inst.points, inst.weights,
                                  inst.obstacles)
        sees[n] = evaluate(single, {n: poses[n]})["seen_by"] > 0
    X = inst.grid()
    out = np.zeros(X.shape[0], dtype=bool)
    for p in range(X.shape[0]):
        seers = [n for n in names if sees[n][p]]
        if len(seers) < inst.min_cameras:
            continue
        for a, b in itertools.combinations(seers, 2):
            da = X[p] - inst.cameras[a].position
            db = X[p] - inst.cameras[b].position
            cos = da @ db / (np.linalg.norm(da) * np.linalg.norm(db))
            theta = np.degrees(np.arccos(np.clip(cos, -1, 1)))
            a_deg = inst.min_ray_angle_deg
            if a_deg <= theta <= 180 - a_deg:
                out[p] = True
                break
    return out


CASES = [
    dict(seed=0), dict(seed=1, boxes=2), dict(seed=2, weighted=True),
    dict(seed=3, angle=60.0), dict(seed=4, n_cams=4, M=3), dict(seed=5, angle=20.0),
]


@pytest.fixture(scope="module", params=range(len(CASES)))
def case(request):
    inst = facing_instance(**CASES[request.param])
    best, _ = brute_force(inst)
    return inst, best, build_table(inst)


def test_evaluator_is_the_definition():
    rng = np.random.default_rng(0)
    for seed, M, angle in ((0, 2, 30.0), (1, 2, 15.0), (4, 3, 45.0)):
        inst = facing_instance(seed, n_cams=4, M=M, angle=angle, boxes=1)
        for _ in range(4):
            poses = {n: (float(rng.choice(c.pan_deg)), float(rng.choice(c.tilt_deg)))
                     for n, c in inst.cameras.items()}
            ev = evaluate(inst, poses)
            ref = covered_by_definition(inst, poses)
            assert ev["covered"] == int(ref.sum())
            free = evaluate(facing_instance(seed, n_cams=4, M=M, angle=None, boxes=1), poses)
            assert ev["covered"] <= free["covered"]


def test_the_angle_binds():
    # the constraint changes the optimum on most cases (else the tests below prove little)
    lower = 0
    for kw in CASES[:4]:
        inst = facing_instance(**kw)
        with_angle, _ = brute_force(inst)
        inst.min_ray_angle_deg = None
        without, _ = brute_force(inst)
        assert with_angle <= without
        lower += with_angle < without - 1e-12
    assert lower >= 3


def test_milp_matches_brute_force(case):
    _inst, best, T = case
    r = solve_milp(T, 30)
    assert r.optimal
    assert r.value / T.total_weight == pytest.approx(best, abs=1e-12)


def test_search_and_bounds(case):
    inst, best, T = case
    opt = best * T.total_weight
    choice, value, _ = solve_heuristic(T, 0.3, seed=1)
    assert value <= opt + 1e-9 and value == pytest.approx(T.value(choice))
    poses = {n: (float(T.pan_deg[i][choice[i]]), float(T.tilt_deg[i][choice[i]]))
             for i, n in enumerate(T.names)}
    assert evaluate(inst, poses)["covered_weight"] == pytest.approx(value)
    B = bound_table(T)
    b, _, _ = lagrangian_bound(B, 0.3, lower=value)
    assert b >= opt - 1e-9
    lp = lp_bound(B, 30)
    assert lp is not None and lp >= opt - 1e-9
    # the relaxation is no weaker than ignoring the angle
    assert lp <= lp_bound(build_table(_without_angle(inst)), 30) + 1e-9
    rng = np.random.default_rng(0)
    for _ in range(20):
        lam = rng.uniform(0, 1, B.weights.size) * B.weights / B.min_cameras
        assert dual_value(B, lam)[0] >= opt - 1e-9


def test_plan_is_the_evaluators(case):
    inst, best, _T = case
    for method in ("auto", "heuristic"):
        plan = solve(inst, time_limit_s=1.5, method=method)
        ev = evaluate_plan(inst, plan)
        assert plan["covered"] == ev["covered"] and plan["total"] == ev["total"]
        assert plan["coverage"] == pytest.approx(ev["coverage"], rel=1e-12, abs=1e-15)
        assert plan["coverage"] <= best + 1e-12 <= plan["upper_bound"] + 2e-12
        if plan["optimal"]:
            assert plan["coverage"] == pytest.approx(best, abs=1e-12)


def test_search_moves_stay_exact():
    inst = facing_instance(5, n_cams=4, M=2, angle=20.0, boxes=1)
    T = build_table(inst)
    N = T.n_cameras
    rng = np.random.default_rng(3)
    s = Search(T, greedy(T))
    for _ in range(30):                       # incremental state equals a recount
        s.set(int(rng.integers(N)), int(rng.integers(9)))
        assert np.array_equal(s.cnt, T.counts_of(s.choice))
        assert np.array_equal(s.S, T.sees(s.choice))
        assert np.array_equal(s.pc, pair_counts(T, s.S))
        assert np.array_equal(s.G, s.partners.partner_counts(s.S))
        assert s.value == pytest.approx(T.value(s.choice))
    for n in range(N):                        # gains rank poses exactly
        g = s.gains(n)
        vals = [T.value(np.where(np.arange(N) == n, k, s.choice)) for k in range(T.n_poses(n))]
        assert np.allclose(g - g[s.choice[n]], np.array(vals) - vals[s.choice[n]])
    for a, b in itertools.combinations(range(N), 2):
        best = max(T.value(np.where(np.arange(N) == a, ka, np.where(np.arange(N) == b, kb,
                                                                      s.choice)))
                   for ka in range(T.n_poses(a)) for kb in range(T.n_poses(b)))
        s.pair_move(a, b)
        assert s.value == pytest.approx(best)


def test_unit_weight_claims_are_bit_exact():
    inst = table2(1.0, 5, M=2)
    inst.min_ray_angle_deg = 25.0
    plan = solve(inst, time_limit_s=5.0)
    ev = evaluate_plan(inst, plan)
    assert plan["coverage"] == ev["coverage"] and plan["covered"] == ev["covered"]
    assert plan["optimal"] and plan["min_ray_angle_deg"] == 25.0
    inst.min_ray_angle_deg = None
    assert plan["coverage"] < solve(inst, time_limit_s=5.0)["coverage"]


def _without_angle(inst: CoverageInstance) -> CoverageInstance:
    return CoverageInstance(inst.room_min, inst.room_max, inst.grid_spacing, inst.min_cameras,
                            inst.cameras, inst.points, inst.weights, inst.obstacles)


@pytest.mark.parametrize("value,M,match", [
    (-5.0, 2, "between 0 and 90"), (0.0, 2, "between 0 and 90"), (90.0, 2, "between 0 and 90"),
    (120, 2, "between 0 and 90"), ("30", 2, "a number"), (30.0, 1, "min_cameras >= 2"),
])
def test_bad_angle_is_refused_with_the_field(value, M, match):
    d = instance_doc(table2(2.0, 3, M=M))
    d["min_ray_angle_deg"] = value
    with pytest.raises(FormatError, match=match) as ei:
        parse_instance(d, Where("room.json"))
    assert ei.value.field == "min_ray_angle_deg" and "room.json" in str(ei.value)


def test_angle_round_trips_through_the_file():
    inst = table2(2.0, 3, M=2)
    inst.min_ray_angle_deg = 22.5
    back = parse_instance(instance_doc(inst), Where("room.json"))
    assert back.min_ray_angle_deg == 22.5
    inst.min_ray_angle_deg = None
    assert "min_ray_angle_deg" not in instance_doc(inst)
    assert parse_instance(instance_doc(inst), Where("x")).min_ray_angle_deg is None


def test_rig_plan_cli_with_the_angle(tmp_path):
    from conftest import assert_one_line_error, run_rig

    from drivers.files import read_json, write_json
    from rig.coverage.instance import read_instance

    inst = facing_instance(1, n_cams=3, M=2, angle=25.0, boxes=1)
    write_json(tmp_path / "room.json", instance_doc(inst))
    proc = run_rig("plan", tmp_path / "room.json", "--out", tmp_path / "plan.json",
                   "--time-limit", "3", check=True)
    assert "coverage" in proc.stdout
    plan = read_json(tmp_path / "plan.json")
    ev = evaluate_plan(read_instance(tmp_path / "room.json"), plan)
    assert plan["coverage"] == ev["coverage"] and plan["min_ray_angle_deg"] == 25.0
    best, _ = brute_force(inst)
    assert plan["optimal"] and plan["coverage"] == pytest.approx(best, abs=1e-12)
    doc = instance_doc(inst)
    doc["min_ray_angle_deg"] = 95
    write_json(tmp_path / "bad.json", doc)
    proc = run_rig("plan", tmp_path / "bad.json", "--out", tmp_path / "p2.json")
    assert_one_line_error(proc, 2, "bad.json", "min_ray_angle_deg")
    assert not (tmp_path / "p2.json").exists()


def test_angle_and_connected_vision_graph_together():
    from rig.coverage.evaluate import vision_graph_components
    from rig.coverage.synthetic import office

    inst = office(seed=3, spacing=0.5, M=2)
    inst.min_ray_angle_deg = 20.0
    inst.min_overlap = 100
    plan = solve(inst, time_limit_s=2.0)
    poses = {n: (p["pan_deg"], p["tilt_deg"]) for n, p in plan["poses"].items()}
    assert plan["vision_graph_connected"] and vision_graph_components(inst, poses, 100) == 1
    assert plan["coverage"] == evaluate_plan(inst, plan)["coverage"] > 0.3
    assert plan["upper_bound"] >= plan["coverage"]


def test_picture_counts_the_angle():
    from rig.viz_coverage import column_coverage

    inst = facing_instance(3, angle=60.0)
    plan = solve(inst, time_limit_s=2.0)
    poses = {n: (p["pan_deg"], p["tilt_deg"]) for n, p in plan["poses"].items()}
    _xs, _ys, frac = column_coverage(inst, poses)
    assert np.nansum(frac * 3) == pytest.approx(plan["covered"])     # 3 z-levels per column
    inst.min_ray_angle_deg = None
    assert np.nansum(column_coverage(inst, poses)[2] * 3) > plan["covered"]
