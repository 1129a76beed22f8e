"""The Boyen-Koller filter over a junction tree of camera cliques (paper section 6).

The belief state is one Gaussian per clique over (M, C_i for i in the clique) (eq. 11); the
joint it stands for is the product of clique marginals over the product of separator marginals.
Per time step:

* **estimation** (eq. 12): an observation by camera i conditions i's home clique with hybrid
  conditional linearisation (the local problem p(M, C_i) is inside it), then the change flows
  out along the tree: each clique sends its new separator marginal to its neighbour, which
  replaces its own separator marginal keeping p(rest | separator) (:func:`absorb`). That is
  exact inference on the tree-structured joint, O(number of cliques) per observation;
* **prediction + roll-up** (eq. 13): every clique independently multiplies in the motion model
  and marginalises the old object state (:func:`predict`). This step is where BK approximates:
  M couples all cliques, and dropping that coupling keeps the state linear in the cameras.

The per-clique functions take and return plain numpy arrays (a :class:`CliqueBelief` is three
arrays and a list of ints), so the distributed filter can ship them as messages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from track.hybrid import unscented_update
from track.junction_tree import JunctionTree
from track.kf import conditional_update, local_update
from track.motion import OBJECT_DIM, predict_gaussian, process_noise
from track.observation import CameraModel
from track.rop import ROP_DIM, init_block, to_absolute_gaussian, wrap

__all__ = [
    "BKFilter", "CliqueBelief", "absorb", "condition", "condition_known", "init_camera",
    "marginal", "new_belief", "predict", "reset_camera", "set_object",
]

OBJ_POS = np.array([0, 1])


@dataclass
class CliqueBelief:
    """Gaussian over (M (4), then a 5-vector ROP block per camera in ``cams`` order)."""

    cams: list[int]
    mean: np.ndarray          # (4 + 5k,)
    cov: np.ndarray           # (4 + 5k, 4 + 5k)

    def idx(self, cams) -> np.ndarray:
        """State indices of M followed by the blocks of ``cams`` (all members of this clique)."""
        out = [np.arange(OBJECT_DIM)]
        for c in cams:
            s = OBJECT_DIM + ROP_DIM * self.cams.index(c)
            out.append(np.arange(s, s + ROP_DIM))
        return np.concatenate(out)

    def to_json(self) -> dict:
        return {"cams": list(self.cams), "mean": self.mean.tolist(), "cov": self.cov.tolist()}


def new_belief(cams, initial_speed_std: float = 0.5) -> CliqueBelief:
    """A flat prior: every block independent, unit variance, velocity std as given."""
    d = OBJECT_DIM + ROP_DIM * len(cams)
    cov = np.eye(d)
    cov[2:4, 2:4] *= initial_speed_std ** 2
    return CliqueBelief(list(cams), np.zeros(d), cov)


def predict(b: CliqueBelief, Q: np.ndarray) -> None:
    """Eq. 13 on one clique, in place: M_{t+1} = F M_t + noise, M_t marginalised."""
    predict_gaussian(b.mean, b.cov, Q)


def marginal(b: CliqueBelief, cams) -> tuple[np.ndarray, np.ndarray]:
    """Marginal over M and the given cameras' blocks: mean (4+5k,), cov."""
    i = b.idx(cams)
    return b.mean[i].copy(), b.cov[np.ix_(i, i)].copy()


def absorb(b: CliqueBelief, cams, mean: np.ndarray, cov: np.ndarray) -> None:
    """Receive a neighbour's separator marginal over (M, cams): replace ours, keep the rest's
    conditional (the junction-tree message update p'(C) = p(C) p'(S) / p(S)). In place."""
    i = b.idx(cams)
    angles = np.array([OBJECT_DIM + ROP_DIM * k + 4 for k in range(len(cams))], int)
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
                 velocity_std: float, initial_speed_std: float = 0.5):
        self.models = models
        self.tree = tree
        self.beliefs = [new_belief(c, initial_speed_std) for c in tree.cliques]
        self.R = np.eye(2) * pixel_std ** 2
        self.Q = process_noise(velocity_std)
        self.holders = {c: [k for k, cl in enumerate(tree.cliques) if c in cl]
                        for c in tree.cameras()}
        self.messages = 0

    def _distribute(self, root: int) -> None:
        for src, dst in self.tree.sweep(root):
            sep = self.tree.separator(src, dst)
            m, P = marginal(self.beliefs[src], sep)
            absorb(self.beliefs[dst], sep, m, P)
            self.messages += 1

    # -- engine backend API ------------------------------------------------------------------
    def set_object(self, pos_mean, pos_cov) -> None:
        for b in self.beliefs:
            set_object(b, pos_mean, pos_cov)

    def predict(self) -> None:
        for b in self.beliefs:
            predict(b, self.Q)

    def update_known(self, model, obs, gate_d2) -> bool:
        if not condition_known(self.beliefs[0], model, obs, self.R, gate_d2):
            return False
        self._distribute(0)
        return True

    def update(self, cam, obs, gate_d2) -> bool:
        if cam not in self.holders:
            return False
        k = self.holders[cam][0]
        if not condition(self.beliefs[k], cam, self.models[cam], obs, self.R, gate_d2):
            return False
        self._distribute(k)
        return True

    def init_camera(self, cam, uv_mean, uv_cov, phi_var) -> None:
        for k in self.holders.get(cam, []):
            init_camera(self.beliefs[k], cam, uv_mean, uv_cov, phi_var)

    def reset_camera(self, cam) -> None:
        for k in self.holders.get(cam, []):
            reset_camera(self.beliefs[k], cam)

    def object_mean(self) -> np.ndarray:
        return self.beliefs[0].mean[:OBJECT_DIM].copy()

    def camera_block(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        b = self.beliefs[self.holders[cam][0]]
        i = b.idx([cam])[OBJECT_DIM:]
        return b.mean[i].copy(), b.cov[np.ix_(i, i)].copy()

    def camera_absolute(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        return to_absolute_gaussian(*self.camera_block(cam))
