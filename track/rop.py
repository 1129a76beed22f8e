"""Relative over-parameterisation of a camera pose (paper section 4.1, Fig. 1b).

ROP block (m_x, m_y, u, v, phi): (m_x, m_y) is where the object was when the camera first saw
it, phi the camera's yaw, u the forward and v the rightward (image x) ground offset of that
object position from the camera. The absolute pose (x, y, yaw) is

    x = m_x - u cos(phi) - v sin(phi),   y = m_y - u sin(phi) + v cos(phi),   yaw = phi,

so as phi sweeps a full turn the camera traces a circle around m: one observation leaves a
ring, which a single Gaussian in ROP represents well (Fig. 2c-e).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ROP_DIM",
    "init_block",
    "reanchor",
    "rop_jacobian",
    "rop_to_absolute",
    "to_absolute_gaussian",
    "uniform_phi_var",
    "wrap",
]

ROP_DIM = 5
PHI = 4          # index of phi inside the block


def wrap(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def rop_to_absolute(rop: np.ndarray) -> np.ndarray:
    """(..., 5) ROP -> (..., 3) (x, y, yaw)."""
    mx, my, u, v, phi = np.moveaxis(np.asarray(rop, float), -1, 0)
    c, s = np.cos(phi), np.sin(phi)
    return np.stack([mx - u * c - v * s, my - u * s + v * c, phi], axis=-1)


def rop_jacobian(rop: np.ndarray) -> np.ndarray:
    """d (x, y, yaw) / d (m_x, m_y, u, v, phi): (..., 5) -> (..., 3, 5)."""
    _, _, u, v, phi = np.moveaxis(np.asarray(rop, float), -1, 0)
    c, s = np.cos(phi), np.sin(phi)
    one, zero = np.ones_like(phi), np.zeros_like(phi)
    return np.stack([
        np.stack([one, zero, -c, -s, u * s - v * c], -1),
        np.stack([zero, one, -s, c, -u * c - v * s], -1),
        np.stack([zero, zero, zero, zero, one], -1),
    ], axis=-2)


def uniform_phi_var(n_points: int) -> float:
    """Variance of n evenly spaced bin centres over a full turn (-> pi^2/3 for many points)."""
    return (2 * np.pi) ** 2 / 12 * (1 - 1 / n_points ** 2)


def init_block(mean: np.ndarray, cov: np.ndarray, obj: np.ndarray, cam: np.ndarray,
               uv_mean: np.ndarray, uv_cov: np.ndarray, phi_mean: float, phi_var: float) -> None:
    """Set a camera's ROP block at its first observation (section 4.1), in place.

    The prior over (m_x, m_y) makes them exactly equal to the object's current position, so m
    inherits the object's rows of the covariance (this keeps the correlations between cameras
    that see the object at the same time); (u, v) come from the inverse projection of the
    observation and phi is uniform (eq. 10's mixture over phi_j, moment matched): both are
    independent of everything else. ``obj`` holds the 2 indices of the object position, ``cam``
    the 5 indices of the block.
    """
    m, uv, phi = cam[:2], cam[2:4], cam[4]
    cov[cam, :] = 0.0
    cov[:, cam] = 0.0
    mean[m] = mean[obj]
    cov[m, :] = cov[obj, :]
    cov[:, m] = cov[:, obj]
    cov[np.ix_(m, m)] = cov[np.ix_(obj, obj)]
    mean[uv] = uv_mean
    cov[np.ix_(uv, uv)] = uv_cov
    mean[phi] = phi_mean
    cov[phi, phi] = phi_var


def reanchor(mean: np.ndarray, cov: np.ndarray, obj: np.ndarray, cam: np.ndarray,
             max_phi_std_rad: float = 0.35, n_quad: int = 24) -> bool:
    """Move a camera's ROP anchor to the object's current position, in place.

    The block (m, u, v, phi) becomes (M, u', v', phi) with (u', v') = A(phi) (M - m) + (u, v), the
    same camera pose (A(phi) = [[c, s], [s, -c]], its own inverse). Why: given phi, the object's
    offset from the anchor turns with phi (M - m = A(phi) (u' - u, v' - v)), an arc that a single
    Gaussian holds only as its tangent; the error grows with |M - m|, and once it exceeds the
    pixel noise each update reads it as evidence on phi, so a camera that watches the object
    travel across its view grows over-confident in its yaw (measured on chains of overhead
    cameras). Re-anchored after every update, |M - m| stays one step of motion, while (u', v')
    is pinned by the pixels and nearly independent of phi, so the Gaussian fits again.

    Given phi the map is linear; the moments of the new block and its cross-covariances with
    every other variable are integrated over phi ~ N(mean, var) by Gauss-Hermite quadrature
    (exact for the quadratic terms, so the rest of the state keeps its moments):

        b_j = F_j E[r | phi_j],  E b = sum_j w_j b_j
        Cov(b) = sum_j w_j (F_j S F_j' + (b_j - E b)(b_j - E b)')
        Cov(x, b) = Cov(x, r | phi) (sum_j w_j F_j)' + g_x sum_j w_j (phi_j - mu)(b_j - E b)'

    with r = (M, m, u, v), S = Cov(r | phi), g_x = Sigma_x,phi / var(phi). Skipped (returns
    False) while the yaw is broad: collapsing the arc of M - m around a ring would blur the ring.
    ``obj``: the 2 indices of the object position; ``cam``: the 5 indices of the block.
    """
    p = int(cam[PHI])
    var = float(cov[p, p])
    if not 0.0 < var <= max_phi_std_rad ** 2:
        return False
    sd = np.sqrt(var)
    x, w = np.polynomial.hermite_e.hermegauss(n_quad)
    w = w / w.sum()
    dphi = sd * x                                        # phi_j - mu  (J,)
    r = np.concatenate([obj, cam[:4]])
    g = cov[:, p] / var                                  # (n,)
    Cxr = cov[:, r] - var * np.outer(g, g[r])            # Cov(x, r | phi)  (n, 6)
    S = Cxr[r]
    mu_r = mean[r][None] + np.outer(dphi, g[r])          # (J, 6)
    c, s = np.cos(mean[p] + dphi), np.sin(mean[p] + dphi)
    A = np.stack([np.stack([c, s], -1), np.stack([s, -c], -1)], axis=1)    # (J, 2, 2)
    F = np.zeros((dphi.size, 4, 6))                      # (m', u', v') = F_j (M, m, u, v)
    F[:, 0:2, 0:2] = np.eye(2)
    F[:, 2:4, 0:2] = A
    F[:, 2:4, 2:4] = -A
    F[:, 2:4, 4:6] = np.eye(2)
    b = np.einsum("jab,jb->ja", F, mu_r)                 # (J, 4)
    Eb = w @ b
    db = b - Eb
    Fbar = np.einsum("j,jab->ab", w, F)
    Cbb = np.einsum("j,jab,bc,jdc->ad", w, F, S, F) + np.einsum("j,ja,jb->ab", w, db, db)
    Cxb = Cxr @ Fbar.T + np.outer(g, (w * dphi) @ db)    # (n, 4)
    blk = cam[:4]
    mean[blk] = Eb
    cov[blk, :] = Cxb.T
    cov[:, blk] = Cxb
    cov[np.ix_(blk, blk)] = 0.5 * (Cbb + Cbb.T)
    return True


def to_absolute_gaussian(mean5: np.ndarray, cov5: np.ndarray, step_rad: float = 0.01,
                         max_points: int = 1441) -> tuple[np.ndarray, np.ndarray]:
    """Moments of (x, y, yaw) under a Gaussian over the ROP block: mean (3,), cov (3, 3).

    Given phi the absolute position is linear in (m, u, v), so conditioning on phi_j on a grid
    over +-4 sigma (tails past a full turn included, as for the wrapped Gaussian) and moment
    matching the mixture is exact up to the grid;
    for a camera seen once this yields the ring's wide covariance rather than a spuriously
    tight one from linearising at the mean. The yaw is reported wrapped to [-pi, pi).
    """
    mean5 = np.asarray(mean5, float)
    cov5 = 0.5 * (np.asarray(cov5, float) + np.asarray(cov5, float).T)
    var_phi = max(cov5[PHI, PHI], 0.0)
    sd = np.sqrt(var_phi)
    a = 4 * sd                     # not capped at pi: the wrapped Gaussian's tails count too
    if sd < 1e-9:
        J = rop_jacobian(mean5)
        return _wrap_mean(rop_to_absolute(mean5)), J @ cov5 @ J.T
    n = int(np.clip(np.ceil(2 * a / step_rad), 9, max_points))
    phis = mean5[PHI] - a + (np.arange(n) + 0.5) * (2 * a / n)
    logw = -0.5 * (phis - mean5[PHI]) ** 2 / var_phi
    w = np.exp(logw - logw.max())
    w /= w.sum()
    g = cov5[:4, PHI] / var_phi                        # regression of (m, u, v) on phi
    mu_r = mean5[:4] + np.outer(phis - mean5[PHI], g)  # (n, 4)
    S_r = cov5[:4, :4] - np.outer(g, cov5[PHI, :4])    # conditional cov, same for all phi_j
    c, s = np.cos(phis), np.sin(phis)
    A = np.zeros((n, 2, 4))                            # position = A_j @ (m, u, v)
    A[:, 0, 0] = 1
    A[:, 1, 1] = 1
    A[:, 0, 2], A[:, 0, 3] = -c, -s
    A[:, 1, 2], A[:, 1, 3] = -s, c
    pos = np.einsum("nij,nj->ni", A, mu_r)
    pos_cov = np.einsum("nij,jk,nlk->nil", A, S_r, A)
    yaw = mean5[PHI] + wrap(phis - mean5[PHI])                   # nearest turn to the mean
    comp_mean = np.concatenate([pos, yaw[:, None]], axis=1)      # (n, 3)
    mu = w @ comp_mean
    d = comp_mean - mu
    cov = np.einsum("n,nij->ij", w, np.pad(pos_cov, ((0, 0), (0, 1), (0, 1))))
    cov += np.einsum("n,ni,nj->ij", w, d, d)
    return _wrap_mean(mu), 0.5 * (cov + cov.T)


def _wrap_mean(p: np.ndarray) -> np.ndarray:
    p = np.array(p, float)
    p[2] = wrap(p[2])
    return p
