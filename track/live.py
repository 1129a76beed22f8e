"""SLAT while the marker is being walked: detections in, step by step; what to do next out.

The person carrying the marker needs two answers while walking (the paper's point about
explicit uncertainty): which cameras are known well enough (:func:`track.stopping.status`),
and, for the rest, where to go (:func:`track.stopping.where_to_walk`, nearest first from where
the marker is now). :class:`LiveSlat` runs the joint KF online (:class:`track.engine.
OnlineFilter`, re-linearised at loop closures) on each time step's detections and answers
both at any time. BK needs the co-observation of the whole walk to choose its cliques, so the
live estimate is the KF's; the final estimate is ``rig slat`` (or the pipeline's SLAT stage) on
the scenario :meth:`LiveSlat.scenario` returns.

Before the walk's loops close, the 95 % regions of cameras seen one after another along a path
can be too small (docs/benchmarks/slat.md, "Mid-walk"). On such layouts a region gets down to
a useful "done" radius only once the loops have closed, so the advice held on seven synthetic
walks (one camera of 270 called done was off by more than its radius, 0.101 m at 0.1 m:
"Is the live stop advice premature?"); the walk should still cover every camera and come back
to where it started.
"""

from __future__ import annotations

import numpy as np

from track.engine import OnlineFilter
from track.kf import JointKF
from track.observation import models_from_scenario
from track.scenario import Scenario, ScenarioCamera
from track.stopping import CameraStatus, status, where_to_walk

__all__ = ["LiveSlat"]


class LiveSlat:
    """The online KF over named cameras, fed one time step of detections at a time.

    Parameters
    ----------
    cameras : name -> ScenarioCamera (intrinsics, height, tilt), in index order.
    object_height, pixel_noise_std, velocity_noise_std : the scenario's (design section 4).
    max_radius_m, max_yaw_deg : when a camera is done (:func:`track.stopping.status`).
    """

    def __init__(self, cameras: dict[str, ScenarioCamera], object_height: float,
                 pixel_noise_std: float, velocity_noise_std: float, *,
                 max_radius_m: float = 0.10, max_yaw_deg: float = 2.0) -> None:
        if not cameras:
            raise ValueError("live SLAT needs at least one camera")
        self.names = list(cameras)
        self._empty = Scenario(object_height, pixel_noise_std, velocity_noise_std,
                               dict(cameras), np.zeros(0, np.int64), np.zeros(0, np.int64),
                               np.zeros((0, 2)))
        models = models_from_scenario(self._empty)
        self.models = dict(zip(self.names, models))
        self.max_radius_m, self.max_yaw_deg = max_radius_m, max_yaw_deg
        kf = JointKF(models, pixel_noise_std, velocity_noise_std, "hybrid")
        self.filter = OnlineFilter(models, kf, pixel_noise_std,
                                   relinearise_velocity_std=velocity_noise_std)

    def step(self, detections: dict[str, np.ndarray]) -> None:
        """One time step: camera name -> marker pixel (2,) for the cameras that saw it."""
        unknown = sorted(set(detections) - set(self.models))
        if unknown:
            raise ValueError(f"detections from unknown camera(s) {', '.join(unknown)}; "
                             f"expected some of {', '.join(self.names)}")
        order = [n for n in self.names if n in detections]
        self.filter.step([self.names.index(n) for n in order],
                         np.array([detections[n] for n in order], float).reshape(-1, 2))

    def poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Camera name -> ((x, y, yaw), cov (3, 3)) in the gauge frame, for posed cameras."""
        if self.filter.gauge < 0:
            return {}
        return {self.names[c]: p for c, p in self.filter.poses().items()}

    def status(self) -> list[CameraStatus]:
        """Every camera's status now, in camera order."""
        return status(self.poses(), self.names, self.max_radius_m, self.max_yaw_deg)

    def done(self) -> bool:
        """Every camera has seen the marker and is known well enough."""
        # cheap while some camera is still unseen (most of a walk): no pose conversions
        return bool(self.filter.initialised.all()) and all(s.done for s in self.status())

    def next_targets(self, status: list[CameraStatus] | None = None
                     ) -> list[tuple[str, np.ndarray, float]]:
        """(camera, point on the marker's plane it looks at (2,), distance from the marker
        now in m) for the seen cameras not yet done, nearest first (gauge frame).
        ``status``: :meth:`status` if the caller has it."""
        if self.filter.gauge < 0:
            return []
        todo = [s.name for s in (status or self.status()) if not s.done]
        here = self.filter.backend.object_mean()[:2]
        return [(n, xy, float(np.linalg.norm(xy - here)))
                for n, xy in where_to_walk(self.poses(), self.models, todo, here,
                                           self._seen_at(todo))]

    def _seen_at(self, names: list[str]) -> dict[str, np.ndarray]:
        """Mean marker position (x, y) over each camera's accepted detections: inside its
        view (the footprint is convex) whatever its yaw estimate."""
        f = self.filter
        o, acc, traj = f.observations(), f.accepted, f.trajectory
        out = {}
        for n in names:
            rows = np.flatnonzero(acc & (o.cam == self.names.index(n)))
            xy = traj[o.t[rows], :2]
            xy = xy[np.all(np.isfinite(xy), axis=1)]
            if len(xy):
                out[n] = xy.mean(axis=0)
        return out

    def advice(self) -> str:
        """One line for the person with the marker."""
        st = self.status()
        unseen = [s.name for s in st if not s.seen]
        done = sum(s.done for s in st)
        head = f"{done}/{len(st)} cameras known"
        if done == len(st):
            return head + ": every camera is known well enough, the walk can stop"
        near = [f"{n} ({d:.1f} m away)" for n, _, d in self.next_targets(st)[:3]]
        if near:
            head += "; walk to " + ", ".join(near)
        if unseen:
            head += "; not seen yet: " + ", ".join(unseen[:4]) + (" ..." if len(unseen) > 4
                                                                  else "")
        return head

    def scenario(self, **extra) -> Scenario:
        """The detections so far as a scenario (design section 4), for ``rig slat``."""
        o, sc = self.filter.observations(), self._empty
        return Scenario(sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std,
                        sc.cameras, o.t.copy(), o.cam.copy(), o.uv.copy(), extra=dict(extra))
