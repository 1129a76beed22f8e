"""Bad inputs are refused with the field named; search moves are exact; pictures are written."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from coverage_helpers import tiny_instance

from calibrate.extrinsics_file import CameraPose, Extrinsics
from calibrate.intrinsics_file import Intrinsics
from drivers.errors import ConfigError, FormatError
from drivers.files import write_json
from drivers.validate import Where
from rig.config import load_config
from rig.coverage.from_rig import instance_from_config
from rig.coverage.heuristic import Search, greedy, overlap_graph, repair
from rig.coverage.instance import instance_doc, parse_instance, read_instance
from rig.coverage.synthetic import look_rotation, table2
from rig.coverage.visibility import build_table
from rig.viz_coverage import column_coverage, coverage_rerun


def _doc():
    return instance_doc(table2(2.0, 3))


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d.update(format="x"), "format"),
    (lambda d: d.update(points=[[0, 0, 0]], weights=[1, 2]), "weights"),
    (lambda d: d.update(points=[[0, 0, 0]], weights=[-1]), "weights"),
    (lambda d: d.update(weights=[1.0]), "weights"),
    (lambda d: d["cameras"]["cam0"].update(R0=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]),
     "cameras.cam0.R0"),
    (lambda d: d["cameras"]["cam0"].update(hfov_deg=0), "cameras.cam0.hfov_deg"),
    (lambda d: d["cameras"]["cam0"].update(pan_deg=[]), "cameras.cam0.pan_deg"),
    (lambda d: d.update(obstacles=[{"min": [1, 1, 1], "max": [0, 2, 2]}]), "obstacles[0].max"),
    (lambda d: d["room"].update(max=[-1, 4, 2]), "room.max"),
])
def test_instance_errors_name_the_field(mutate, field):
    d = _doc()
    mutate(d)
    with pytest.raises(FormatError) as ei:
        parse_instance(d, Where("room.json"))
    assert ei.value.field == field and "room.json" in str(ei.value)


def test_missing_and_corrupt_instance_files(tmp_path):
    with pytest.raises(FormatError, match="no such"):
        read_instance(tmp_path / "nope.json")
    write_json(tmp_path / "ok.json", _doc())
    text = (tmp_path / "ok.json").read_text()
    (tmp_path / "cut.json").write_text(text[: len(text) // 2])
    with pytest.raises(FormatError, match="invalid JSON"):
        read_instance(tmp_path / "cut.json")


def test_pair_move_values_are_exact():
    for M in (1, 2):
        inst = tiny_instance(11, n_cams=3, n_pan=3, n_tilt=2, M=M)
        T = build_table(inst)
        s = Search(T, greedy(T))
        for a, b in itertools.combinations(range(T.n_cameras), 2):
            best = max(T.value(np.where(np.arange(T.n_cameras) == a, ka,
                                        np.where(np.arange(T.n_cameras) == b, kb, s.choice)))
                       for ka in range(T.n_poses(a)) for kb in range(T.n_poses(b)))
            s.pair_move(a, b)
            assert s.value == pytest.approx(best)
            assert np.array_equal(s.cnt, T.counts_of(s.choice))


def test_repair_reaches_a_single_move_optimum():
    inst = tiny_instance(12, n_cams=4, n_pan=4, n_tilt=3)
    T = build_table(inst)
    nb = overlap_graph(T)
    rng = np.random.default_rng(0)
    s = Search(T, np.array([rng.integers(T.n_poses(n)) for n in range(T.n_cameras)]))
    repair(s, list(range(T.n_cameras)), nb, float("inf"))
    for n in range(T.n_cameras):
        g = s.gains(n)
        assert g.max() <= g[s.choice[n]] + 1e-9


def _cfg(tmp_path, coverage="sampling_px_per_cm2 = 1.0"):
    (tmp_path / "rig.toml").write_text(
        '[room]\nmin = [0, 0, 0]\nmax = [4, 3, 2]\n'
        f'[coverage]\ngrid_spacing = 1.0\n{coverage}\n'
        '[cameras.cam0]\nurl = "sim://x#cam0"\n')
    return load_config(tmp_path / "rig.toml")


def _calib(scale="metric"):
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    intr = {"cam0": Intrinsics("cam0", (320, 240), K, np.zeros(5))}
    R = look_rotation(0.5, 0.3)
    ext = Extrinsics({"cam0": CameraPose(R, -R @ np.array([0.1, 0.1, 1.8]))}, scale)
    return intr, ext


def test_instance_from_config_fov_range_and_errors(tmp_path):
    cfg = _cfg(tmp_path)
    intr, ext = _calib()
    inst = instance_from_config(cfg, intr, ext)
    cam = inst.cameras["cam0"]
    assert cam.hfov_rad == pytest.approx(2 * math.atan(160 / 300))
    assert cam.range_m == pytest.approx(math.sqrt(300 * 300 / 1e4))
    assert np.allclose(cam.position, [0.1, 0.1, 1.8])
    assert cam.pan_deg.tolist() == [0.0]          # no head: one pose
    with pytest.raises(FormatError, match="relative scale"):
        instance_from_config(cfg, intr, _calib("relative")[1])
    with pytest.raises(FormatError, match="no intrinsics"):
        instance_from_config(cfg, {}, ext)
    with pytest.raises(ConfigError, match="sampling_px_per_cm2"):
        instance_from_config(_cfg(tmp_path, coverage=""), intr, ext)


def test_pictures(tmp_path):
    inst = table2(1.0, 3)
    from rig.coverage.solve import solve

    plan = solve(inst, 5.0)
    xs, ys, frac = column_coverage(inst, {n: (p["pan_deg"], p["tilt_deg"])
                                          for n, p in plan["poses"].items()})
    assert frac.shape == (ys.size, xs.size) == (5, 5)
    assert np.nansum(frac * 3) == pytest.approx(plan["covered"])   # 3 z-levels per column
    path = coverage_rerun(inst, plan, tmp_path / "cov.rrd")
    assert path.stat().st_size > 1000


def test_connected_vision_graph_constraint():
    from rig.coverage.evaluate import evaluate_plan, vision_graph_components
    from rig.coverage.solve import solve
    from rig.coverage.synthetic import office

    free = office(seed=3, spacing=0.5)
    plan_free = solve(free, time_limit_s=2.0)
    poses = {n: (p["pan_deg"], p["tilt_deg"]) for n, p in plan_free["poses"].items()}
    need = 150
    assert vision_graph_components(free, poses, need) > 1      # the constraint binds
    inst = office(seed=3, spacing=0.5)
    inst.min_overlap = need
    plan = solve(inst, time_limit_s=4.0)
    assert plan["vision_graph_connected"] and plan["min_overlap"] == need
    poses = {n: (p["pan_deg"], p["tilt_deg"]) for n, p in plan["poses"].items()}
    assert vision_graph_components(inst, poses, need) == 1
    ev = evaluate_plan(inst, plan)
    assert plan["coverage"] == ev["coverage"] and plan["upper_bound"] >= plan["coverage"]
    assert plan["coverage"] <= plan_free["upper_bound"]


def test_rig_config_carries_the_ray_angle_and_the_overlap(tmp_path):
    intr, ext = _calib()
    cfg = _cfg(tmp_path, "sampling_px_per_cm2 = 1.0\nmin_cameras = 2\nmin_ray_angle_deg = 25\n"
                         "min_overlap = 3")
    inst = instance_from_config(cfg, intr, ext)
    assert inst.min_ray_angle_deg == 25.0 and inst.min_cameras == 2 and inst.min_overlap == 3
    assert instance_from_config(_cfg(tmp_path), intr, ext).min_ray_angle_deg is None
    with pytest.raises(ConfigError, match=r"coverage.*min_ray_angle_deg.*min_cameras >= 2"):
        _cfg(tmp_path, "sampling_px_per_cm2 = 1.0\nmin_ray_angle_deg = 25")
    with pytest.raises(ConfigError, match=r"min_ray_angle_deg.*between 0 and 90"):
        _cfg(tmp_path, "sampling_px_per_cm2 = 1.0\nmin_cameras = 2\nmin_ray_angle_deg = 95")
