"""The joint KF with a newly seen camera held as a mixture over its yaw (a Gaussian sum).

A camera's first observation leaves its yaw uniform (paper eq. 10). The hybrid conditional
linearisation (track.hybrid) integrates over phi inside each update but collapses back to one
Gaussian afterwards; while phi is still broad, the object's travel since the anchor and its
velocity both turn with phi, arcs that a single Gaussian keeps only as tangents, and over a
camera's first observations the gap is read as evidence. Alone in its view (a ceiling grid
with little overlap) the camera then ends with a yaw too sure of itself, and the loop-closing
observations that should correct the chain are distributed wrongly over it.

Here the young camera's phi is instead gridded: the whole joint state is a mixture of
``n_phi`` Gaussians, each with that phi fixed at phi_j, so given phi_j every relation is the
ordinary KF one (linear for an overhead camera) and the component updates are exact; each
component's weight is multiplied by its evidence N(o; y_j, S_j) (eq. 9, kept across steps
instead of being collapsed after each). Components with negligible weight are dropped. Once
the posterior over phi is narrow (circular std below ``collapse_std_rad``), every component
is re-anchored exactly (phi is fixed in it, so the map is linear) and the mixture is moment-
matched into one Gaussian, from which the filter goes on as :class:`track.kf.JointKF`.

One young camera at a time (the state never holds a product of grids): a camera first seen
while a mixture runs takes over the grid (it is the one watching the object now) and the
running one is collapsed; an observation by any other camera whose yaw is still broad is
conditioned by the hybrid update inside each component. The batched operations below are the
JointKF ones over a leading axis J.
"""

from __future__ import annotations

import numpy as np

from track.hybrid import hybrid_update
from track.kf import OBJ_POS, OBJ_STATE, JointKF, conditional_update
from track.motion import OBJECT_DIM, F
from track.observation import CameraModel
from track.rop import PHI, reanchor, rop_to_absolute, to_absolute_gaussian, wrap

__all__ = ["MixtureKF"]

# Another camera's yaw narrower than this: one unscented update per component is accurate;
# wider, each component gets the hybrid conditional update (track.hybrid).
UKF_PHI_STD_RAD = 0.05


def _ukf_batch(mean: np.ndarray, cov: np.ndarray, obs: np.ndarray, R: np.ndarray, h,
               kappa: float = 1.0):
    """Unscented conditioning of J Gaussians (J, k), (J, k, k) on one pixel.

    Returns ok (J,), posterior mean (J, k), cov (J, k, k), d2 (J,), log det S (J,)."""
    k = mean.shape[1]
    lam, V = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))
    L = V * np.sqrt(np.clip(lam, 0.0, None))[:, None, :] * np.sqrt(k + kappa)
    Lt = np.swapaxes(L, 1, 2)                                    # (J, k, k): rows = columns of L
    pts = np.concatenate([mean[:, None], mean[:, None] + Lt, mean[:, None] - Lt], axis=1)
    w = np.full(2 * k + 1, 0.5 / (k + kappa))
    w[0] = kappa / (k + kappa)
    Y, valid = h(pts)                                            # (J, m, 2), (J, m)
    ok = valid.all(axis=1) & np.isfinite(Y).all(axis=(1, 2))
    Y = np.where(ok[:, None, None], Y, 0.0)
    y = np.einsum("m,jmk->jk", w, Y)
    dY = Y - y[:, None]
    S = np.einsum("m,jma,jmb->jab", w, dY, dY) + R               # innovation covariance
    P = np.einsum("m,jma,jmb->jab", w, pts - mean[:, None], dY)  # cross covariance (J, k, 2)
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    ok &= np.isfinite(det) & (det > 1e-12 * np.linalg.det(R))
    S[~ok] = R
    Si = np.linalg.inv(S)
    r = obs - y
    K = P @ Si                                                   # gain (J, k, 2)
    new_mean = mean + np.einsum("jab,jb->ja", K, r)              # mu + K (o - y)
    new_cov = cov - K @ S @ np.swapaxes(K, 1, 2)                 # Sigma - K S K'
    d2 = np.einsum("ja,jab,jb->j", r, Si, r)
    logdet = np.log(np.where(ok, det, 1.0))
    return ok, new_mean, 0.5 * (new_cov + np.swapaxes(new_cov, 1, 2)), d2, logdet


def _pinv_batch(A: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    lam, V = np.linalg.eigh(0.5 * (A + np.swapaxes(A, 1, 2)))
    top = np.maximum(lam.max(axis=1, keepdims=True), 1e-300)
    inv = np.where(lam > rtol * top, 1.0 / np.where(lam > 0, lam, 1.0), 0.0)
    return (V * inv[:, None, :]) @ np.swapaxes(V, 1, 2)


def _conditional_update_batch(means, covs, a, mean_a, cov_a, angle: bool) -> None:
    """track.kf.conditional_update over J components, in place (Joseph form, expanded);
    ``angle``: the last variable of ``a`` is an angle (its difference is wrapped)."""
    B = covs[:, a, :]                                            # (J, k, n)
    L = np.swapaxes(B, 1, 2) @ _pinv_batch(covs[:, a][:, :, a])  # (J, n, k)
    delta = mean_a - means[:, a]
    if angle:
        delta[:, -1] = wrap(delta[:, -1])
    means += np.einsum("jnk,jk->jn", L, delta)
    LB = L @ B
    covs -= LB
    covs -= np.swapaxes(LB, 1, 2)
    covs += L @ (cov_a + B[:, :, a]) @ np.swapaxes(L, 1, 2)
    covs[:] = 0.5 * (covs + np.swapaxes(covs, 1, 2))


class MixtureKF(JointKF):
    """JointKF (hybrid) whose newest camera, while its yaw is broad, is a mixture over phi_j."""

    def __init__(self, models: list[CameraModel], pixel_std: float, velocity_std: float,
                 n_phi: int = 72, collapse_std_rad: float = 0.1, prune: float = 1e-9, **kw):
        super().__init__(models, pixel_std, velocity_std, "hybrid", **kw)
        self.n_phi = n_phi
        self.collapse_std_rad = collapse_std_rad
        self.prune = prune
        self.young: int | None = None
        self.mixtures = 0                       # how many young cameras were gridded

    # -- the mixture ---------------------------------------------------------------------
    def _start(self, cam: int) -> None:
        J = self.n_phi
        self.spacing = 2 * np.pi / J
        self.phis = -np.pi + (np.arange(J) + 0.5) * self.spacing
        p = self.idx(cam)[PHI]
        self.means = np.repeat(self.mean[None], J, axis=0)
        self.covs = np.repeat(self.cov[None], J, axis=0)
        self.covs[:, p, :] = 0.0
        self.covs[:, :, p] = 0.0
        self.means[:, p] = self.phis
        self.logw = np.zeros(J)
        self.young = cam
        self.mixtures += 1

    def _weights(self) -> np.ndarray:
        w = np.exp(self.logw - self.logw.max())
        return w / w.sum()

    def _phi_std(self) -> float:
        w = self._weights()
        Rbar = abs(w @ np.exp(1j * self.phis))
        return float(np.sqrt(-2.0 * np.log(max(Rbar, 1e-300))))

    def _keep(self, keep: np.ndarray) -> None:
        self.means, self.covs = self.means[keep], self.covs[keep]
        self.logw, self.phis = self.logw[keep], self.phis[keep]

    def _moments(self, reanchor_young: bool) -> tuple[np.ndarray, np.ndarray]:
        """Moment-matched (mean, cov) of the mixture; optionally with the young camera
        re-anchored exactly in each component first (phi is fixed there, so it is linear)."""
        means, covs = self.means, self.covs
        i = self.idx(self.young)
        if reanchor_young:
            means, covs = means.copy(), covs.copy()
            c, s = np.cos(self.phis), np.sin(self.phis)
            A = np.stack([np.stack([c, s], -1), np.stack([s, -c], -1)], axis=1)   # (J, 2, 2)
            n = means.shape[1]
            K = np.zeros((len(self.phis), 4, n))     # new (m', u', v') rows as maps of the state
            K[:, 0, OBJ_POS[0]] = K[:, 1, OBJ_POS[1]] = 1.0
            K[:, 2:4, OBJ_POS] = A
            K[:, 2:4, i[0:2]] = -A
            K[:, 2, i[2]] = K[:, 3, i[3]] = 1.0
            blk = i[:4]
            means[:, blk] = np.einsum("jan,jn->ja", K, means)
            covs[:, blk, :] = K @ covs
            covs[:, :, blk] = covs @ np.swapaxes(K, 1, 2)
        w = self._weights()
        p = i[PHI]
        centre = np.angle(w @ np.exp(1j * self.phis))
        means = means.copy()
        means[:, p] = centre + wrap(self.phis - centre)
        mean = w @ means
        d = means - mean
        cov = np.einsum("j,jab->ab", w, covs) + np.einsum("j,ja,jb->ab", w, d, d)
        cov[p, p] += self.spacing ** 2 / 12       # each component stands for its bin
        mean[p] = wrap(mean[p])
        return mean, 0.5 * (cov + cov.T)

    def _collapse(self) -> None:
        if self.young is None:
            return
        self.mean, self.cov = self._moments(reanchor_young=True)
        self.young = None
        del self.means, self.covs, self.logw, self.phis

    def _evidence(self, ok, d2, logdet, gate_d2) -> np.ndarray | None:
        """Gate on the best component; reweight (eq. 9) and prune. Returns the indices (into
        the arrays before pruning) of the components kept, None when rejected."""
        if not ok.any() or d2[ok].min() > gate_d2:
            return None
        logw = np.where(ok, self.logw - 0.5 * d2 - 0.5 * logdet, -np.inf)
        logw -= logw.max()
        kept = np.flatnonzero(logw > np.log(self.prune))
        self.logw = logw
        self._keep(kept)
        return kept

    # -- engine backend API ------------------------------------------------------------------
    def predict(self) -> None:
        if self.young is None:
            return super().predict()
        self.means[:, :4] = self.means[:, :4] @ F.T
        self.covs[:, 0:2, :] += self.covs[:, 2:4, :]
        self.covs[:, :, 0:2] += self.covs[:, :, 2:4]
        self.covs[:, :4, :4] += self.Q

    def update_known(self, model: CameraModel, obs: np.ndarray, gate_d2: float) -> bool:
        if self.young is None:
            return super().update_known(model, obs, gate_d2)
        a = OBJ_POS
        ok, ma, Pa, d2, logdet = _ukf_batch(
            self.means[:, a], self.covs[:, a][:, :, a], obs, self.R,
            lambda p: model.project(p, np.zeros((*p.shape[:-1], 3))))
        kept = self._evidence(ok, d2, logdet, gate_d2)
        if kept is None:
            return False
        _conditional_update_batch(self.means, self.covs, a, ma[kept], Pa[kept], angle=False)
        return True

    def update(self, cam: int, obs: np.ndarray, gate_d2: float) -> bool:
        if self.young is None:
            return super().update(cam, obs, gate_d2)
        a = np.concatenate([OBJ_STATE, self.idx(cam)])
        model = self.models[cam]
        if cam != self.young and self.covs[:, a[-1], a[-1]].max() > UKF_PHI_STD_RAD ** 2:
            return self._update_hybrid_each(cam, a, obs, gate_d2)

        def h(p):
            return model.project(p[..., :2], rop_to_absolute(p[..., 4:9]))

        ok, ma, Pa, d2, logdet = _ukf_batch(self.means[:, a], self.covs[:, a][:, :, a], obs,
                                            self.R, h)
        kept = self._evidence(ok, d2, logdet, gate_d2)
        if kept is None:
            return False
        _conditional_update_batch(self.means, self.covs, a, ma[kept], Pa[kept], angle=True)
        self.means[:, a[-1]] = wrap(self.means[:, a[-1]])
        if cam != self.young and self.reanchor:
            for j in range(len(self.logw)):
                reanchor(self.means[j], self.covs[j], OBJ_POS, self.idx(cam))
        if self._phi_std() < self.collapse_std_rad:
            self._collapse()
        return True

    def _update_hybrid_each(self, cam: int, a: np.ndarray, obs: np.ndarray,
                            gate_d2: float) -> bool:
        model = self.models[cam]

        def hv(p):
            return model.project(p[..., :2], rop_to_absolute(p[..., 4:9]))

        res = [hybrid_update(self.means[j, a], self.covs[j][np.ix_(a, a)], obs, self.R, hv,
                             phi_index=8, step_rad=self.phi_step_rad, arcs=((0, 4), (2, None)))
               for j in range(len(self.logw))]
        ok = np.array([r.ok for r in res])
        d2 = np.array([r.d2 if r.ok else np.inf for r in res])
        # _evidence takes -0.5 (d2 + logdet S); hand it -2 log p(o | component) instead
        m2logev = np.array([-2.0 * r.log_evidence if r.ok else np.inf for r in res])
        if not ok.any() or d2[ok].min() > gate_d2:
            return False
        kept = self._evidence(ok, m2logev, np.zeros_like(m2logev), np.inf)
        for jj, j in enumerate(kept):
            conditional_update(self.means[jj], self.covs[jj], a, res[j].mean, res[j].cov,
                               angles=np.array([len(a) - 1]))
            self.means[jj, a[-1]] = wrap(self.means[jj, a[-1]])
            if self.reanchor:
                reanchor(self.means[jj], self.covs[jj], OBJ_POS, self.idx(cam))
        if self._phi_std() < self.collapse_std_rad:
            self._collapse()
        return True

    def init_camera(self, cam: int, uv_mean: np.ndarray, uv_cov: np.ndarray,
                    phi_var: float) -> None:
        # the newcomer takes the grid: it is the camera watching the object now
        self._collapse()
        super().init_camera(cam, uv_mean, uv_cov, phi_var)
        self._start(cam)

    def inflate(self, factor: float) -> None:
        self._collapse()
        super().inflate(factor)

    def reset_camera(self, cam: int) -> None:
        self._collapse()
        super().reset_camera(cam)

    def object_mean(self) -> np.ndarray:
        if self.young is None:
            return super().object_mean()
        return self._weights() @ self.means[:, :OBJECT_DIM]

    def object_cov(self) -> np.ndarray:
        if self.young is None:
            return super().object_cov()
        return self._moments(False)[1][:OBJECT_DIM, :OBJECT_DIM]

    def camera_block(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        if self.young is None:
            return super().camera_block(cam)
        mean, cov = self._moments(True)
        i = self.idx(cam)
        return mean[i], cov[np.ix_(i, i)]

    def camera_absolute(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        return to_absolute_gaussian(*self.camera_block(cam))
