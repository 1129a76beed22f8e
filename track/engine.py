"""The online SLAT loop shared by the joint KF and the BK filter.

For each time step: predict + roll up (eqs. 6-7), then condition on that step's observations
(eq. 5), one at a time. The camera of the first usable observation becomes the gauge (paper
section 3: at the origin with yaw 0, a point mass), so it carries no state: its observations
condition the object only. A camera's first observation sets its ROP prior (eq. 10); later ones
go through hybrid conditional linearisation and the chi-square gate.

False first detections cannot be gated (nothing predicts them), so a camera whose first two
observations after its initialisation are both rejected is re-initialised from the newest one:
a genuine track agrees with itself, a false start does not. A start that no observation of
the same camera follows within ``confirm_steps`` steps is not trusted either: a genuine track
gives rows in consecutive steps, while an isolated false detection would otherwise anchor the
camera on a ring about a wrong object position that a much later track can fit in a wrong
pose (the mixed room, seed 1: 5.4 m); the camera starts again from its next row. Likewise a
camera whose last ``reset_after`` observations were all rejected has locked onto a wrong mode
(a single Gaussian cannot hold the two-fold ambiguity of a camera that sees the object far
away, end-on) and is re-initialised from the newest observation; the rejections must come
close together (each within ``confirm_steps`` of the last), or a few isolated false detections
scattered over a long walk would throw a good pose away for a false one.

The gauge camera gets the same two tests, with other answers: a false first detection of the
gauge places the object again from its next observation; a gauge whose observations keep
failing the gate (``reset_after`` in a row) means the filter has grown over-confident, e.g. a
loop closing on accumulated drift, so the whole covariance is inflated (fading memory, by
``inflation`` at most ``max_inflations`` times) until the gauge's pixel passes, and the loop
closes instead of the map drifting free of its gauge.

With ``relinearise_velocity_std`` given, a loop closure first re-linearises the past
(track.relinearise.LoopClosures): when a settled camera or the gauge fails the gate twice in a
row, and when a settled camera has moved away from where its rows were linearised. Fading
memory and resets then only act when that does not help: a run of rejections that has grown
to one is re-linearised first even within the re-linearisation's cool-down.

:class:`OnlineFilter` is the loop one step at a time, for a live run that feeds detections as
frames arrive and reads the poses between steps; :func:`run_filter` drives it over a recorded
scenario's rows.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from drivers.errors import SolverError
from track.batch import Observations
from track.hybrid import inverse_projection_uv
from track.observation import CameraModel
from track.relinearise import LoopClosures
from track.rop import uniform_phi_var

__all__ = ["Backend", "FilterRun", "OnlineFilter", "run_filter"]

# phi after a first observation: the moment of a uniform mixture over this many phi_j (eq. 10)
N_PHI_INIT = 360


class Backend(Protocol):
    def set_object(self, pos_mean: np.ndarray, pos_cov: np.ndarray) -> None: ...
    def predict(self) -> None: ...
    def update_known(self, model: CameraModel, obs: np.ndarray, gate_d2: float) -> bool: ...
    def update(self, cam: int, obs: np.ndarray, gate_d2: float) -> bool: ...
    def init_camera(self, cam: int, uv_mean: np.ndarray, uv_cov: np.ndarray,
                    phi_var: float) -> None: ...
    def reset_camera(self, cam: int) -> None: ...
    def inflate(self, factor: float) -> None: ...
    def relinearise(self, state, posed: list[int]) -> None: ...
    def object_mean(self) -> np.ndarray: ...
    def camera_absolute(self, cam: int) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class FilterRun:
    """What a filter run leaves behind (gauge frame)."""

    gauge: int                         # camera index fixed at the origin, yaw 0
    first_step: int
    trajectory: np.ndarray             # (T, 4) filtered object state per step (up to the last
                                       # re-linearisation: the MAP's positions)
    accepted: np.ndarray               # (N,) bool per observation row: used by the filter
    initialised: np.ndarray            # (C,) bool: camera has a pose estimate
    step_time_s: np.ndarray            # (T,) wall time of each step's predict + updates
    backend: object = None
    reinitialised: list[int] = field(default_factory=list)
    inflations: int = 0                # fading-memory inflations forced by the gauge
    # re-linearisations: (step, cause), cause "gate" (a settled camera's rows failed the gate),
    # "gauge" (the gauge's did) or "moved" (a settled camera left its linearisation point)
    relinearised: list[tuple[int, str]] = field(default_factory=list)

    def poses(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Camera index -> ((x, y, yaw), cov (3, 3)) for every posed camera."""
        return _poses(self.initialised, self.gauge, self.backend)


class OnlineFilter:
    """The online loop, one time step at a time (what a live run feeds as frames arrive).

    ``step(cam, uv)`` takes one step's detections (camera indices (n,), pixels (n, 2)); the
    first step is step 0. :meth:`poses` reads the current estimate at any time, :meth:`result`
    what :func:`run_filter` returns. The parameters are :func:`run_filter`'s. Read-outs between
    steps: ``gauge`` (-1 until a row meets the object's plane), ``t0``, ``steps``, ``rows``,
    ``initialised``, ``inflations``, :attr:`accepted`, :attr:`trajectory`,
    :meth:`observations`; the rest is the loop's bookkeeping.
    """

    def __init__(self, models: list[CameraModel], backend: Backend, pixel_std: float,
                 gate_prob: float = 0.999, reset_after: int = 4, inflation: float = 4.0,
                 max_inflations: int = 4, confirm_steps: int = 5,
                 relinearise_velocity_std: float | None = None,
                 relinearise_every: int = 10, relinearise_shift: float = 0.1):
        self.models, self.backend, self.pixel_std = models, backend, pixel_std
        self.gate_d2 = float(-2.0 * np.log1p(-gate_prob))  # chi-square, 2 dof, gate_prob
        self.reset_after, self.inflation = reset_after, inflation
        self.max_inflations, self.confirm_steps = max_inflations, confirm_steps
        self._relin = (relinearise_velocity_std, relinearise_every, relinearise_shift)
        self._phi_var = uniform_phi_var(N_PHI_INIT)
        C = len(models)
        self.steps = 0                      # steps taken
        self.rows = 0                       # observation rows taken
        self._t = np.zeros(64, np.int64)
        self._cam = np.zeros(64, np.int64)
        self._uv = np.zeros((64, 2))
        self._accepted = np.zeros(64, bool)
        self._traj = np.full((64, 4), np.nan)
        self._times = np.zeros(64)
        self.initialised = np.zeros(C, bool)
        self._good_since_init = np.zeros(C, int)
        self._bad_since_init = np.zeros(C, int)
        self._bad_run = np.zeros(C, int)
        self._rows_since_init: list[list[int]] = [[] for _ in range(C)]
        self._init_step = np.zeros(C, int)
        self._last_bad_step = np.full(C, -10 ** 9)
        self._reinit: list[int] = []
        self._gauge_rows: list[int] = []     # accepted rows of the gauge camera
        self._gauge_bad = self.inflations = 0
        self._bad_rows: list[list[int]] = [[] for _ in range(C)]  # current rejection runs
        self._gauge_bad_rows: list[int] = []
        self.gauge, self.t0, self._start = -1, -1, 0
        self.closures: LoopClosures | None = None
        self._firsts: list[int] = []

    # -- the growing record ---------------------------------------------------------------
    @property
    def accepted(self) -> np.ndarray:
        """(rows,) bool: the rows the filter used (a view: the filter may still change it)."""
        return self._accepted[:self.rows]

    @property
    def trajectory(self) -> np.ndarray:
        """(steps, 4) the object's filtered state per step (NaN before the gauge saw it)."""
        return self._traj[:self.steps]

    def _append(self, step: int, cam: np.ndarray, uv: np.ndarray) -> range:
        n = len(cam)
        need = self.rows + n
        if need > self._t.size:
            cap = max(need, 2 * self._t.size)
            self._t, self._cam = _grow(self._t, cap), _grow(self._cam, cap)
            self._uv, self._accepted = _grow(self._uv, cap), _grow(self._accepted, cap)
        if step >= self._traj.shape[0]:
            self._traj = _grow(self._traj, 2 * self._traj.shape[0], np.nan)
            self._times = _grow(self._times, 2 * self._times.size)
        self._t[self.rows:need] = step
        self._cam[self.rows:need] = cam
        self._uv[self.rows:need] = uv
        self._accepted[self.rows:need] = False
        r0, self.rows = self.rows, need
        if self.closures is not None:
            self.closures.obs = self.observations()
        return range(r0, need)

    def observations(self) -> Observations:
        """The rows taken so far (views: copy them to keep them past the next step)."""
        n = self.rows
        return Observations(self._t[:n], self._cam[:n], self._uv[:n], self.pixel_std,
                            self._relin[0])

    # -- one step ---------------------------------------------------------------------------
    def step(self, cam, uv) -> None:
        """Take the next time step's detections: cam (n,) camera indices, uv (n, 2) pixels."""
        cam = np.asarray(cam, np.int64).reshape(-1)
        uv = np.asarray(uv, float).reshape(-1, 2)
        if cam.size != uv.shape[0]:
            raise ValueError(f"step {self.steps}: {cam.size} cameras for {uv.shape[0]} pixels")
        if cam.size and (cam.min() < 0 or cam.max() >= len(self.models)):
            raise ValueError(f"step {self.steps}: camera index out of 0..{len(self.models) - 1}")
        if not np.all(np.isfinite(uv)):
            raise ValueError(f"step {self.steps}: non-finite pixel for camera "
                             f"{int(cam[~np.all(np.isfinite(uv), axis=1)][0])}")
        step = self.steps
        rows = self._append(step, cam, uv)
        self.steps += 1
        if self.gauge < 0 and not self._find_gauge(step, rows):
            return
        tic = time.perf_counter()
        if step > self.t0:
            self.backend.predict()
        self._firsts = []
        for r in rows:
            if r < self._start:
                continue
            c = int(self._cam[r])
            if c == self.gauge:
                self._gauge_row(step, r)
            elif not self.initialised[c]:
                self._firsts.append(r)
            else:
                self._camera_row(step, r)
        # first observations last: they copy the object's (already conditioned) position
        for r in self._firsts:
            self._first_row(step, r)
        cl = self.closures
        if cl is not None and cl.check_moved(step, self.rows - 1, self.accepted,
                                             self.initialised, self.trajectory):
            self._bad_run[:] = 0
            self._gauge_bad = 0
        self._traj[step] = self.backend.object_mean()
        self._times[step] = time.perf_counter() - tic

    def _find_gauge(self, step: int, rows: range) -> bool:
        """The gauge: the camera of the first row whose ray meets the object plane."""
        for r in rows:
            _, ok = self.models[self._cam[r]].ground_offset(self._uv[r][None])
            if ok[0]:
                self.gauge, self.t0, self._start = int(self._cam[r]), step, r
                vel_std, every, shift = self._relin
                if vel_std is not None:
                    self.closures = LoopClosures(self.observations(), self.models,
                                                 self.backend, self.gauge, step, every, shift)
                return True
        return False

    def _relinearise(self, step: int, r: int, run: list[int], cause: str, force: bool) -> bool:
        """Re-linearise at row r with the rejection run ``run`` (the closure); True if it
        ran, and then every rejection run starts afresh. ``force``: past the cool-down, for
        a run about to end in a reset or fading memory, which lose what the MAP keeps; if
        the MAP refuses row r too, its run is kept and the reset or fading memory goes on."""
        if self.closures is None or not self.closures.relinearise(
                step, r, run, cause, self.accepted, self.initialised, self.trajectory, force):
            return False
        c = int(self._cam[r])
        held = (self._bad_run[c], self._gauge_bad) if force and not self._accepted[r] else (0, 0)
        self._bad_run[:] = 0
        self._bad_run[c], self._gauge_bad = held
        return True

    def _restart(self, c: int, r: int) -> None:
        """Camera c starts again from row r, with this step's first observations."""
        self.backend.reset_camera(c)
        self.initialised[c] = False
        self._reinit.append(c)
        self._firsts.append(r)
        if self.closures is not None:
            self.closures.forget(c)

    def _gauge_row(self, step: int, r: int) -> None:
        b, c, o, acc = self.backend, int(self._cam[r]), self._uv[r], self._accepted
        if not self.initialised[c]:
            _place_object(b, self.models[c], o, self.pixel_std)
            self.initialised[c] = acc[r] = True
            self._gauge_rows = [r]
            return
        acc[r] = b.update_known(self.models[c], o, self.gate_d2)
        if acc[r]:
            self._gauge_rows.append(r)
            self._gauge_bad = 0
            return
        self._gauge_bad += 1
        self._gauge_bad_rows = (self._gauge_bad_rows if self._gauge_bad > 1 else []) + [r]
        if (self._gauge_bad >= 2 and len(self._gauge_rows) > 1
                and self._relinearise(step, r, self._gauge_bad_rows, "gauge",
                                      self._gauge_bad >= self.reset_after)
                and acc[r]):
            self._gauge_rows.append(r)
            return
        if len(self._gauge_rows) == 1 and self._gauge_bad >= 2:
            # the gauge's first detection was false: place the object again from this one
            # (cameras started from the false position fail their own gate and restart by the
            # rule above)
            acc[self._gauge_rows[0]] = False
            _place_object(b, self.models[c], o, self.pixel_std)
            acc[r] = True
            self._gauge_rows, self._gauge_bad = [r], 0
        elif self._gauge_bad >= self.reset_after:
            # the gauge cannot be wrong for this long: the filter is over-confident (a loop
            # closing on drift). Inflate the whole covariance (fading memory) until the
            # gauge's pixel passes the gate, instead of losing the gauge.
            for _ in range(self.max_inflations):
                b.inflate(self.inflation)
                self.inflations += 1
                if b.update_known(self.models[c], o, self.gate_d2):
                    acc[r] = True
                    self._gauge_rows.append(r)
                    break
            self._gauge_bad = 0

    def _camera_row(self, step: int, r: int) -> None:
        c, acc = int(self._cam[r]), self._accepted
        if self._good_since_init[c] == 0 and step - self._init_step[c] > self.confirm_steps:
            acc[self._rows_since_init[c]] = False      # an unconfirmed start (see above)
            self._restart(c, r)
            return
        ok = self.backend.update(c, self._uv[r], self.gate_d2)
        acc[r] = ok
        if ok:
            if self.closures is not None:
                self.closures.observed(c)
            self._rows_since_init[c].append(r)
            self._good_since_init[c] += 1
            self._bad_run[c] = 0
            return
        self._bad_since_init[c] += 1
        # rejections count as a run only while they come close together: isolated false
        # detections scattered over the walk are no sign of a wrong mode
        if step - self._last_bad_step[c] > self.confirm_steps:
            self._bad_run[c] = 0
        self._bad_run[c] += 1
        self._bad_rows[c] = (self._bad_rows[c] if self._bad_run[c] > 1 else []) + [r]
        self._last_bad_step[c] = step
        if (self._bad_run[c] >= 2 and self._good_since_init[c] > 0 and self.closures is not None
                and self.closures.settled(c)
                and self._relinearise(step, r, self._bad_rows[c], "gate",
                                      self._bad_run[c] >= self.reset_after)
                and acc[r]):
            self._rows_since_init[c].append(r)
            self._good_since_init[c] += 1
            return
        if ((self._good_since_init[c] == 0 and self._bad_since_init[c] >= 2)
                or self._bad_run[c] >= self.reset_after):
            if self._good_since_init[c] == 0:
                # a false start: its first detection is not evidence
                acc[self._rows_since_init[c]] = False
            self._restart(c, r)

    def _first_row(self, step: int, r: int) -> None:
        c = int(self._cam[r])
        if self.initialised[c]:
            self._accepted[r] = self.backend.update(c, self._uv[r], self.gate_d2)
            return
        uvm = inverse_projection_uv(self.models[c], self._uv[r], self.pixel_std)
        if uvm is None:
            return
        self.backend.init_camera(c, uvm[0], uvm[1], self._phi_var)
        self.initialised[c] = self._accepted[r] = True
        self._good_since_init[c] = self._bad_since_init[c] = self._bad_run[c] = 0
        self._rows_since_init[c] = [r]
        self._init_step[c] = step

    # -- read-out ---------------------------------------------------------------------------
    def poses(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Camera index -> ((x, y, yaw), cov (3, 3)) for every posed camera, now."""
        return _poses(self.initialised, self.gauge, self.backend)

    def result(self) -> FilterRun:
        """The run so far (the trajectory before the gauge's first step is that step's)."""
        if self.gauge < 0:
            raise SolverError("no observation meets the object's plane: nothing to localise")
        traj = self._traj[:self.steps].copy()
        traj[:self.t0] = traj[self.t0]
        if not np.all(np.isfinite(traj)):
            raise SolverError("the filter diverged (non-finite object estimate)")
        return FilterRun(self.gauge, self.t0, traj, self.accepted.copy(),
                         self.initialised.copy(), self._times[:self.steps].copy(),
                         self.backend, list(self._reinit), self.inflations,
                         self.closures.steps if self.closures is not None else [])


def run_filter(t: np.ndarray, cam: np.ndarray, uv: np.ndarray, models: list[CameraModel],
               backend: Backend, pixel_std: float, steps: int | None = None,
               gate_prob: float = 0.999, reset_after: int = 4, inflation: float = 4.0,
               max_inflations: int = 4, confirm_steps: int = 5,
               progress: Callable[[int, int], None] | None = None,
               relinearise_velocity_std: float | None = None,
               relinearise_every: int = 10, relinearise_shift: float = 0.1) -> FilterRun:
    """Run the online filter over observation rows (t (N,), cam (N,), uv (N, 2)), sorted by t.

    ``relinearise_velocity_std``: eq. 1's noise; given, the past is re-linearised
    (track.relinearise) when a settled camera (or the gauge) fails the gate twice in a row,
    before any fading memory or reset, and when a settled camera has moved more than
    ``relinearise_shift`` (metres, or radians of yaw) since its own last observation (or the
    last re-linearisation):
    then its observations were linearised at a pose it has left, moved by evidence
    elsewhere, which is what a loop closure does to a chain. At most once per
    ``relinearise_every`` steps (the threshold and the skip are iSAM2's defaults)."""
    N = t.size
    T = int(steps if steps is not None else (t.max() + 1 if N else 0))
    f = OnlineFilter(models, backend, pixel_std, gate_prob, reset_after, inflation,
                     max_inflations, confirm_steps, relinearise_velocity_std,
                     relinearise_every, relinearise_shift)
    bounds = np.searchsorted(t, np.arange(T + 1))
    # the steps before the gauge's first row carry no estimate: progress counts from there
    for step in range(T):
        f.step(cam[bounds[step]:bounds[step + 1]], uv[bounds[step]:bounds[step + 1]])
        if progress is not None and f.gauge >= 0:
            progress(step - f.t0 + 1, T - f.t0)
    return f.result()


def _grow(a: np.ndarray, n: int, fill=0) -> np.ndarray:
    out = np.full((n, *a.shape[1:]), fill, a.dtype)
    out[:a.shape[0]] = a
    return out


def _poses(initialised: np.ndarray, gauge: int, backend) -> dict[int, tuple[np.ndarray,
                                                                            np.ndarray]]:
    out = {}
    for c in np.flatnonzero(initialised):
        if c == gauge:
            out[int(c)] = (np.zeros(3), np.zeros((3, 3)))
        else:
            out[int(c)] = backend.camera_absolute(int(c))
    return out


def _place_object(backend: Backend, model: CameraModel, obs: np.ndarray, pixel_std: float
                  ) -> None:
    """The gauge sees the object: its position in the gauge frame (forward u is +x,
    rightward v is -y)."""
    uvm = inverse_projection_uv(model, obs, pixel_std)
    backend.set_object(np.array([uvm[0][0], -uvm[0][1]]),
                       np.diag([1, -1]) @ uvm[1] @ np.diag([1, -1]))
