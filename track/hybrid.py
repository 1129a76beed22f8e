"""Linearising the observation: unscented, hybrid conditional (paper section 4.2), EKF.

Each function conditions a *local* Gaussian (the object position and the observing camera's
pose, ``mean (n,)``, ``cov (n, n)``) on one pixel observation ``obs (2,)`` with pixel noise
covariance ``R (2, 2)``; ``h(points (..., n)) -> (pixels (..., 2), valid (...,))`` is the
observation function on local points. The filters then carry the local posterior to the rest of
the state exactly (kf.conditional_update). Every function returns a :class:`LocalUpdate`.

Hybrid conditional linearisation (eqs. 8-10): pick integration points phi_j for the camera
angle evenly spaced on [phi_mean - a, phi_mean + a], a = min(5 sigma_phi, pi) (the paper's
footnote 4 says 3 sigma: see :func:`hybrid_update` for why not; ``span_sd=3, bin_var=True``
is the paper's grid); for each, condition
the prior on phi = phi_j, run an unscented transform over the remaining variables and
instantiate the observation in that component (exact Gaussian conditioning); weight component j
by p(phi_j) N(o; y_j, S_j) and moment-match the mixture. When the posterior over phi is much
narrower than the grid spacing (ESS below ``refine_ess``) a second, finer grid is laid over the
posterior's +-4 sigma and the same weights (prior density times evidence) are recomputed; this
removes the quantisation of phi without changing the estimator.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from track.observation import CameraModel

__all__ = [
    "LocalUpdate", "ekf_update", "hybrid_update", "inverse_projection_uv", "phi_grid",
    "psd_pinv", "sigma_points", "unscented_update",
]

Obs = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class LocalUpdate:
    ok: bool                 # False: the observation is impossible under the prior (rejected)
    mean: np.ndarray | None  # (n,) posterior
    cov: np.ndarray | None   # (n, n)
    d2: float                # squared Mahalanobis distance of the innovation (min over phi_j)
    log_evidence: float = np.nan   # log p(obs) under the prior (nan where not computed)


def eigh_sym(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (n,) and vectors (n, n) of the symmetric part of ``A``.

    numpy's eigh (LAPACK syevd) can fail to converge on a well-conditioned matrix (seen: a
    46 x 46 BK separator, eigenvalues 3.5e-6 .. 1, in a 400-camera grid); then scipy's evr
    driver, which has not failed there."""
    S = 0.5 * (A + A.T)
    try:
        return np.linalg.eigh(S)
    except np.linalg.LinAlgError:
        from scipy.linalg import eigh

        return eigh(S, driver="evr")


def psd_pinv(A: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Pseudo-inverse of a symmetric PSD matrix: exact copies (m = M at a first observation)
    make local covariances singular, and their null space must be ignored, not inverted."""
    lam, V = eigh_sym(A)
    keep = lam > rtol * max(lam.max(), 1e-300)
    return (V[:, keep] / lam[keep]) @ V[:, keep].T


def _sqrt_psd(cov: np.ndarray) -> np.ndarray:
    """A square root L with L L' = cov, tolerant of semi-definite covariances (exact copies)."""
    lam, V = eigh_sym(cov)
    return V * np.sqrt(np.clip(lam, 0.0, None))


def sigma_points(mean: np.ndarray, cov: np.ndarray, kappa: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric unscented points (2n+1, n) and weights (2n+1,) (Julier; kappa >= 0 keeps
    every weight positive so the covariances stay PSD)."""
    n = mean.size
    L = _sqrt_psd(cov) * np.sqrt(n + kappa)
    pts = np.concatenate([mean[None], mean + L.T, mean - L.T])
    w = np.full(2 * n + 1, 0.5 / (n + kappa))
    w[0] = kappa / (n + kappa)
    return pts, w


def unscented_update(mean: np.ndarray, cov: np.ndarray, obs: np.ndarray, R: np.ndarray,
                     h: Obs, kappa: float = 1.0) -> LocalUpdate:
    """Plain UKF conditioning: approximate p(x, O) by quadrature, then instantiate O = obs."""
    pts, w = sigma_points(mean, cov, kappa)
    Y, valid = h(pts)
    if not (np.all(valid) and np.all(np.isfinite(Y))):
        return LocalUpdate(False, None, None, np.inf)
    y = w @ Y
    dY = Y - y
    S = (w[:, None] * dY).T @ dY + R               # innovation covariance
    P = (w[:, None] * (pts - mean)).T @ dY         # cross covariance (n, 2)
    return _gaussian_condition(mean, cov, obs, y, S, P)


def ekf_update(mean: np.ndarray, cov: np.ndarray, obs: np.ndarray, R: np.ndarray, h: Obs,
               jac: Callable[[np.ndarray], np.ndarray]) -> LocalUpdate:
    """First-order (EKF) conditioning: H = dh/dx at the mean."""
    y, valid = h(mean[None])
    if not valid[0]:
        return LocalUpdate(False, None, None, np.inf)
    H = jac(mean)                                  # (2, n)
    S = H @ cov @ H.T + R
    return _gaussian_condition(mean, cov, obs, y[0], S, cov @ H.T)


def _gaussian_condition(mean, cov, obs, y, S, P) -> LocalUpdate:
    if not np.all(np.isfinite(S)) or np.linalg.cond(S) > 1e12:
        return LocalUpdate(False, None, None, np.inf)
    Si = np.linalg.inv(S)
    r = obs - y
    K = P @ Si                                     # gain
    new_mean = mean + K @ r                        # mu' = mu + K (o - y)
    new_cov = cov - K @ S @ K.T                    # Sigma' = Sigma - K S K'
    d2 = float(r @ Si @ r)
    log_ev = -0.5 * d2 - 0.5 * float(np.linalg.slogdet(S)[1]) - np.log(2 * np.pi)
    return LocalUpdate(True, new_mean, 0.5 * (new_cov + new_cov.T), d2, log_ev)


def phi_grid(phi_mean: float, phi_std: float, step_rad: float, lo: int = 9, hi: int = 361,
             span_sd: float = 3.0) -> tuple[np.ndarray, float]:
    """Integration points for the angle (footnote 4) and their spacing.

    Evenly spaced bin centres on [mean - a, mean + a], a = min(span_sd sigma, pi); centres
    rather than end points so that the full turn (a = pi) does not count -pi and pi twice.
    The paper's span is 3 sigma; that drops the prior's tails, see :func:`hybrid_update`.
    """
    a = min(span_sd * phi_std, np.pi)
    n = int(np.clip(np.ceil(2 * a / step_rad), lo, hi))
    d = 2 * a / n
    return phi_mean - a + (np.arange(n) + 0.5) * d, d


def hybrid_update(mean: np.ndarray, cov: np.ndarray, obs: np.ndarray, R: np.ndarray, h: Obs,
                  phi_index: int, step_rad: float = 0.02, refine_ess: float = 6.0,
                  kappa: float = 1.0, arcs: tuple = (), span_sd: float = 5.0,
                  bin_var: bool = False) -> LocalUpdate:
    """Hybrid conditional linearisation (eq. 9) of the observation; angle at ``phi_index``.

    ``arcs``: pairs (i, j) of local indices of 2-vectors x_i - x_j (j None: x_i alone) that turn
    with the camera angle once the camera has watched the object (its offset from the anchor
    m; its velocity). Conditioning on phi_j then follows the arc instead of the tangent: the
    single Gaussian only holds the tangent, and precise pixels would otherwise read the gap
    between tangent and arc as evidence on phi, so the filter would grow over-confident in
    both phi and the object's heading as a track lengthens.

    ``span_sd``: the grid covers mean +- span_sd sigma of the prior's phi (default 5; the
    paper's footnote 4: 3). Bin centres on +-3 sigma drop the Gaussian's tails, so each
    update multiplies var(phi) by ~0.973 even when the pixel carries no information on phi;
    along a chain of cameras that compounds into a yaw far surer than the data allow
    (tests/test_slat_iterated.py), and evidence that phi is 3-4 sigma off (a drifted chain)
    finds no grid point there. 5 keeps var(phi) to 1e-5. With the past re-linearised at loop
    closures (track.relinearise) it is the better grid on 14 of 15 benchmark runs
    (docs/benchmarks/slat.md).
    ``bin_var``: add spacing^2 / 12 to var(phi) (a floor for posteriors narrower than a
    bin; the paper's grid needs it); with the wide span the grid moments are already exact
    and it only inflates.
    """
    var_phi = float(cov[phi_index, phi_index])
    sd = np.sqrt(max(var_phi, 1e-18))
    phis, d = phi_grid(mean[phi_index], sd, step_rad, span_sd=span_sd)
    res = _hybrid_pass(mean, cov, obs, R, h, phi_index, phis, d, kappa, arcs, bin_var)
    if res is None:
        return LocalUpdate(False, None, None, np.inf)
    out, ess, d2 = res
    log_ev = out.log_evidence
    if ess < refine_ess:
        # The evidence picked out a few grid points: integrate again on a grid laid over the
        # posterior (same integrand: prior density of phi_j times component evidence).
        post_sd = np.sqrt(max(out.cov[phi_index, phi_index], (d / 4) ** 2))
        a = min(max(4.0, span_sd) * post_sd, np.pi)
        n = 41
        phis = out.mean[phi_index] - a + (np.arange(n) + 0.5) * (2 * a / n)
        res2 = _hybrid_pass(mean, cov, obs, R, h, phi_index, phis, 2 * a / n, kappa, arcs,
                            bin_var)
        if res2 is not None:
            out = res2[0]
    out.d2 = d2
    out.log_evidence = log_ev          # the first grid's: it spans the prior over phi
    return out


def _hybrid_pass(mean, cov, obs, R, h, p, phis, spacing, kappa, arcs=(), bin_var=False):
    n = mean.size
    r_idx = np.array([i for i in range(n) if i != p])
    var_phi = max(float(cov[p, p]), 1e-18)
    g = cov[r_idx, p] / var_phi                                  # regression on phi
    mu_r = mean[r_idx][None] + np.outer(phis - mean[p], g)       # (J, n-1) = E[r | phi_j]
    for i, j in arcs:
        # Arc-corrected conditional mean: a 2-vector tied to the camera's frame (the object's
        # offset from the anchor m, or its velocity) turns with phi; the Gaussian's linear
        # regression on phi only knows the tangent. Add the rotation's higher-order terms in
        # proportion alpha to which the regression is that rotation (0 right after a
        # camera's first sighting, ~1 once it has watched the object move).
        rbar = mean[i:i + 2] - (mean[j:j + 2] if j is not None else 0.0)
        gm = (cov[i:i + 2, p] - (cov[j:j + 2, p] if j is not None else 0.0)) / var_phi
        tan = np.array([-rbar[1], rbar[0]])
        nr2 = float(rbar @ rbar)
        alpha = float(np.clip(gm @ tan / nr2, 0.0, 1.0)) if nr2 > 1e-12 else 0.0
        dl = phis - mean[p]
        corr = alpha * (np.outer(np.cos(dl) - 1, rbar) + np.outer(np.sin(dl) - dl, tan))
        ri = [k - (k > p) for k in (i, i + 1)]
        mu_r[:, ri] += corr
    S_c = cov[np.ix_(r_idx, r_idx)] - np.outer(g, cov[p, r_idx])  # Var[r | phi], all j
    J = phis.size
    Z, w = sigma_points(np.zeros(n - 1), S_c, kappa)             # offsets (m, n-1)
    m = Z.shape[0]
    pts = np.empty((J, m, n))
    pts[:, :, r_idx] = mu_r[:, None, :] + Z[None]
    pts[:, :, p] = phis[:, None]
    Y, valid = h(pts)                                            # (J, m, 2), (J, m)
    comp_ok = valid.all(axis=1) & np.isfinite(Y).all(axis=(1, 2))
    if not comp_ok.any():
        return None
    # components with a point behind the camera get weight 0; keep their numbers finite
    Y = np.where(comp_ok[:, None, None], Y, 0.0)
    y = np.einsum("m,jmk->jk", w, Y)
    dY = Y - y[:, None, :]
    S = np.einsum("m,jmk,jml->jkl", w, dY, dY) + R               # (J, 2, 2)
    # a component whose points fly off (a diverged prior) is impossible, not an error
    comp_ok &= (np.abs(S) < 1e12).all(axis=(1, 2))
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    comp_ok &= np.isfinite(det) & (det > 1e-12 * float(np.linalg.det(R)))
    if not comp_ok.any():
        return None
    S[~comp_ok] = R                       # weight 0 below; any invertible matrix will do
    det = np.where(comp_ok, det, float(np.linalg.det(R)))
    P = np.einsum("m,mi,jmk->jik", w, Z, dY)                     # (J, n-1, 2)
    Si = np.stack([np.stack([S[:, 1, 1], -S[:, 0, 1]], -1),
                   np.stack([-S[:, 1, 0], S[:, 0, 0]], -1)], axis=1) / det[:, None, None]
    r = obs - y                                                  # (J, 2)
    K = P @ Si                                                   # (J, n-1, 2)
    mu_post = mu_r + np.einsum("jik,jk->ji", K, r)               # mu_j + K_j (o - y_j)
    cov_post = S_c[None] - K @ S @ np.swapaxes(K, 1, 2)          # S_c - K_j S_j K_j'
    d2 = np.einsum("jk,jkl,jl->j", r, Si, r)
    _, logdet = np.linalg.slogdet(S)
    full_turn = spacing * J >= 2 * np.pi - 1e-9
    # eq. (9): component weight = p(phi_j) p(o | phi_j); over a full turn p is the wrapped
    # Gaussian of footnote 1
    dphi = phis - mean[p]
    if full_turn:
        logp = np.logaddexp.reduce([-0.5 * (dphi + k * 2 * np.pi) ** 2 / var_phi
                                    for k in (-1, 0, 1)], axis=0)
    else:
        logp = -0.5 * dphi ** 2 / var_phi
    logw = np.where(comp_ok, logp - 0.5 * d2 - 0.5 * logdet, -np.inf)
    # p(o) = sum_j p(phi_j) N(o; y_j, S_j) with the prior weights normalised over the grid
    log_ev = float(np.logaddexp.reduce(logw) - np.logaddexp.reduce(logp) - np.log(2 * np.pi))
    wj = np.exp(logw - logw.max())
    wj /= wj.sum()
    if full_turn:
        # Put the branch cut opposite the posterior's circular mean: a mode near the old cut
        # must not be split in two (which would give a variance above the uniform one).
        centre = np.arctan2(wj @ np.sin(phis), wj @ np.cos(phis))
        phis = centre + (phis - centre + np.pi) % (2 * np.pi) - np.pi
    # moment matching over the full local vector (phi exact within a component, plus the
    # variance of its bin so the grid never makes the result over-confident)
    full_mean = np.empty((J, n))
    full_mean[:, r_idx] = mu_post
    full_mean[:, p] = phis
    new_mean = wj @ full_mean
    dm = full_mean - new_mean
    new_cov = np.zeros((n, n))
    new_cov[np.ix_(r_idx, r_idx)] = np.einsum("j,jab->ab", wj, cov_post)
    new_cov[p, p] = spacing ** 2 / 12 if bin_var else 0.0
    new_cov += np.einsum("j,ja,jb->ab", wj, dm, dm)
    ess = 1.0 / float(np.sum(wj ** 2))
    return (LocalUpdate(True, new_mean, 0.5 * (new_cov + new_cov.T), 0.0, log_ev), ess,
            float(d2[comp_ok].min()))


def inverse_projection_uv(model: CameraModel, obs: np.ndarray, pixel_std: float
                          ) -> tuple[np.ndarray, np.ndarray] | None:
    """(u, v) mean (2,) and covariance (2, 2) of a camera's first observation (eq. 10).

    The ROP offsets do not depend on the camera's position or angle, only on the pixel and its
    noise delta ~ N(0, pixel_std^2 I): an unscented transform over delta through the inverse
    projection. ``None`` when the ray misses the object's plane.
    """
    pts, w = sigma_points(np.asarray(obs, float), np.eye(2) * pixel_std ** 2, kappa=1.0)
    ab, ok = model.ground_offset(pts)
    if not np.all(ok):
        return None
    uv = np.stack([ab[:, 0], -ab[:, 1]], axis=1)    # v is to the right: minus the left offset
    mu = w @ uv
    d = uv - mu
    return mu, (w[:, None] * d).T @ d
