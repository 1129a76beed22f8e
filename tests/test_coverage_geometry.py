"""Visibility geometry (design section 3), occlusion, fov/range from intrinsics, sampling."""

from __future__ import annotations

import numpy as np
import pytest
from coverage_helpers import tiny_instance

from rig.coverage.evaluate import evaluate
from rig.coverage.instance import CoverageCamera, CoverageInstance
from rig.coverage.occlusion import inside_any, line_of_sight
from rig.coverage.synthetic import look_rotation
from rig.coverage.visibility import (
    TICK_DEG,
    build_table,
    fov_from_intrinsics,
    in_view,
    pose_rotation,
    range_from_resolution,
    rot_x,
    rot_y,
    sample_angles,
)


def test_paper_rotations_are_eqs_23_24():
    a, b = 0.3, -0.7
    assert np.allclose(rot_x(a), [[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    assert np.allclose(rot_y(b), [[np.cos(b), 0, -np.sin(b)], [0, 1, 0], [np.sin(b), 0, np.cos(b)]])
    R0 = look_rotation(0.4, 0.2)
    assert np.allclose(pose_rotation(R0, b, a), rot_y(b) @ rot_x(a) @ R0)


def test_pyramid_against_pixel_projection():
    """A point is in view iff it projects inside the symmetric image of a pinhole camera
    with the same fov, in front and within range (sampled, with fixed seed)."""
    rng = np.random.default_rng(3)
    R0 = look_rotation(0.3, 0.25)
    R = pose_rotation(R0, np.deg2rad(12.0), np.deg2rad(-7.0))
    th, tv, rng_m = np.tan(np.deg2rad(30)), np.tan(np.deg2rad(20)), 3.0
    D = rng.uniform(-4, 4, (20000, 3))
    got = in_view(D, R, th, tv, rng_m)
    Xc = D @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
    want = (Xc[:, 2] > 0) & (Xc[:, 2] <= rng_m) & (np.abs(u) <= th) & (np.abs(v) <= tv)
    assert got.sum() > 200
    assert np.array_equal(got, want)


def test_pan_turns_right_tilt_looks_up():
    """Paper convention: +pan turns the optical axis towards image +x, +tilt towards image -y."""
    R0 = np.eye(3)
    axis = pose_rotation(R0, np.deg2rad(20), 0.0)[2]
    assert axis[0] > 0.3 and abs(axis[1]) < 1e-12
    axis = pose_rotation(R0, 0.0, np.deg2rad(20))[2]
    assert axis[1] < -0.3 and abs(axis[0]) < 1e-12


def test_fov_and_range_from_intrinsics():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    h, v = fov_from_intrinsics(K, (640, 480))
    assert h == pytest.approx(2 * np.arctan(320 / 500))
    assert v == pytest.approx(2 * np.arctan(240 / 500))
    # off-centre principal point: the smaller side wins (conservative symmetric pyramid)
    K2 = K.copy()
    K2[0, 2] = 300.0
    assert fov_from_intrinsics(K2, (640, 480))[0] == pytest.approx(2 * np.arctan(300.5 / 500))
    # one pixel covers 1/f_s cm^2 at the range: (z / fx)(z / fy) m^2 = 1e-4 / f_s m^2
    z = range_from_resolution(K, 4.0)
    assert (z / 500.0) ** 2 * 1e4 == pytest.approx(1 / 4.0)
    with pytest.raises(ValueError):
        range_from_resolution(K, 0.0)


def test_sample_angles_within_limits_and_ticks():
    a = sample_angles(-45.0, 30.0, 9)
    assert a.size == 9 and a.min() >= -45.0 and a.max() <= 30.0
    assert np.allclose(a / TICK_DEG, np.round(a / TICK_DEG))
    # finer than one tick: samples collapse onto the ticks inside the limits
    b = sample_angles(0.0, 0.2, 50)
    assert b.size == 3 and np.allclose(b, [0.0, TICK_DEG, 2 * TICK_DEG])
    assert sample_angles(-10, 10, 1).tolist() == [0.0]


def test_slab_occlusion():
    box = [(np.array([1.0, -1.0, -1.0]), np.array([2.0, 1.0, 1.0]))]
    c = np.zeros(3)
    pts = np.array([[3.0, 0, 0],      # behind the box: blocked
                    [0.5, 0, 0],      # in front of it: clear
                    [3.0, 3.0, 0],    # touches the edge x = 1, y = 1 (touching is not blocking)
                    [3.0, 6.0, 0],    # passes beside: clear
                    [1.5, 0, 0],      # inside the box: blocked (enters the interior)
                    [2.0, 0, 0]])     # on the far face: segment crosses the interior
    assert line_of_sight(c, pts, box).tolist() == [False, True, True, True, False, False]
    assert inside_any(pts, box).tolist() == [False, False, False, False, True, False]
    # a segment parallel to a slab never enters when outside it, nor when lying in a face
    assert line_of_sight(np.array([0, 2.0, 0]), np.array([[3.0, 2.0, 0]]), box).tolist() == [True]
    assert line_of_sight(np.array([0, 1.0, 0]), np.array([[3.0, 1.0, 0]]), box).tolist() == [True]
    assert line_of_sight(np.array([0, 0.5, 0]), np.array([[3.0, 0.5, 0]]), box).tolist() == [False]


def test_occlusion_agrees_with_dense_sampling():
    rng = np.random.default_rng(5)
    boxes = [(a, a + rng.uniform(0.2, 1.0, 3)) for a in rng.uniform(0, 3, (6, 3))]
    c = np.array([-0.5, -0.5, 1.0])
    pts = rng.uniform(0, 4, (400, 3))
    pts = pts[~inside_any(pts, boxes)]
    got = line_of_sight(c, pts, boxes)
    t = np.linspace(1e-4, 1 - 1e-4, 3000)
    want = []
    for p in pts:
        seg = c + t[:, None] * (p - c)
        want.append(not inside_any(seg, boxes).any())
    # dense sampling can miss a sliver crossing; allow none to disagree the other way
    want = np.array(want)
    assert np.all(got <= want)
    assert (got != want).sum() <= 2


@pytest.mark.parametrize("seed", range(4))
def test_table_matches_evaluator_for_every_pose(seed):
    inst = tiny_instance(seed, boxes=3, weighted=seed % 2 == 1)
    T = build_table(inst)
    for n, _name in enumerate(T.names):
        for k in range(T.n_poses(n)):
            choice = np.zeros(T.n_cameras, dtype=int)
            choice[n] = k
            poses = {m: (T.pan_deg[i][choice[i]], T.tilt_deg[i][choice[i]])
                     for i, m in enumerate(T.names)}
            ev = evaluate(inst, poses)
            assert T.covered_count(choice) == ev["covered"]
            assert T.value(choice) == pytest.approx(ev["covered_weight"], rel=1e-12)
    assert T.total_count == evaluate(inst, {m: (0, 0) for m in T.names})["total"]


def test_boundary_ties_agree_with_evaluator():
    """Grid points exactly on pyramid faces (the paper's integer room, +-45 deg)."""
    from rig.coverage.synthetic import table2

    inst = table2(1.0, 7)
    T = build_table(inst)
    rng = np.random.default_rng(0)
    for _ in range(30):
        choice = np.array([rng.integers(T.n_poses(n)) for n in range(T.n_cameras)])
        poses = {m: (T.pan_deg[i][choice[i]], T.tilt_deg[i][choice[i]])
                 for i, m in enumerate(T.names)}
        assert T.covered_count(choice) == evaluate(inst, poses)["covered"]


def test_points_inside_obstacles_leave_the_total():
    cam = CoverageCamera(np.array([0.0, 0.0, 1.0]), look_rotation(0.0, 0.0), np.deg2rad(60),
                         np.deg2rad(45), 5.0, np.zeros(1), np.zeros(1))
    inst = CoverageInstance(np.zeros(3), np.array([4.0, 2.0, 2.0]), 1.0, 1, {"c": cam},
                            obstacles=[(np.array([1.5, -0.5, -0.5]), np.array([2.5, 0.5, 2.5]))])
    ev = evaluate(inst, {"c": (0.0, 0.0)})
    assert ev["total"] == 5 * 3 * 3 - 3       # (2, 0, z) for z = 0, 1, 2 are inside
    T = build_table(inst)
    assert T.total_count == ev["total"]
    assert T.covered_count(np.zeros(1, dtype=int)) == ev["covered"]
