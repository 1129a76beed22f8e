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

__all__ = ["Backend", "FilterRun", "run_filter"]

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
        out = {}
        for c in np.flatnonzero(self.initialised):
            if c == self.gauge:
                out[int(c)] = (np.zeros(3), np.zeros((3, 3)))
            else:
                out[int(c)] = self.backend.camera_absolute(int(c))
        return out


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
    gate_d2 = float(-2.0 * np.log1p(-gate_prob))   # chi-square, 2 dof, quantile gate_prob
    phi_var = uniform_phi_var(N_PHI_INIT)
    C = len(models)
    accepted = np.zeros(N, bool)
    initialised = np.zeros(C, bool)
    good_since_init = np.zeros(C, int)
    bad_since_init = np.zeros(C, int)
    bad_run = np.zeros(C, int)
    rows_since_init: list[list[int]] = [[] for _ in range(C)]
    init_step = np.zeros(C, int)
    last_bad_step = np.full(C, -10 ** 9)
    traj = np.full((T, 4), np.nan)
    times = np.zeros(T)
    reinit: list[int] = []
    gauge_rows: list[int] = []        # accepted rows of the gauge camera
    gauge_bad = inflations = 0
    bad_rows: list[list[int]] = [[] for _ in range(C)]   # the current rejection run's rows
    gauge_bad_rows: list[int] = []
    # the gauge: the first row whose ray meets the object plane
    gauge, start = -1, N
    for r in range(N):
        _, ok = models[cam[r]].ground_offset(uv[r][None])
        if ok[0]:
            gauge, start = int(cam[r]), r
            break
    if gauge < 0:
        raise SolverError("no observation meets the object's plane: nothing to localise")
    t0 = int(t[start])
    bounds = np.searchsorted(t, np.arange(T + 1))

    closures = (None if relinearise_velocity_std is None else LoopClosures(
        Observations(t, cam, uv, pixel_std, relinearise_velocity_std), models, backend, gauge,
        t0, relinearise_every, relinearise_shift))

    def relinearise(step: int, r: int, run: list[int], cause: str, force: bool) -> bool:
        """Re-linearise at row r with the rejection run ``run`` (the closure); True if it
        ran, and then every rejection run starts afresh. ``force``: past the cool-down, for
        a run about to end in a reset or fading memory, which lose what the MAP keeps; if
        the MAP refuses row r too, its run is kept and the reset or fading memory goes on."""
        nonlocal gauge_bad
        if closures is None or not closures.relinearise(step, r, run, cause, accepted,
                                                        initialised, traj, force):
            return False
        c = int(cam[r])
        held = (bad_run[c], gauge_bad) if force and not accepted[r] else (0, 0)
        bad_run[:] = 0
        bad_run[c], gauge_bad = held
        return True

    def restart(c: int, r: int) -> None:
        """Camera c starts again from row r, with this step's first observations."""
        backend.reset_camera(c)
        initialised[c] = False
        reinit.append(c)
        firsts.append(r)
        if closures is not None:
            closures.forget(c)

    for step in range(t0, T):
        tic = time.perf_counter()
        if step > t0:
            backend.predict()
        rows = range(max(bounds[step], start), bounds[step + 1])
        firsts = []
        for r in rows:
            c, o = int(cam[r]), uv[r]
            if c == gauge:
                if not initialised[c]:
                    _place_object(backend, models[c], o, pixel_std)
                    initialised[c] = accepted[r] = True
                    gauge_rows = [r]
                    continue
                accepted[r] = backend.update_known(models[c], o, gate_d2)
                if accepted[r]:
                    gauge_rows.append(r)
                    gauge_bad = 0
                    continue
                gauge_bad += 1
                gauge_bad_rows = (gauge_bad_rows if gauge_bad > 1 else []) + [r]
                if (gauge_bad >= 2 and len(gauge_rows) > 1
                        and relinearise(step, r, gauge_bad_rows, "gauge",
                                       gauge_bad >= reset_after)
                        and accepted[r]):
                    gauge_rows.append(r)
                    continue
                if len(gauge_rows) == 1 and gauge_bad >= 2:
                    # the gauge's first detection was false: place the object again from this
                    # one (cameras started from the false position fail their own gate and
                    # restart by the rule above)
                    accepted[gauge_rows[0]] = False
                    _place_object(backend, models[c], o, pixel_std)
                    accepted[r] = True
                    gauge_rows, gauge_bad = [r], 0
                elif gauge_bad >= reset_after:
                    # the gauge cannot be wrong for this long: the filter is over-confident
                    # (a loop closing on drift). Inflate the whole covariance (fading memory)
                    # until the gauge's pixel passes the gate, instead of losing the gauge.
                    for _ in range(max_inflations):
                        backend.inflate(inflation)
                        inflations += 1
                        if backend.update_known(models[c], o, gate_d2):
                            accepted[r] = True
                            gauge_rows.append(r)
                            break
                    gauge_bad = 0
            elif not initialised[c]:
                firsts.append(r)
            elif good_since_init[c] == 0 and step - init_step[c] > confirm_steps:
                accepted[rows_since_init[c]] = False      # an unconfirmed start (see above)
                restart(c, r)
            else:
                ok = backend.update(c, o, gate_d2)
                accepted[r] = ok
                if ok:
                    if closures is not None:
                        closures.observed(c)
                    rows_since_init[c].append(r)
                    good_since_init[c] += 1
                    bad_run[c] = 0
                else:
                    bad_since_init[c] += 1
                    # rejections count as a run only while they come close together: isolated
                    # false detections scattered over the walk are no sign of a wrong mode
                    if step - last_bad_step[c] > confirm_steps:
                        bad_run[c] = 0
                    bad_run[c] += 1
                    bad_rows[c] = (bad_rows[c] if bad_run[c] > 1 else []) + [r]
                    last_bad_step[c] = step
                    if (bad_run[c] >= 2 and good_since_init[c] > 0 and closures is not None
                            and closures.settled(c)
                            and relinearise(step, r, bad_rows[c], "gate", bad_run[c] >= reset_after)
                            and accepted[r]):
                        rows_since_init[c].append(r)
                        good_since_init[c] += 1
                        continue
                    if ((good_since_init[c] == 0 and bad_since_init[c] >= 2)
                            or bad_run[c] >= reset_after):
                        if good_since_init[c] == 0:
                            # a false start: its first detection is not evidence
                            accepted[rows_since_init[c]] = False
                        restart(c, r)
        # first observations last: they copy the object's (already conditioned) position
        for r in firsts:
            c = int(cam[r])
            if initialised[c]:
                accepted[r] = backend.update(c, uv[r], gate_d2)
                continue
            uvm = inverse_projection_uv(models[c], uv[r], pixel_std)
            if uvm is None:
                continue
            backend.init_camera(c, uvm[0], uvm[1], phi_var)
            initialised[c] = accepted[r] = True
            good_since_init[c] = bad_since_init[c] = bad_run[c] = 0
            rows_since_init[c] = [r]
            init_step[c] = step
        if closures is not None and closures.check_moved(step, bounds[step + 1] - 1, accepted,
                                                         initialised, traj):
            bad_run[:] = 0
            gauge_bad = 0
        traj[step] = backend.object_mean()
        times[step] = time.perf_counter() - tic
        if progress is not None:
            progress(step - t0 + 1, T - t0)
    traj[:t0] = traj[t0]
    if not np.all(np.isfinite(traj)):
        raise SolverError("the filter diverged (non-finite object estimate)")
    return FilterRun(gauge, t0, traj, accepted, initialised, times, backend, reinit, inflations,
                     closures.steps if closures is not None else [])


def _place_object(backend: Backend, model: CameraModel, obs: np.ndarray, pixel_std: float
                  ) -> None:
    """The gauge sees the object: its position in the gauge frame (forward u is +x,
    rightward v is -y)."""
    uvm = inverse_projection_uv(model, obs, pixel_std)
    backend.set_object(np.array([uvm[0][0], -uvm[0][1]]),
                       np.diag([1, -1]) @ uvm[1] @ np.diag([1, -1]))
