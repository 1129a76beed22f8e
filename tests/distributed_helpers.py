"""A linear SLAT-like model with exact answers, for testing the distributed filter.

Object M = (x, y, vx, vy) with the paper's Brownian velocity; camera i has an unknown 2-D offset
c_i and, when the object is within ``radius`` of its true offset, observes z = M_xy - c_i + noise.
Camera 0 is the gauge (a tight prior at its true offset). Everything is linear-Gaussian, so the
centralised BK filter can be computed exactly on the dense joint (:func:`reference_bk`) and the
distributed result must equal it once the messages get through.
"""

from __future__ import annotations

import numpy as np

from track.distributed.gaussian import Canonical
from track.distributed.spanning_tree import OBJECT, Layout, make_layout

F = np.array([[1.0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]])


class LinearModel:
    def __init__(self, gauge: str, gauge_xy: np.ndarray, *, obs_std: float = 0.05,
                 vel_std: float = 0.03) -> None:
        self.gauge, self.gauge_xy = gauge, np.asarray(gauge_xy, float)
        self.R = np.eye(2) * obs_std ** 2
        self.Q = np.diag([0, 0, vel_std ** 2, vel_std ** 2])

    def dim(self, var: str) -> int:
        return 4 if var == OBJECT else 2

    def initial(self, variables):
        g = Canonical.from_moments([OBJECT], [4], np.zeros(4), np.diag([100.0, 100, 1, 1]))
        if self.gauge in variables:
            g = g + Canonical.from_moments([self.gauge], [2], self.gauge_xy, np.eye(2) * 1e-6)
        return g

    def evidence(self, prior, camera, uv, step):
        H = np.zeros((2, 6))
        H[:, :2] = np.eye(2)
        H[:, 4:] = -np.eye(2)
        Ri = np.linalg.inv(self.R)
        eta, lam = np.zeros(6), np.zeros((6, 6))
        for z in np.atleast_2d(uv):
            eta += H.T @ Ri @ z
            lam += H.T @ Ri @ H
        return Canonical((OBJECT, camera), (4, 2), eta, lam)

    def rollup(self, belief):
        mean, cov = belief.moments()
        i = belief.index([OBJECT])
        Fb = np.eye(belief.size)
        Fb[np.ix_(i, i)] = F
        Qb = np.zeros_like(cov)
        Qb[np.ix_(i, i)] = self.Q
        return Canonical.from_moments(belief.names, belief.dims, Fb @ mean, Fb @ cov @ Fb.T + Qb)

    def camera_pose(self, belief, camera):
        if camera not in belief:
            return None
        m, P = belief.block_moments([camera])
        cov = np.zeros((3, 3))
        cov[:2, :2] = P
        return {"x": float(m[0]), "y": float(m[1]), "yaw": 0.0, "cov": cov.tolist()}

    def object_xy(self, belief):
        return belief.block_moments([OBJECT])[0][:2]


def ring_world(n: int = 6, steps: int = 60, seed: int = 0, radius: float = 1.6,
               obs_std: float = 0.05):
    """n cameras on a circle of radius 2.5 m, the object walking round it once.

    Returns (camera names, true offsets (n, 2), observations camera -> step -> (k, 2)).
    """
    rng = np.random.default_rng(seed)
    names = [f"c{i}" for i in range(n)]
    ang = 2 * np.pi * np.arange(n) / n
    cams = 2.5 * np.stack([np.cos(ang), np.sin(ang)], 1) + rng.normal(0, 0.1, (n, 2))
    th = np.linspace(0, 2 * np.pi, steps, endpoint=False) + 0.2
    traj = 2.3 * np.stack([np.cos(th), np.sin(th)], 1)
    obs: dict[str, dict[int, np.ndarray]] = {c: {} for c in names}
    for t in range(steps):
        for i, c in enumerate(names):
            if np.linalg.norm(traj[t] - cams[i]) < radius:
                obs[c][t] = (traj[t] - cams[i] + rng.normal(0, obs_std, 2))[None]
    return names, cams, obs


def chain_layout(names: list[str], size: int = 2, redundancy: int = 1) -> Layout:
    """Cliques of ``size`` consecutive cameras along ``names``, joined in a chain."""
    cl = [names[i:i + size] for i in range(0, max(len(names) - size + 1, 1))]
    return make_layout(names, cl, [(i, i + 1) for i in range(len(cl) - 1)],
                       redundancy=redundancy)


def reference_bk(layout: Layout, model: LinearModel, obs, steps: range):
    """Centralised BK on the dense joint: the exact answer the network must reproduce.

    Each step: joint = sum of clique priors - sum of separator priors (information form), plus
    every observation; then each clique marginal is rolled up. Returns the clique beliefs after
    the last step's observations (before its roll-up).
    """
    priors = [model.initial(layout.clique_vars(k)) for k in range(len(layout.cliques))]
    post = priors
    for t in steps:
        joint = Canonical.empty()
        for p in priors:
            joint = joint + p
        for a, b in layout.edges:
            sep = [v for v in layout.clique_vars(a) if v in layout.clique_vars(b)]
            joint = joint - priors[a].marginal(sep)
        for cam, per in obs.items():
            if t in per:
                joint = joint + model.evidence(None, cam, per[t], t)
        post = [joint.marginal(layout.clique_vars(k)) for k in range(len(priors))]
        priors = [model.rollup(p) for p in post]
    return post


def small_tower(steps: int = 40, keep=("cam00", "cam07", "cam08", "cam09")):
    """The first ``steps`` steps of the paper's tower scenario, seen by four cameras only.

    Returns (scenario, layout): a chain of 2-camera cliques from the gauge (cam08) outwards.
    """
    from track import synth
    from track.scenario import Scenario

    sc, _ = synth.tower(seed=0, laps=1)
    idx = [sc.camera_names.index(k) for k in keep]
    m = (sc.t < steps) & np.isin(sc.cam, idx)
    remap = {o: i for i, o in enumerate(idx)}
    small = Scenario(sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std,
                     {k: sc.cameras[k] for k in keep}, sc.t[m],
                     np.array([remap[c] for c in sc.cam[m]], np.int64), sc.uv[m], dict(sc.extra))
    return small, chain_layout(["cam08", "cam00", "cam09", "cam07"], 2)


def free_ports(n: int) -> list[int]:
    import socket

    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()
