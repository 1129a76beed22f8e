"""Shared fixtures for the coverage tests: tiny random instances and a brute-force optimum."""

from __future__ import annotations

import itertools

import numpy as np

from rig.coverage.evaluate import evaluate
from rig.coverage.instance import CoverageCamera, CoverageInstance
from rig.coverage.synthetic import look_rotation


def tiny_instance(seed: int, n_cams: int = 3, n_pan: int = 3, n_tilt: int = 3, M: int = 1,
                  spacing: float = 1.0, boxes: int = 0, weighted: bool = False,
                  ) -> CoverageInstance:
    """A 4 x 3 x 2 m room with random cameras on the walls; small enough to enumerate."""
    rng = np.random.default_rng(seed)
    lo, hi = np.zeros(3), np.array([4.0, 3.0, 2.0])
    cams = {}
    for i in range(n_cams):
        pos = np.array([rng.uniform(0, 4), rng.choice([0.0, 3.0]), rng.uniform(1.5, 2.0)])
        yaw = 90.0 if pos[1] == 0 else -90.0
        pans = np.sort(rng.choice(np.arange(-40, 41, 10), n_pan, replace=False)).astype(float)
        tilts = np.sort(rng.choice(np.arange(-30, 31, 10), n_tilt, replace=False)).astype(float)
        cams[f"c{i}"] = CoverageCamera(
            position=pos, R0=look_rotation(np.deg2rad(yaw + rng.uniform(-40, 40)),
                                           np.deg2rad(rng.uniform(0, 40))),
            hfov_rad=np.deg2rad(rng.uniform(40, 70)), vfov_rad=np.deg2rad(rng.uniform(30, 50)),
            range_m=rng.uniform(2.5, 4.0), pan_rad=np.deg2rad(pans), tilt_rad=np.deg2rad(tilts),
            pan_deg=pans, tilt_deg=tilts)
    obstacles = []
    for _ in range(boxes):
        a = np.array([rng.uniform(0, 3.5), rng.uniform(0, 2.5), 0.0])
        obstacles.append((a, a + np.array([rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.2),
                                           rng.uniform(0.5, 1.5)])))
    inst = CoverageInstance(lo, hi, spacing, M, cams, obstacles=obstacles)
    if weighted:
        pts = inst.grid()
        inst = CoverageInstance(lo, hi, spacing, M, cams, points=pts,
                                weights=rng.integers(1, 5, pts.shape[0]).astype(float),
                                obstacles=obstacles)
    return inst


def brute_force(inst: CoverageInstance) -> tuple[float, dict]:
    """The best coverage over every combination of candidate poses (with the evaluator)."""
    names = list(inst.cameras)
    choices = [list(itertools.product(inst.cameras[n].pan_deg, inst.cameras[n].tilt_deg))
               for n in names]
    best, best_poses = -1.0, None
    for combo in itertools.product(*choices):
        poses = dict(zip(names, combo))
        cov = evaluate(inst, poses)["coverage"]
        if cov > best:
            best, best_poses = cov, poses
    return best, best_poses
