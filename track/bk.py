"""The Boyen-Koller filter over a junction tree of camera cliques (paper section 6).

The belief state is one Gaussian per clique over (M, C_i for i in the clique) (eq. 11); the
joint it stands for is the product of clique marginals over the product of separator marginals.
Per time step:

* **estimation** (eq. 12): an observation by camera i conditions i's home clique with hybrid
  conditional linearisation (the local problem p(M, C_i) is inside it), then the change flows
  out along the tree: each clique sends its new separator marginal to its neighbour, which
  replaces its own separator marginal keeping p(rest | separator) (:func:`absorb`). That is
  exact inference on the tree-structured joint. :class:`BKFilter` sends the messages lazily
  (along the tree path to the clique the next observation needs, and to all cliques once per
  step), which gives the same result as a full sweep per observation;
* **prediction + roll-up** (eq. 13): every clique independently multiplies in the motion model
  and marginalises the old object state (:func:`predict`). This step is where BK approximates:
  the old object state z couples all cliques (every clique's cameras are tied to the same
  trajectory), and BK gives each clique its own copy of it, so the cliques' shared evidence on
  the object is later counted once per clique and BK grows over-confident where many cameras
  watch the object at once (measured: docs/benchmarks/slat_bk.md). Two remedies, both linear
  in the cameras: ``lags`` keeps the object's last positions in every clique and separator, so
  the roll-up drops only the coupling through the position ``lags + 1`` steps back (the
  recommended :data:`LAGS`); ``conservative`` (cliques sharing only M) bounds the dropped
  coupling as split covariance intersection does (calibrated, but less accurate).

The per-clique functions take and return plain numpy arrays (a :class:`CliqueBelief` is three
arrays, a list of ints and the number of lags), so the distributed filter can ship them as
messages.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from track.hybrid import unscented_update
from track.junction_tree import JunctionTree
from track.kf import conditional_update, local_update, psd_pinv
from track.motion import OBJECT_DIM, F, predict_gaussian, process_noise
from track.observation import CameraModel
from track.relinearise import rebuild
from track.rop import ROP_DIM, init_block, reanchor, to_absolute_gaussian, wrap

__all__ = [
    "BKFilter", "CliqueBelief", "absorb", "condition", "condition_known", "dropped_coupling",
    "init_camera",
    "marginal", "new_belief", "predict", "reset_camera", "set_object",
]

OBJ_POS = np.array([0, 1])
# Past object positions to keep in every clique and separator (see predict), the value
# track.slat.run_bk should pass. Measured on the mixed room (docs/benchmarks/slat_bk.md):
# 0 / 4 / 8 / 16 lags put 0 / 73 / 87 / 100 % of the true camera positions inside their 95 %
# ellipses; each lag adds 2 entries per clique. BKFilter's default stays 0 (the paper's BK,
# which the distributed filter implements) until the distributed nodes carry the lags too.
LAGS = 16


@dataclass
class CliqueBelief:
    """Gaussian over (M (4), then a 5-vector ROP block per camera in ``cams`` order, then the
    object's position 1..``lags`` steps ago, 2 entries each, newest first)."""

    cams: list[int]
    mean: np.ndarray          # (4 + 5k + 2 lags,)
    cov: np.ndarray           # (4 + 5k + 2 lags, 4 + 5k + 2 lags)
    lags: int = 0

    def lag_idx(self) -> np.ndarray:
        """State indices of the past object positions (empty without lags)."""
        n = self.mean.size
        return np.arange(n - 2 * self.lags, n)

    def sep_idx(self, cams) -> np.ndarray:
        """What a separator over ``cams`` holds: M, the cameras' blocks and the past positions
        (every clique has them, like M)."""
        return np.concatenate([self.idx(cams), self.lag_idx()])

    def idx(self, cams) -> np.ndarray:
        """State indices of M followed by the blocks of ``cams`` (all members of this clique)."""
        out = [np.arange(OBJECT_DIM)]
        for c in cams:
            s = OBJECT_DIM + ROP_DIM * self.cams.index(c)
            out.append(np.arange(s, s + ROP_DIM))
        return np.concatenate(out)

    def to_json(self) -> dict:
        return {"cams": list(self.cams), "mean": self.mean.tolist(), "cov": self.cov.tolist(),
                "lags": self.lags}


def new_belief(cams, initial_speed_std: float = 0.5, lags: int = 0) -> CliqueBelief:
    """A flat prior: every block independent, unit variance, velocity std as given."""
    d = OBJECT_DIM + ROP_DIM * len(cams) + 2 * lags
    cov = np.eye(d)
    cov[2:4, 2:4] *= initial_speed_std ** 2
    return CliqueBelief(list(cams), np.zeros(d), cov, lags)


def predict(b: CliqueBelief, Q: np.ndarray) -> None:
    """Eq. 13 on one clique, in place: M_{t+1} = F M_t + noise, M_t marginalised.

    With lags, M_t's position is first kept as the newest past position (an exact copy) and
    the oldest past position is marginalised instead: given M_{t+1} and M_t's position, M_t
    is determined (its velocity is the difference), so what the roll-up drops is only the
    coupling through the object's position ``lags + 1`` steps back."""
    if b.lags:
        n = b.mean.size
        lag = b.lag_idx()
        order = np.concatenate([np.arange(n - 2 * b.lags), np.arange(2), lag[:-2]])
        b.mean[:] = b.mean[order]
        b.cov[:] = b.cov[np.ix_(order, order)]
    predict_gaussian(b.mean, b.cov, Q)


def dropped_coupling(b: CliqueBelief, Q: np.ndarray) -> np.ndarray:
    """D (5k, 5k): the part of the clique's camera covariance that the roll-up leaves shared
    with every other clique, D = Cov(E[X | M_t] | M_{t+1})
    = S_XM (S_MM^+ - F' (F S_MM F' + Q)^+ F) S_MX (X: the clique's cameras).

    Writing X_k = G_k M_{t+1} + L_k z + r_k with z = M_t - E[M_t | M_{t+1}] the same for all
    cliques, the exact roll-up couples the cliques through z; BK's projection gives each clique
    its own copy of z. Call before :func:`predict`."""
    S_MM = b.cov[:OBJECT_DIM, :OBJECT_DIM]
    S_XM = b.cov[OBJECT_DIM:, :OBJECT_DIM]
    A = psd_pinv(S_MM) - F.T @ psd_pinv(F @ S_MM @ F.T + Q) @ F
    D = S_XM @ A @ S_XM.T
    return 0.5 * (D + D.T)


def marginal(b: CliqueBelief, cams) -> tuple[np.ndarray, np.ndarray]:
    """Marginal over M, the given cameras' blocks and the past positions: mean (4+5k+2 lags,),
    cov."""
    i = b.sep_idx(cams)
    return b.mean[i].copy(), b.cov[np.ix_(i, i)].copy()


def absorb(b: CliqueBelief, cams, mean: np.ndarray, cov: np.ndarray) -> None:
    """Receive a neighbour's separator marginal over (M, cams, past positions): replace ours,
    keep the rest's conditional (the junction-tree message update p'(C) = p(C) p'(S) / p(S)).
    In place."""
    i = b.sep_idx(cams)
    angles = np.array([OBJECT_DIM + ROP_DIM * k + 4 for k in range(len(cams))], int)
    # (the pseudo-inverse inside survives numpy's eigh failing: track.hybrid.eigh_sym)
    conditional_update(b.mean, b.cov, i, mean, cov, angles=angles)
    b.mean[i[angles]] = wrap(b.mean[i[angles]])


def condition(b: CliqueBelief, cam: int, model: CameraModel, obs: np.ndarray, R: np.ndarray,
              gate_d2: float, kind: str = "hybrid") -> bool:
    """Condition on camera ``cam``'s pixel ``obs`` (hybrid conditional linearisation, chi-square
    gate). False (and unchanged) when gated out as a false detection."""
    head = np.arange(OBJECT_DIM) if kind == "hybrid" else OBJ_POS
    a = np.concatenate([head, b.idx([cam])[OBJECT_DIM:]])
    res = local_update(kind, model, b.mean[a], b.cov[np.ix_(a, a)], obs, R)
    if not res.ok or res.d2 > gate_d2:
        return False
    conditional_update(b.mean, b.cov, a, res.mean, res.cov, angles=np.array([len(a) - 1]))
    b.mean[a[-1]] = wrap(b.mean[a[-1]])
    return True


def condition_known(b: CliqueBelief, model: CameraModel, obs: np.ndarray, R: np.ndarray,
                    gate_d2: float) -> bool:
    """Condition on an observation by the gauge camera (pose fixed at the origin, yaw 0)."""
    res = unscented_update(b.mean[OBJ_POS], b.cov[np.ix_(OBJ_POS, OBJ_POS)], obs, R,
                           lambda p: model.project(p, np.zeros(3)))
    if not res.ok or res.d2 > gate_d2:
        return False
    conditional_update(b.mean, b.cov, OBJ_POS, res.mean, res.cov)
    return True


def set_object(b: CliqueBelief, pos_mean: np.ndarray, pos_cov: np.ndarray) -> None:
    """The gauge camera's first observation: the object position, independent of the rest."""
    b.cov[OBJ_POS, :] = 0.0
    b.cov[:, OBJ_POS] = 0.0
    b.mean[OBJ_POS] = pos_mean
    b.cov[np.ix_(OBJ_POS, OBJ_POS)] = pos_cov


def init_camera(b: CliqueBelief, cam: int, uv_mean: np.ndarray, uv_cov: np.ndarray,
                phi_var: float) -> None:
    """A camera's first observation (ROP prior, section 4.1) in one clique that holds it. Every
    clique holding the camera does this; they agree because they agree on M."""
    init_block(b.mean, b.cov, OBJ_POS, b.idx([cam])[OBJECT_DIM:], uv_mean, uv_cov, 0.0, phi_var)


def reset_camera(b: CliqueBelief, cam: int) -> None:
    i = b.idx([cam])[OBJECT_DIM:]
    b.cov[i, :] = 0.0
    b.cov[:, i] = 0.0
    b.cov[i, i] = 1.0
    b.mean[i] = 0.0


class BKFilter:
    """Centralised BK over a :class:`JunctionTree`; the backend API of track.engine.run_filter.

    ``beliefs[k]`` is clique k's :class:`CliqueBelief`; cameras in no clique cannot be posed.
    """

    def __init__(self, models: list[CameraModel], tree: JunctionTree, pixel_std: float,
                 velocity_std: float, initial_speed_std: float = 0.5, reanchor_rop: bool = True,
                 conservative: bool = False, lags: int = 0):
        self.models = models
        self.reanchor = reanchor_rop
        self.tree = tree
        # conservative roll-up (see _bound_dropped_coupling): needs cliques that share only M
        if lags < 0:
            raise ValueError(f"lags must be >= 0, got {lags}")
        if conservative and (lags or any(tree.separator(k, l) for k, l in tree.edges)):
            raise ValueError("the conservative roll-up needs cliques that share no camera "
                             "(build_junction_tree(..., strategy='blocks')) and lags=0")
        self.conservative = conservative and len(tree.cliques) > 1
        self.lags = lags
        self.beliefs = [new_belief(c, initial_speed_std, lags) for c in tree.cliques]
        self.R = np.eye(2) * pixel_std ** 2
        self.Q = process_noise(velocity_std)
        self.holders = {c: [k for k, cl in enumerate(tree.cliques) if c in cl]
                        for c in tree.cameras()}
        self.messages = 0
        # Lazy propagation (exact): evidence enters only the clique ``_fresh``, which is then
        # consistent with all of it; other cliques catch up by messages along the tree path
        # when they are next needed, and all of them once per step (before the roll-up and the
        # per-step read-out), instead of a full sweep per observation.
        self._fresh, self._stale = 0, False
        self._parent, self._depth = [-1] * len(tree.cliques), [0] * len(tree.cliques)
        for src, dst in tree.sweep(0):
            self._parent[dst], self._depth[dst] = src, self._depth[src] + 1

    def _message(self, src: int, dst: int) -> None:
        sep = self.tree.separator(src, dst)
        m, P = marginal(self.beliefs[src], sep)
        absorb(self.beliefs[dst], sep, m, P)
        self.messages += 1

    def _distribute(self, root: int) -> None:
        """Messages along every edge away from ``root``: everyone consistent with it."""
        for src, dst in self.tree.sweep(root):
            self._message(src, dst)

    def _path(self, a: int, b: int) -> list[tuple[int, int]]:
        """Edges (from, to) of the tree path from clique a to clique b."""
        up, down = [], []
        while a != b:
            if self._depth[a] >= self._depth[b]:
                up.append((a, self._parent[a]))
                a = self._parent[a]
            else:
                down.append((self._parent[b], b))
                b = self._parent[b]
        return up + down[::-1]

    def _bring(self, k: int) -> None:
        """Make clique k consistent with all evidence so far (messages from ``_fresh``)."""
        if self._stale and k != self._fresh:
            for src, dst in self._path(self._fresh, k):
                self._message(src, dst)
            self._fresh = k

    def _sync(self) -> None:
        """Make every clique consistent with all evidence so far."""
        if self._stale:
            self._distribute(self._fresh)
            self._stale = False

    # -- engine backend API ------------------------------------------------------------------
    def set_object(self, pos_mean, pos_cov) -> None:
        self._sync()
        for b in self.beliefs:
            set_object(b, pos_mean, pos_cov)

    def predict(self) -> None:
        self._sync()
        if self.conservative:
            self._bound_dropped_coupling()
        for b in self.beliefs:
            predict(b, self.Q)

    def _bound_dropped_coupling(self) -> None:
        """Conservative roll-up (split covariance intersection on the shared part): the
        shared z-terms [L_k V L_l'] are bounded by blockdiag(D_k / w_k), sum w_k = 1, so the
        represented joint covariance dominates the exact roll-up's. w_k is proportional to the
        square root of D_k's size relative to the clique's variances (the weights minimising
        the added variance for rank-one terms). Valid when cliques share only M."""
        Ds = [dropped_coupling(b, self.Q) for b in self.beliefs]
        size = np.array([float(np.sum(np.diag(D) / np.maximum(np.diag(b.cov)[OBJECT_DIM:],
                                                               1e-30))) if D.size else 0.0
                         for D, b in zip(Ds, self.beliefs)])
        root = np.sqrt(np.maximum(size, 0.0))
        for b, D, s in zip(self.beliefs, Ds, root):
            if s > 0:
                b.cov[OBJECT_DIM:, OBJECT_DIM:] += (root.sum() / s - 1.0) * D

    def update_known(self, model, obs, gate_d2) -> bool:
        self._bring(0)
        if not condition_known(self.beliefs[0], model, obs, self.R, gate_d2):
            return False
        self._fresh, self._stale = 0, True
        return True

    def update(self, cam, obs, gate_d2) -> bool:
        if cam not in self.holders:
            return False
        k = self.holders[cam][0]
        self._bring(k)
        if not condition(self.beliefs[k], cam, self.models[cam], obs, self.R, gate_d2):
            return False
        self._fresh, self._stale = k, True
        if self.reanchor:
            # Every clique holding the camera is brought to the same (M, C) marginal (they
            # form a subtree around k), so each re-anchors its copy identically
            # (track.rop.reanchor) and the copies stay consistent.
            for kk in self.holders[cam]:
                for src, dst in self._path(k, kk):
                    self._message(src, dst)
            for kk in self.holders[cam]:
                b = self.beliefs[kk]
                reanchor(b.mean, b.cov, OBJ_POS, b.idx([cam])[OBJECT_DIM:])
        return True

    def init_camera(self, cam, uv_mean, uv_cov, phi_var) -> None:
        self._sync()
        for k in self.holders.get(cam, []):
            init_camera(self.beliefs[k], cam, uv_mean, uv_cov, phi_var)

    def inflate(self, factor: float) -> None:
        for b in self.beliefs:
            b.cov *= factor

    def relinearise(self, state, posed: list[int]) -> None:
        """Every clique's Gaussian from the MAP's (track.relinearise.rebuild per clique)."""
        self._sync()
        for b in self.beliefs:
            rebuild(b.mean, b.cov, [c for c in b.cams if c in posed],
                    lambda c, b=b: b.idx([c])[OBJECT_DIM:], state, b.lag_idx())

    def reset_camera(self, cam) -> None:
        self._sync()
        for k in self.holders.get(cam, []):
            reset_camera(self.beliefs[k], cam)

    def object_mean(self) -> np.ndarray:
        self._sync()
        return self.beliefs[0].mean[:OBJECT_DIM].copy()

    def camera_block(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        self._sync()
        b = self.beliefs[self.holders[cam][0]]
        i = b.idx([cam])[OBJECT_DIM:]
        return b.mean[i].copy(), b.cov[np.ix_(i, i)].copy()

    def camera_absolute(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        return to_absolute_gaussian(*self.camera_block(cam))
