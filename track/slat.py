"""One entry point for SLAT on a scenario: ``solve(scenario, method=...)``.

Methods: ``kf`` (joint Kalman filter, section 3-4), ``bk`` (Boyen-Koller over camera cliques,
section 6), ``batch`` (offline MAP smoother, Rahimi et al., initialised from the KF). The result
is in the paper's gauge: the first camera to see the object at the origin with yaw 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from track.bk import LAGS, BKFilter
from track.engine import FilterRun, run_filter
from track.junction_tree import JunctionTree, build_junction_tree
from track.kf import JointKF
from track.kf_mixture import MixtureKF
from track.observation import models_from_scenario
from track.scenario import Scenario

__all__ = ["METHODS", "SlatResult", "run_bk", "run_kf", "solve"]

METHODS = ("kf", "bk", "batch")
# BK's junction tree strategy (track.junction_tree.build_junction_tree) for run_bk: the
# co-observation tree. Over 6-8 noise draws (docs/benchmarks/slat.md, "Cliques") it keeps
# 88-90 % of the mixed room's cameras inside their 95 % ellipses where "chain" keeps 73-76 %,
# and is level with it on the corridor, grid, tower and random rooms.
CLIQUES = "tree"


@dataclass
class SlatResult:
    """Poses by camera name: (x, y, yaw) (3,) and cov (3, 3); trajectory (T, 2)."""

    method: str
    poses: dict[str, tuple[np.ndarray, np.ndarray]]
    trajectory: np.ndarray
    gauge: str
    accepted: np.ndarray                    # (N,) rows the estimator used
    step_time_s: np.ndarray | None = None   # filters: wall time per step
    run: FilterRun | None = None
    info: dict[str, Any] = field(default_factory=dict)
    rop: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # ROP blocks

    def region_samples(self, name: str, n: int = 400, seed: int = 0) -> np.ndarray:
        """(n, 2) camera positions drawn from the estimate: from the ROP Gaussian when there
        is one (a ring for a camera seen once, Fig. 4b), else from the (x, y) Gaussian."""
        rng = np.random.default_rng(seed)
        if name in self.rop:
            from track.rop import rop_to_absolute

            m, P = self.rop[name]
            x = rng.multivariate_normal(m, 0.5 * (P + P.T), n, check_valid="ignore")
            return rop_to_absolute(x)[:, :2]
        m, P = self.poses[name]
        return rng.multivariate_normal(m[:2], P[:2, :2] + 1e-12 * np.eye(2), n)

    def pose_json(self) -> dict[str, dict[str, Any]]:
        return {n: {"x": float(m[0]), "y": float(m[1]), "yaw": float(m[2]),
                    "cov": np.asarray(P).tolist()} for n, (m, P) in self.poses.items()}


def _result(method: str, sc: Scenario, run: FilterRun, **info) -> SlatResult:
    names = sc.camera_names
    poses = {names[c]: mp for c, mp in run.poses().items()}
    res = SlatResult(method, poses, run.trajectory[:, :2].copy(), names[run.gauge],
                     run.accepted, run.step_time_s, run, info)
    if hasattr(run.backend, "camera_block") and getattr(run.backend, "block", 5) == 5:
        res.rop = {names[c]: run.backend.camera_block(c) for c in run.poses() if c != run.gauge}
    return res


def run_kf(sc: Scenario, linearisation: str = "hybrid",
           progress: Callable[[int, int], None] | None = None,
           reanchor: bool = True, young_mixture: bool = False,
           relinearise: bool = True) -> SlatResult:
    """The joint KF with the given linearisation (hybrid, rop-ukf, abs-ukf, abs-ekf);
    ``reanchor``: move each ROP anchor to the object after every update (track.rop.reanchor);
    ``young_mixture`` (hybrid only): hold a newly seen camera as a mixture over its yaw until
    the yaw is narrow (track.kf_mixture); ``relinearise`` (ROP linearisations, not with the
    mixture): re-linearise the past at loop closures (track.relinearise); False is the
    paper's filter."""
    models = models_from_scenario(sc)
    if linearisation == "hybrid" and young_mixture:
        kf = MixtureKF(models, sc.pixel_noise_std, sc.velocity_noise_std, reanchor_rop=reanchor)
    else:
        kf = JointKF(models, sc.pixel_noise_std, sc.velocity_noise_std, linearisation,
                     reanchor_rop=reanchor)
    relin = relinearise and not young_mixture and linearisation in ("hybrid", "rop-ukf")
    run = run_filter(sc.t, sc.cam, sc.uv, models, kf, sc.pixel_noise_std, steps=sc.steps,
                     progress=progress,
                     relinearise_velocity_std=sc.velocity_noise_std if relin else None)
    return _result("kf", sc, run, linearisation=linearisation, relinearised=len(run.relinearised))


def junction_tree_for(sc: Scenario, clique_size: int, gauge: int | None = None,
                      strategy: str = "chain") -> JunctionTree:
    """The BK junction tree of a scenario: co-observation topology, the gauge camera (default:
    the first observing camera) as root and stateless; ``strategy`` as in
    :func:`track.junction_tree.build_junction_tree`."""
    g = int(sc.cam[np.argmin(sc.t)]) if gauge is None else gauge
    return build_junction_tree(sc.t, sc.cam, len(sc.cameras), clique_size, root=g, exclude=(g,),
                               strategy=strategy)


def run_bk(sc: Scenario, clique_size: int = 3,
           progress: Callable[[int, int], None] | None = None,
           reanchor: bool = True, lags: int = LAGS, relinearise: bool = True,
           cliques: str = CLIQUES) -> SlatResult:
    """Centralised BK with cliques of ``clique_size`` cameras; per-camera marginals out.

    ``lags``: past object positions kept in every clique (:data:`track.bk.LAGS`; 0 is the
    paper's BK). ``reanchor=False, lags=0`` is what the distributed filter (whose evidence
    factors live on fixed variables) runs. ``relinearise``: as in :func:`run_kf`.
    ``cliques``: the junction tree's strategy (:data:`CLIQUES`, or "chain", the paper's BK's
    and the distributed filter's)."""
    models = models_from_scenario(sc)
    tree = junction_tree_for(sc, clique_size, strategy=cliques)
    bk = BKFilter(models, tree, sc.pixel_noise_std, sc.velocity_noise_std, reanchor_rop=reanchor,
                  lags=lags)
    run = run_filter(sc.t, sc.cam, sc.uv, models, bk, sc.pixel_noise_std, steps=sc.steps,
                     progress=progress,
                     relinearise_velocity_std=sc.velocity_noise_std if relinearise else None)
    return _result("bk", sc, run, clique_size=clique_size, cliques=len(tree.cliques), lags=lags,
                   strategy=cliques,
                   messages=bk.messages, relinearised=len(run.relinearised))


def solve(sc: Scenario, method: str = "kf", clique_size: int = 3,
          progress: Callable[[int, int], None] | None = None, lags: int = LAGS,
          relinearise: bool = True, cliques: str = CLIQUES) -> SlatResult:
    if method == "kf":
        return run_kf(sc, progress=progress, relinearise=relinearise)
    if method == "bk":
        return run_bk(sc, clique_size, progress=progress, lags=lags, relinearise=relinearise,
                      cliques=cliques)
    if method == "batch":
        from track.batch import batch_map

        return batch_map(sc, run_kf(sc, progress=progress, relinearise=relinearise))
    raise ValueError(f"method must be one of {METHODS}")
