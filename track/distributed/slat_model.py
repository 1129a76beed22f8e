"""The SLAT model of the centralised filter, as evidence factors for the distributed nodes.

Same model and the same numerical steps as ``track.engine`` / ``track.kf`` (ROP blocks,
hybrid conditional linearisation, chi-square gate, the first observing camera as the gauge),
re-expressed for a node that holds clique marginals in information form:

* an observation's evidence is the local posterior over (M, C_i) from ``track.kf.local_update``
  divided by the local prior it was linearised at (posterior - prior in information form); the
  angle of the posterior is unwrapped next to the prior's, so the factor is smooth in phi;
* a camera's first observation (eq. 10) is the factor "m_i = M_xy, (u, v) from the inverse
  projection, phi uniform". The centralised filter copies M exactly (a singular covariance);
  information form needs a finite precision, so the copy is given ``copy_std_m`` (0.1 mm by
  default), far below the result's 1 cm budget;
* the gauge camera has no state (its pose is the origin, yaw 0): its first observation places
  the object (the centralised ``set_object``), later ones condition M only.

Differences from the centralised filter (by design, documented in docs/distributed.md): every
observation of a step is linearised at the step's prior (the nodes observe in parallel; the
centralised engine linearises them one after another), and the "re-initialise a camera whose
first two later observations are rejected" heuristic for false first detections is not done.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from drivers.errors import SolverError
from track.distributed.gaussian import Canonical
from track.distributed.spanning_tree import OBJECT
from track.hybrid import inverse_projection_uv, unscented_update
from track.kf import local_update
from track.motion import OBJECT_DIM, F, process_noise
from track.observation import models_from_scenario
from track.rop import PHI, ROP_DIM, to_absolute_gaussian, uniform_phi_var, wrap
from track.scenario import Scenario

__all__ = ["SlatModel", "find_gauge"]

N_PHI_INIT = 360        # as track.engine: phi after a first observation is uniform


def find_gauge(sc: Scenario) -> tuple[int, int]:
    """(camera index, observation row) of the first observation whose ray meets the plane."""
    models = models_from_scenario(sc)
    for r in range(sc.t.size):
        _, ok = models[sc.cam[r]].ground_offset(sc.uv[r][None])
        if ok[0]:
            return int(sc.cam[r]), r
    raise SolverError("no observation meets the object's plane: nothing to localise")


class SlatModel:
    """:class:`~track.distributed.model.FilterModel` for a SLAT scenario (ROP, hybrid)."""

    def __init__(self, sc: Scenario, *, copy_std_m: float = 1e-4, initial_speed_std: float = 0.5,
                 phi_step_rad: float = 0.02, gate_prob: float = 0.999) -> None:
        self.names = sc.camera_names
        self.models = dict(zip(self.names, models_from_scenario(sc)))
        gi, row = find_gauge(sc)
        self.gauge, self.first_step, self.first_row = self.names[gi], int(sc.t[row]), row
        self.R = np.eye(2) * sc.pixel_noise_std ** 2
        self.Q = process_noise(sc.velocity_noise_std)
        self.copy_info = 1.0 / copy_std_m ** 2
        self.initial_speed_std = initial_speed_std
        self.phi_step_rad = phi_step_rad
        self.gate_d2 = float(chi2.ppf(gate_prob, 2))
        self.phi_var = uniform_phi_var(N_PHI_INIT)
        self.skipped = 0        # pixels not used because the linearisation failed

    def observations(self, sc: Scenario) -> dict[str, dict[int, np.ndarray]]:
        """camera -> step -> (n, 2) pixels, from the gauge's first row on (as the engine)."""
        out: dict[str, dict[int, list]] = {n: {} for n in self.names}
        for r in range(self.first_row, sc.t.size):
            out[self.names[sc.cam[r]]].setdefault(int(sc.t[r]), []).append(sc.uv[r])
        return {n: {t: np.asarray(v, float) for t, v in d.items()} for n, d in out.items()}

    # ---- FilterModel ------------------------------------------------------------------------
    def dim(self, var: str) -> int:
        return OBJECT_DIM if var == OBJECT else ROP_DIM

    def has_state(self, camera: str) -> bool:
        """The gauge's pose is fixed: it has no block and its evidence is over M only."""
        return camera != self.gauge

    def initial(self, variables: tuple[str, ...]) -> Canonical:
        cov = np.eye(OBJECT_DIM)
        cov[2:, 2:] *= self.initial_speed_std ** 2
        return Canonical.from_moments([OBJECT], [OBJECT_DIM], np.zeros(OBJECT_DIM), cov)

    def evidence(self, prior: Canonical, camera: str, uv: np.ndarray, step: int) -> Canonical:
        factor = Canonical.empty()
        for k, o in enumerate(np.atleast_2d(uv)):
            local = prior + factor
            try:
                if camera == self.gauge:
                    f = self._gauge_factor(local, o, first=(step == self.first_step and k == 0))
                elif camera not in local:
                    f = self._first_factor(camera, o)
                else:
                    f = self._hybrid_factor(local, camera, o)
            except np.linalg.LinAlgError:
                # an improper linearisation point (a node that lost track) or a degenerate
                # posterior: the pixel is not used, as a gated one is not
                self.skipped += 1
                f = None
            if f is not None:
                factor = factor + f
        return factor

    def rollup(self, belief: Canonical) -> Canonical:
        mean, cov = belief.moments()
        i = belief.index([OBJECT])
        Fb = np.eye(belief.size)
        Fb[np.ix_(i, i)] = F
        cov = Fb @ cov @ Fb.T
        cov[np.ix_(i, i)] += self.Q
        return Canonical.from_moments(belief.names, belief.dims, Fb @ mean, cov)

    def camera_pose(self, belief: Canonical, camera: str) -> dict | None:
        if camera == self.gauge:
            return {"x": 0.0, "y": 0.0, "yaw": 0.0, "cov": np.zeros((3, 3)).tolist()}
        if camera not in belief:
            return None
        try:
            m5, P5 = belief.block_moments([camera])
        except np.linalg.LinAlgError:
            return None
        m, P = to_absolute_gaussian(m5, P5)
        return {"x": float(m[0]), "y": float(m[1]), "yaw": float(wrap(m[2])),
                "cov": P.tolist()}

    def object_xy(self, belief: Canonical) -> np.ndarray | None:
        if OBJECT not in belief:
            return None
        try:
            return belief.block_moments([OBJECT])[0][:2]
        except np.linalg.LinAlgError:
            return None

    # ---- factors ----------------------------------------------------------------------------
    def _pos_moments(self, local: Canonical, blocks: list[str], head: int = 2
                     ) -> tuple[np.ndarray, ...]:
        """Moments of the local vector: the first ``head`` entries of M, then ``blocks``."""
        mean, cov = local.moments()
        s = local.slices()
        idx = np.concatenate([np.arange(s[OBJECT].start, s[OBJECT].start + head)]
                             + [np.arange(s[b].start, s[b].stop) for b in blocks])
        return mean[idx], cov[np.ix_(idx, idx)]

    def _local_factor(self, names, dims, prior_mean, prior_cov, post_mean, post_cov,
                      head: int = 2):
        """(post / prior) over (M[:head], blocks...), embedded in (M, blocks...)."""
        lam_post = np.linalg.inv(0.5 * (post_cov + post_cov.T))
        lam_prior = np.linalg.inv(0.5 * (prior_cov + prior_cov.T))
        n = post_mean.size
        eta = lam_post @ post_mean - lam_prior @ prior_mean
        lam = lam_post - lam_prior
        d = OBJECT_DIM + n - head
        E = np.zeros((d, n))          # local (M[:head], rest) -> (M (4), rest)
        E[:head, :head] = np.eye(head)
        E[OBJECT_DIM:, head:] = np.eye(n - head)
        return Canonical(tuple(names), tuple(dims), E @ eta, E @ lam @ E.T)

    def _gauge_factor(self, local: Canonical, o: np.ndarray, *, first: bool):
        model = self.models[self.gauge]
        m, P = self._pos_moments(local, [])
        if first:
            uvm = inverse_projection_uv(model, o, float(np.sqrt(self.R[0, 0])))
            if uvm is None:
                return None
            # gauge frame: forward u is +x, rightward v is -y (as track.engine)
            flip = np.diag([1.0, -1.0])
            pm, pc = np.array([uvm[0][0], -uvm[0][1]]), flip @ uvm[1] @ flip
        else:
            res = unscented_update(m, P, o, self.R, lambda p: model.project(p, np.zeros(3)))
            if not res.ok or res.d2 > self.gate_d2:
                return None
            pm, pc = res.mean, res.cov
        if first:
            # set_object: the position's prior is replaced, not multiplied (it is flat before
            # the gauge sees the object), and so is its coupling to the velocity.
            return _replace_position(local, pm, pc)
        return self._local_factor([OBJECT], [OBJECT_DIM], m, P, pm, pc)

    def _first_factor(self, camera: str, o: np.ndarray):
        uvm = inverse_projection_uv(self.models[camera], o, float(np.sqrt(self.R[0, 0])))
        if uvm is None:
            return None
        d = OBJECT_DIM + ROP_DIM
        eta, lam = np.zeros(d), np.zeros((d, d))
        # m - M_xy ~ N(0, copy_std^2): rows (M_x, M_y) and (m_x, m_y)
        J = np.zeros((2, d))
        J[:, 0:2] = -np.eye(2)
        J[:, 4:6] = np.eye(2)
        lam += self.copy_info * J.T @ J
        li = np.linalg.inv(uvm[1])
        lam[6:8, 6:8] += li
        eta[6:8] += li @ uvm[0]
        lam[4 + PHI, 4 + PHI] += 1.0 / self.phi_var      # phi ~ N(0, uniform variance)
        return Canonical((OBJECT, camera), (OBJECT_DIM, ROP_DIM), eta, lam)

    def _hybrid_factor(self, local: Canonical, camera: str, o: np.ndarray):
        # track.kf.local_update("hybrid") takes the whole object state (the velocity follows
        # the arc of the camera angle) then the ROP block: (M (4), C_i (5)), phi last
        m, P = self._pos_moments(local, [camera], head=OBJECT_DIM)
        np.linalg.cholesky(P)            # LinAlgError: not a proper linearisation point
        res = local_update("hybrid", self.models[camera], m, P, o, self.R, self.phi_step_rad)
        if not res.ok or res.d2 > self.gate_d2:
            return None
        pm = res.mean.copy()
        phi = OBJECT_DIM + PHI
        pm[phi] = m[phi] + wrap(pm[phi] - m[phi])
        return self._local_factor([OBJECT, camera], [OBJECT_DIM, ROP_DIM], m, P, pm, res.cov,
                                  head=OBJECT_DIM)


def _replace_position(local: Canonical, pos_mean: np.ndarray, pos_cov: np.ndarray) -> Canonical:
    """Factor turning the object prior into N(pos) x (its velocity marginal), independent."""
    mean, cov = local.block_moments([OBJECT])
    new_mean, new_cov = mean.copy(), np.zeros_like(cov)
    new_mean[:2] = pos_mean
    new_cov[:2, :2] = pos_cov
    new_cov[2:, 2:] = cov[2:, 2:]
    new = Canonical.from_moments([OBJECT], [OBJECT_DIM], new_mean, new_cov)
    old = Canonical.from_moments([OBJECT], [OBJECT_DIM], mean, cov)
    return new - old
