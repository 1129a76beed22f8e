"""The joint Kalman filter over the object and every camera pose (paper section 3).

State: object M = (x, y, vx, vy) first, then one block per camera: ROP (m_x, m_y, u, v, phi)
(section 4.1) or, for the paper's Fig. 3 baselines, absolute (x, y, yaw). Cameras not yet seen
hold an independent placeholder block, so the state has a fixed size.

The filter is a handful of pure functions on (mean, cov) arrays; :class:`JointKF` strings them
together for :func:`track.engine.run_filter`. The per-observation update is local: linearise the
observation on p(M, C_i) (track.hybrid), then carry the local posterior to the whole state with
:func:`conditional_update`, which is the Joseph-form update of a Kalman filter.
"""

from __future__ import annotations

import numpy as np

from track.hybrid import (
    LocalUpdate,
    ekf_update,
    hybrid_update,
    psd_pinv,
    unscented_update,
)
from track.motion import OBJECT_DIM, predict_gaussian, process_noise
from track.observation import CameraModel
from track.relinearise import LaplaceState, rebuild
from track.rop import (
    ROP_DIM,
    init_block,
    reanchor,
    rop_to_absolute,
    to_absolute_gaussian,
    wrap,
)

__all__ = [
    "LINEARISATIONS", "JointKF", "conditional_update", "init_absolute_block", "local_update",
    "psd_pinv",
]

LINEARISATIONS = ("hybrid", "rop-ukf", "abs-ukf", "abs-ekf")
OBJ_POS = np.array([0, 1])
OBJ_STATE = np.arange(4)
ABS_DIM = 3


def conditional_update(mean: np.ndarray, cov: np.ndarray, a: np.ndarray, mean_a: np.ndarray,
                       cov_a: np.ndarray, angles: np.ndarray | None = None) -> None:
    """Replace the marginal of the variables ``a`` by N(mean_a, cov_a), keeping p(rest | a).

    This is how a local posterior p(M, C_i | o) reaches the other cameras (footnote 3), and how
    one clique passes a separator marginal to its neighbour (BK, section 6). In place.

        L  = Sigma_{:,a} Sigma_aa^+                       (regression of everything on a)
        mu' = mu + L (mu_a' - mu_a)
        Sigma' = (I - L E_a') Sigma (I - L E_a')' + L Sigma_aa' L'      (Joseph form)

    The Joseph form stays PSD for any L; expanded so it costs O(n^2 k), not O(n^3).
    ``angles``: positions within ``a`` whose difference is wrapped.
    """
    B = cov[a, :]                                   # Sigma_{a,:} (k, n)
    L = B.T @ psd_pinv(cov[np.ix_(a, a)])           # (n, k)
    delta = mean_a - mean[a]
    if angles is not None and len(angles):
        delta[angles] = wrap(delta[angles])
    mean += L @ delta
    LB = L @ B
    cov -= LB
    cov -= LB.T
    cov += L @ (cov_a + B[:, a]) @ L.T              # + L Sigma_aa L' + L Sigma_aa' L'
    cov[:] = 0.5 * (cov + cov.T)


def init_absolute_block(mean: np.ndarray, cov: np.ndarray, cam: np.ndarray, uv_mean: np.ndarray,
                        uv_cov: np.ndarray, n_phi: int = 72) -> None:
    """First observation with an absolute (x, y, yaw) block: the best single Gaussian of the
    ring (Fig. 2b), i.e. the ROP prior (m = M, uniform phi) moment-matched in (x, y, yaw)."""
    phis = -np.pi + (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
    c, s = np.cos(phis), np.sin(phis)
    A = np.stack([np.stack([c, s], -1), np.stack([s, -c], -1)], axis=1)   # c = M - A_j (u, v)
    off = -np.einsum("jab,b->ja", A, uv_mean)
    off_mean = off.mean(0)
    pos_var = np.einsum("jab,bc,jdc->ad", A, uv_cov, A).mean(0) + np.cov(off.T, bias=True)
    yaw_var = np.var(phis)
    pos_yaw = ((off - off_mean) * phis[:, None]).mean(0)
    p, yaw = cam[:2], cam[2]
    cov[cam, :] = 0.0
    cov[:, cam] = 0.0
    mean[p] = mean[OBJ_POS] + off_mean
    cov[p, :] = cov[OBJ_POS, :]
    cov[:, p] = cov[:, OBJ_POS]
    cov[np.ix_(p, p)] = cov[np.ix_(OBJ_POS, OBJ_POS)] + pos_var
    mean[yaw] = 0.0
    cov[yaw, yaw] = yaw_var
    cov[p, yaw] = cov[yaw, p] = pos_yaw


def local_update(kind: str, model: CameraModel, mean: np.ndarray, cov: np.ndarray,
                 obs: np.ndarray, R: np.ndarray, phi_step_rad: float = 0.02,
                 **hybrid_options) -> LocalUpdate:
    """Condition local p(M, C_i) on one pixel. Local layout: (M_x, M_y, camera block), or for
    ``hybrid`` (M_x, M_y, M_vx, M_vy, ROP block): the velocity rides along so that it can
    follow the arc of the camera angle (see hybrid_update)."""
    if kind == "hybrid":
        def hv(p):
            return model.project(p[..., :2], rop_to_absolute(p[..., 4:9]))
        return hybrid_update(mean, cov, obs, R, hv, phi_index=8, step_rad=phi_step_rad,
                             arcs=((0, 4), (2, None)), **hybrid_options)
    if kind == "rop-ukf":
        def h(p):
            return model.project(p[..., :2], rop_to_absolute(p[..., 2:7]))
        return unscented_update(mean, cov, obs, R, h)

    def h_abs(p):
        return model.project(p[..., :2], p[..., 2:5])
    if kind == "abs-ukf":
        return unscented_update(mean, cov, obs, R, h_abs)
    if kind == "abs-ekf":
        return ekf_update(mean, cov, obs, R, h_abs, lambda x: model.jacobian(x[:2], x[2:5]))
    raise ValueError(f"unknown linearisation {kind!r}")


class JointKF:
    """The centralised filter: one Gaussian over M and every camera (O(n^2) per observation).

    Used through :func:`track.engine.run_filter`; the methods are the engine's backend API.
    ``hybrid_options``: keyword options of :func:`track.hybrid.hybrid_update` (e.g. the phi
    grid's ``span_sd``); ``reanchor_max_phi_std_rad``: the yaw std above which
    :func:`track.rop.reanchor` leaves a block alone.
    """

    def __init__(self, models: list[CameraModel], pixel_std: float, velocity_std: float,
                 linearisation: str = "hybrid", initial_speed_std: float = 0.5,
                 phi_step_rad: float = 0.02, reanchor_rop: bool = True,
                 hybrid_options: dict | None = None, reanchor_max_phi_std_rad: float = 0.35):
        if linearisation not in LINEARISATIONS:
            raise ValueError(f"linearisation must be one of {LINEARISATIONS}")
        self.models = models
        self.kind = linearisation
        self.block = ROP_DIM if linearisation in ("hybrid", "rop-ukf") else ABS_DIM
        n = OBJECT_DIM + self.block * len(models)
        self.mean = np.zeros(n)
        self.cov = np.eye(n)
        self.cov[2:4, 2:4] *= initial_speed_std ** 2
        self.R = np.eye(2) * pixel_std ** 2
        self.Q = process_noise(velocity_std)
        self.phi_step_rad = phi_step_rad
        self.reanchor = reanchor_rop
        self.hybrid_options = dict(hybrid_options or {}) if linearisation == "hybrid" else {}
        self.reanchor_max_phi_std = reanchor_max_phi_std_rad

    def idx(self, cam: int) -> np.ndarray:
        s = OBJECT_DIM + self.block * cam
        return np.arange(s, s + self.block)

    # -- engine backend API ------------------------------------------------------------------
    def set_object(self, pos_mean: np.ndarray, pos_cov: np.ndarray) -> None:
        """The gauge camera's first observation fixes the object position (its prior is flat)."""
        self.cov[OBJ_POS, :] = 0.0
        self.cov[:, OBJ_POS] = 0.0
        self.mean[OBJ_POS] = pos_mean
        self.cov[np.ix_(OBJ_POS, OBJ_POS)] = pos_cov

    def predict(self) -> None:
        predict_gaussian(self.mean, self.cov, self.Q)

    def update_known(self, model: CameraModel, obs: np.ndarray, gate_d2: float) -> bool:
        """Observation by the gauge camera, whose pose is fixed (the origin, yaw 0)."""
        m, P = self.mean[OBJ_POS], self.cov[np.ix_(OBJ_POS, OBJ_POS)]
        res = unscented_update(m, P, obs, self.R, lambda p: model.project(p, np.zeros(3)))
        if not res.ok or res.d2 > gate_d2:
            return False
        conditional_update(self.mean, self.cov, OBJ_POS, res.mean, res.cov)
        return True

    def update(self, cam: int, obs: np.ndarray, gate_d2: float) -> bool:
        head = OBJ_STATE if self.kind == "hybrid" else OBJ_POS
        a = np.concatenate([head, self.idx(cam)])
        res = local_update(self.kind, self.models[cam], self.mean[a], self.cov[np.ix_(a, a)],
                           obs, self.R, self.phi_step_rad, **self.hybrid_options)
        if not res.ok or res.d2 > gate_d2:
            return False                       # chi-square gate: a false detection
        ang = np.array([len(a) - 1])
        conditional_update(self.mean, self.cov, a, res.mean, res.cov, angles=ang)
        self.mean[a[-1]] = wrap(self.mean[a[-1]])
        if self.kind == "hybrid" and self.reanchor:
            reanchor(self.mean, self.cov, OBJ_POS, self.idx(cam), self.reanchor_max_phi_std)
        return True

    def init_camera(self, cam: int, uv_mean: np.ndarray, uv_cov: np.ndarray,
                    phi_var: float) -> None:
        if self.block == ROP_DIM:
            init_block(self.mean, self.cov, OBJ_POS, self.idx(cam), uv_mean, uv_cov, 0.0, phi_var)
        else:
            init_absolute_block(self.mean, self.cov, self.idx(cam), uv_mean, uv_cov)

    def inflate(self, factor: float) -> None:
        """Fading memory: every covariance times ``factor`` (the engine's answer to a gauge
        whose observations keep failing the gate)."""
        self.cov *= factor

    def relinearise(self, state: LaplaceState, posed: list[int]) -> None:
        """Replace the Gaussian by the MAP's (track.relinearise); ``posed``: every camera with
        a pose estimate (those not in ``state`` keep p(block | M))."""
        if self.block != ROP_DIM:
            raise ValueError("re-linearisation needs the ROP blocks (hybrid or rop-ukf)")
        rebuild(self.mean, self.cov, posed, self.idx, state)

    def reset_camera(self, cam: int) -> None:
        i = self.idx(cam)
        self.cov[i, :] = 0.0
        self.cov[:, i] = 0.0
        self.cov[i, i] = 1.0
        self.mean[i] = 0.0

    def object_mean(self) -> np.ndarray:
        return self.mean[:OBJECT_DIM].copy()

    def object_cov(self) -> np.ndarray:
        return self.cov[:OBJECT_DIM, :OBJECT_DIM].copy()

    def camera_block(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        i = self.idx(cam)
        return self.mean[i].copy(), self.cov[np.ix_(i, i)].copy()

    def camera_absolute(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        """(x, y, yaw) mean (3,) and covariance (3, 3) of one camera."""
        m, P = self.camera_block(cam)
        if self.block == ROP_DIM:
            return to_absolute_gaussian(m, P)
        m[2] = wrap(m[2])
        return m, P
