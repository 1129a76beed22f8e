"""Re-linearising the past at a loop closure: the filter's Gaussian rebuilt from the MAP so far.

An online Gaussian filter linearises each observation once, at the estimate of its time. Along
a chain of cameras that the object crosses one at a time, each camera's yaw rests on the ones
before it; when the object comes back to a camera it saw long ago (a loop closure) the chain
may have turned by tens of degrees, and the joint Gaussian holds the chain's positions as
linear functions of yaws linearised where they were wrong. One linear update cannot bend such
a chain back (the EKF-SLAM loop-closure problem; measured on the overhead grid,
docs/benchmarks/slat.md): the revisited camera's pixels fail the gate, or pull the chain into
a wrong shape.

So when the engine sees that inconsistency, it solves the MAP problem of everything observed
so far (:func:`track.batch.solve_window`, started from the filter's own trajectory and poses)
and replaces the filter's Gaussian by the Laplace approximation at that optimum
(:func:`laplace_state`): the current object state, every settled camera's pose and, for BK,
the past positions, with their joint covariance from the inverse Gauss-Newton information (the
rest of the trajectory marginalised). Between closures the filter is the plain online one.

A camera whose yaw is still wide (a ring after one observation, Fig. 4b) has no useful
Gaussian in (x, y, yaw), so it stays out of the MAP and keeps its ROP block's conditional on
the object state (:func:`rebuild`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from drivers.errors import SolverError
from track.batch import Observations, solve_window
from track.hybrid import psd_pinv
from track.motion import OBJECT_DIM
from track.observation import CameraModel
from track.rop import ROP_DIM, rop_to_absolute, wrap

__all__ = ["SETTLED_PHI_STD_RAD", "LaplaceState", "LoopClosures", "laplace_state", "rebuild"]

log = logging.getLogger(__name__)

# A camera joins the MAP once its yaw sd is below this (the ROP re-anchoring threshold,
# track.rop.reanchor): a wider yaw is a ring or an arc, which (x, y, yaw) cannot hold.
SETTLED_PHI_STD_RAD = 0.35


@dataclass
class LaplaceState:
    """The MAP's Gaussian over (object (x, y, vx, vy) (4), then (x, y, yaw) per camera of
    ``cams``, then the object's position 1..``lags`` steps ago, newest first).

    mean (4 + 3k + 2 lags,), cov (same, same); ``used`` (N,) the rows of the MAP;
    ``positions`` (steps, 2) its object positions from t0 to the current step."""

    cams: list[int]
    mean: np.ndarray
    cov: np.ndarray
    lags: int
    used: np.ndarray
    positions: np.ndarray | None = None

    def camera(self, cam: int) -> np.ndarray:
        """(3,) indices of a camera's (x, y, yaw)."""
        k = OBJECT_DIM + 3 * self.cams.index(cam)
        return np.arange(k, k + 3)

    def lag_index(self) -> np.ndarray:
        """(2 lags,) indices of the past positions."""
        n = self.mean.size
        return np.arange(n - 2 * self.lags, n)


def laplace_state(obs: Observations, models: list[CameraModel], used: np.ndarray, step: int,
                  t0: int, gauge: int, positions: np.ndarray, cams: list[int],
                  poses: np.ndarray, lags: int = 0, eligible: np.ndarray | None = None,
                  gate_prob: float = 0.999) -> LaplaceState | None:
    """The MAP of steps t0..step and its Laplace approximation at the current step.

    Parameters
    ----------
    used : (N,) bool
        Rows the filter has accepted so far (rows after the current one must be False).
    positions : (step - t0 + 1, 2)
        The filter's object positions, the MAP's start.
    cams, poses : list of k camera indices (not the gauge), (k, 3) their (x, y, yaw) start.
    eligible : (N,) bool
        Rows the MAP may re-admit at its gate (default: every row up to the last used one).

    Returns None when the window is too short to give the velocity and the lags.
    """
    if step - t0 < max(lags, 1) + 1:
        return None
    x0 = np.concatenate([np.asarray(positions, float).ravel(), np.asarray(poses, float).ravel()])
    if eligible is None:
        eligible = np.arange(len(used)) <= np.flatnonzero(used).max()
    w = solve_window(obs, models, used, x0, t0, step, list(cams), gauge, eligible,
                     gate_prob=gate_prob)
    now, before = w.position_index(step), w.position_index(step - 1)
    past = [w.position_index(step - k) for k in range(2, lags + 1)]
    idx = np.concatenate([now, before, *[w.camera_index(c) for c in cams], *past])
    mu, P = w.x[idx], w.cov(idx)
    # v_step = p_step - p_{step-1} + e (eq. 1 written on positions, as the MAP has it): the
    # state is a linear map of the MAP's variables plus one step's velocity noise
    k3 = 3 * len(cams)
    A = np.zeros((OBJECT_DIM + k3 + 2 * lags, idx.size))
    A[0:2, 0:2] = np.eye(2)
    A[2:4, 0:2], A[2:4, 2:4] = np.eye(2), -np.eye(2)
    A[4:4 + k3, 4:4 + k3] = np.eye(k3)
    if lags:
        A[4 + k3:6 + k3, 2:4] = np.eye(2)                      # 1 step ago
        A[6 + k3:, 4 + k3:] = np.eye(2 * (lags - 1))           # 2..lags steps ago
    mean = A @ mu
    cov = A @ P @ A.T
    cov[2:4, 2:4] += np.eye(2) * obs.velocity_noise_std ** 2
    for c in range(len(cams)):
        mean[OBJECT_DIM + 3 * c + 2] = wrap(mean[OBJECT_DIM + 3 * c + 2])
    return LaplaceState(list(cams), mean, 0.5 * (cov + cov.T), lags, w.used,
                        w.x[:2 * w.T].reshape(w.T, 2))


def rebuild(mean: np.ndarray, cov: np.ndarray, cams: list[int], block_index, state: LaplaceState,
            lag_index: np.ndarray | None = None) -> None:
    """Replace a filter Gaussian (object first, ROP blocks) by ``state``, in place.

    Settled cameras (in ``state.cams``) get the block (x, y, 0, 0, yaw): anchored at the camera
    itself, a linear (exact) image of the MAP's pose. Every other posed camera in ``cams``
    keeps its conditional given the object state, p(block | M) from the filter, with M now
    from the MAP (its correlations with the settled cameras run through M). ``block_index(c)``
    gives camera c's 5 indices; ``lag_index`` the filter's past positions (BK), which must
    match ``state.lags``.
    """
    obj = np.arange(OBJECT_DIM)
    young = [c for c in cams if c not in state.cams]
    yi = np.concatenate([block_index(c) for c in young]) if young else np.zeros(0, int)
    # the filter's p(young | M): y = mu_y + K (M - mu_M) + e, Cov(e) = S
    K = cov[np.ix_(yi, obj)] @ psd_pinv(cov[np.ix_(obj, obj)])
    S = cov[np.ix_(yi, yi)] - K @ cov[np.ix_(obj, yi)]
    mu_y = mean[yi] + K @ (state.mean[:OBJECT_DIM] - mean[obj])
    # the new joint over (object, settled blocks, past positions) is a linear map of state
    settled = [c for c in cams if c in state.cams]
    rows = [obj] + [block_index(c) for c in settled]
    if state.lags:
        rows.append(np.asarray(lag_index))
    dst = np.concatenate(rows)
    B = np.zeros((dst.size, state.mean.size))
    B[:OBJECT_DIM, :OBJECT_DIM] = np.eye(OBJECT_DIM)
    r = OBJECT_DIM
    for c in settled:
        k = state.camera(c)
        B[r, k[0]] = B[r + 1, k[1]] = B[r + 4, k[2]] = 1.0   # (x, y, u = 0, v = 0, yaw)
        r += ROP_DIM
    if state.lags:
        B[r:, state.lag_index()] = np.eye(2 * state.lags)
    m_new = B @ state.mean
    P_new = B @ state.cov @ B.T
    cov[dst, :] = 0.0
    cov[:, dst] = 0.0
    cov[yi, :] = 0.0
    cov[:, yi] = 0.0
    mean[dst] = m_new
    cov[np.ix_(dst, dst)] = P_new
    if yi.size:
        # Cov(y, z) = K Cov(M, z) for z in the new joint; Cov(y, y) = K P_MM K' + S
        C_yz = K @ P_new[:OBJECT_DIM]
        mean[yi] = mu_y
        cov[np.ix_(yi, dst)] = C_yz
        cov[np.ix_(dst, yi)] = C_yz.T
        cov[np.ix_(yi, yi)] = K @ P_new[:OBJECT_DIM, :OBJECT_DIM] @ K.T + S


class LoopClosures:
    """When to re-linearise an online filter's past, and doing it (the engine's helper).

    The triggers (at most once per ``every`` steps; 0.1 and 10 are iSAM2's defaults):

    * :meth:`check_moved`, once per step: a settled camera has moved more than ``shift``
      (metres, or radians of yaw) since its own last observation or the last
      re-linearisation. Its rows were linearised at a pose it has left, moved by evidence
      elsewhere, which is what a loop closure does to a chain;
    * :meth:`relinearise` called by the engine when a settled camera's (or the gauge's) pixels
      fail the gate twice in a row, with those rows as the ``closure``; forced past the
      cool-down when the run of rejections has grown to a reset or fading memory (a closure
      held back then cost the grid, seed 1, noise draw 1001, a reset chain and 16.9 m).

    ``backend`` is the engine's filter (track.engine.Backend); ``steps`` lists what ran as
    (step, cause).
    """

    def __init__(self, obs: Observations, models: list[CameraModel], backend, gauge: int,
                 t0: int, every: int = 10, shift: float = 0.1):
        self.obs, self.models, self.backend = obs, models, backend
        self.gauge, self.t0, self.every, self.shift = gauge, t0, every, shift
        self.steps: list[tuple[int, str]] = []
        self._last = -10 ** 9
        # a settled camera's pose where its rows were linearised
        self._ref = np.full((len(models), 3), np.nan)
        self._settled = np.zeros(len(models), bool)

    def settled(self, c: int) -> bool:
        """A camera whose yaw has been narrow enough for the MAP's (x, y, yaw) since it last
        started or the last re-linearisation. It stays settled when fading memory widens it
        again: its rows still fix its pose, and out of the MAP it would keep a stale
        conditional until seen again (the grid, seed 1, noise draw 1001, before the forced
        re-linearisation: 16.9 m). A re-linearisation judges it again by the MAP's
        covariance (the mixed room, seed 2: the MAP of a 6-step window leaves a camera's yaw
        at 217 degrees sd; kept in later MAPs it took the KF to 6.1 m)."""
        if not self._settled[c]:
            _, P = self.backend.camera_block(c)
            self._settled[c] = P.shape[0] == ROP_DIM and P[4, 4] <= SETTLED_PHI_STD_RAD ** 2
        return bool(self._settled[c])

    def forget(self, c: int) -> None:
        """Camera c starts again (a false start or a wrong mode): it has to settle anew."""
        self._settled[c] = False
        self._ref[c] = np.nan

    def observed(self, c: int) -> None:
        """Camera c's new row was linearised where it is now."""
        self._ref[c] = np.nan

    def check_moved(self, step: int, r: int, accepted: np.ndarray, initialised: np.ndarray,
                    traj: np.ndarray) -> bool:
        """End of a step whose last row is r: re-linearise if a settled camera has moved."""
        if step - self._last < self.every:
            return False
        pose = np.full(self._ref.shape, np.nan)
        for c in np.flatnonzero(initialised):
            if c != self.gauge and self.settled(int(c)):
                pose[c] = rop_to_absolute(self.backend.camera_block(int(c))[0])
        moved = (np.linalg.norm(pose[:, :2] - self._ref[:, :2], axis=1) > self.shift) | (
            np.abs(wrap(pose[:, 2] - self._ref[:, 2])) > self.shift)
        if np.any(moved[np.isfinite(self._ref[:, 0]) & np.isfinite(pose[:, 0])]):
            return self.relinearise(step, r, [], "moved", accepted, initialised, traj)
        self._ref[:] = np.where(np.isnan(self._ref), pose, self._ref)
        return False

    def relinearise(self, step: int, r: int, closure: list[int], cause: str,
                    accepted: np.ndarray, initialised: np.ndarray, traj: np.ndarray,
                    force: bool = False) -> bool:
        """The MAP of rows 0..r replaces the backend's Gaussian, in place; True if it ran.
        ``force`` runs it within the cool-down.

        ``accepted`` (N,) takes the MAP's gate for the settled cameras' and the gauge's rows,
        ``traj`` (T, 4) the MAP's positions up to this step. The MAP starts from the accepted
        rows and the ``closure`` rows (which the filter's gate refused: without them the MAP
        would only re-solve the drifted chain, and its own gate would refuse them at that
        optimum too)."""
        if not force and step - self._last < self.every:
            return False
        self._last = step
        b, t0 = self.backend, self.t0
        posed = [int(c) for c in np.flatnonzero(initialised) if c != self.gauge]
        settled = [c for c in posed if self.settled(c)]
        poses = np.array([b.camera_absolute(c)[0] for c in settled]).reshape(-1, 3)
        positions = traj[t0:step + 1, :2].copy()
        positions[-1] = b.object_mean()[:2]
        upto = np.arange(self.obs.t.size) <= r
        mine = np.isin(self.obs.cam, [*settled, self.gauge])
        start = accepted.copy()
        start[closure] = True
        try:
            state = laplace_state(self.obs, self.models, start & upto & mine, step, t0,
                                  self.gauge, positions, settled, poses,
                                  lags=getattr(b, "lags", 0), eligible=upto & mine)
        except SolverError as exc:
            # a MAP that diverges leaves the filter's own Gaussian in place: the online
            # estimate is never worse for having tried
            log.warning("step %d: re-linearisation skipped (%s)", step, exc)
            return False
        if state is None or not (np.all(np.isfinite(state.mean))
                                 and np.all(np.isfinite(state.cov))):
            return False
        b.relinearise(state, posed)
        accepted[upto & mine] = state.used[upto & mine]
        # the past as the MAP has it (the read-out trajectory, and a better start next time)
        traj[t0:step, :2] = state.positions[:-1]
        traj[t0:step, 2:] = np.diff(state.positions, axis=0)   # eq. 1: p_{t+1} = p_t + v_t
        self.steps.append((step, cause))
        self._ref[:] = np.nan
        # the MAP's own covariance decides afresh: a camera its rows do not yet fix (a short
        # window) is young again
        self._settled[:] = False
        return True
