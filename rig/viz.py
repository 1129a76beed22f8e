"""Visualisation in rerun: the only module that imports ``rerun``.

A :class:`Viz` writes one ``.rrd`` file (opened later with ``rerun FILE``). Its methods take
the project's own conventions (OpenCV K, world-to-camera ``R_cam_world``/``t_cam_world``,
metres, z up) and turn them into rerun archetypes, so callers never touch rerun's API.

>>> with Viz("out/demo.rrd", "rig-demo") as viz:
...     viz.camera("world/cam0", K, (640, 480), R_cam_world, t_cam_world)
...     viz.points("world/points", xyz)
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr

__all__ = ["Viz", "load_rrd_entities"]


class Viz:
    """A rerun recording written to ``path`` (the file appears complete on ``close``).

    Parameters
    ----------
    path : the ``.rrd`` to write. It is written to ``path.tmp`` and renamed on close, so an
        interrupted run never leaves a truncated recording under the final name.
    app_id : rerun application id shown in the viewer.
    """

    def __init__(self, path: str | os.PathLike, app_id: str = "rig") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(self.path.name + ".tmp")
        self.rec = rr.RecordingStream(app_id)
        self.rec.save(str(self._tmp))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # -- time ---------------------------------------------------------------------------------
    def step(self, timeline: str, value: int) -> None:
        """Set the current time on a sequence timeline (e.g. ``"stage"``, ``"step"``)."""
        self.rec.set_time(timeline, sequence=int(value))

    def end_timeline(self, timeline: str) -> None:
        """Later logs no longer carry ``timeline`` (it stays where it was set)."""
        self.rec.disable_timeline(timeline)

    def stamp(self, stamp_ns: int) -> None:
        self.rec.set_time("time", timestamp=np.datetime64(int(stamp_ns), "ns"))

    # -- geometry -----------------------------------------------------------------------------
    def camera(
        self, entity: str, K: np.ndarray, image_size: Sequence[int], R_cam_world: np.ndarray,
        t_cam_world: np.ndarray, *, image: np.ndarray | None = None, depth_m: float = 0.4,
        static: bool = False,
    ) -> None:
        """A camera frustum at its pose; optionally the frame it sees.

        K : (3, 3); image_size : (w, h); R_cam_world (3, 3), t_cam_world (3,): OpenCV pose.
        """
        R = np.asarray(R_cam_world, float)
        centre = -R.T @ np.asarray(t_cam_world, float)
        self.rec.log(entity, rr.Transform3D(translation=centre, mat3x3=R.T), static=static)
        self.rec.log(entity, rr.Pinhole(image_from_camera=np.asarray(K, float),
                                        resolution=[int(image_size[0]), int(image_size[1])],
                                        camera_xyz=rr.ViewCoordinates.RDF,
                                        image_plane_distance=depth_m), static=static)
        if image is not None:
            self.image(entity + "/image", image, static=static)

    def image(self, entity: str, image: np.ndarray, *, static: bool = False) -> None:
        """A grey (H, W) or BGR (H, W, 3) uint8 image (OpenCV's channel order)."""
        img = np.asarray(image)
        if img.ndim == 3:
            img = img[..., ::-1]  # rerun expects RGB
        self.rec.log(entity, rr.Image(img), static=static)

    def points(
        self, entity: str, xyz: np.ndarray, *, colors: np.ndarray | None = None,
        radius_m: float = 0.02, static: bool = False,
    ) -> None:
        """3-D points (N, 3), colours (N, 3) uint8 RGB or one (3,)."""
        self.rec.log(entity, rr.Points3D(np.asarray(xyz, float).reshape(-1, 3), colors=colors,
                                         radii=radius_m), static=static)

    def points2d(self, entity: str, uv: np.ndarray, *, colors: np.ndarray | None = None,
                 radius_px: float = 2.0) -> None:
        self.rec.log(entity, rr.Points2D(np.asarray(uv, float).reshape(-1, 2), colors=colors,
                                         radii=radius_px))

    def lines(self, entity: str, strips: Sequence[np.ndarray], *, colors=None,
              radius_m: float = 0.01, static: bool = False) -> None:
        """Polylines, each (K, 3)."""
        self.rec.log(entity, rr.LineStrips3D([np.asarray(s, float) for s in strips],
                                             colors=colors, radii=radius_m), static=static)

    def ellipse(self, entity: str, centre_xy: np.ndarray, cov_xy: np.ndarray, *,
                z_m: float = 0.0, nsigma: float = 2.4477, color=(255, 160, 0)) -> None:
        """The ``nsigma`` ellipse of a 2-D Gaussian on the plane z = ``z_m``.

        2.4477 sigma is the 95 % region of a 2-D Gaussian.
        """
        w, V = np.linalg.eigh(np.asarray(cov_xy, float))
        a = np.linspace(0, 2 * np.pi, 64)
        circle = np.stack([np.cos(a), np.sin(a)])
        xy = (V @ (np.sqrt(np.maximum(w, 0))[:, None] * nsigma * circle)).T + centre_xy
        pts = np.column_stack([xy, np.full(len(a), z_m)])
        self.lines(entity, [pts], colors=[color], radius_m=0.005)

    def boxes(self, entity: str, mins: np.ndarray, maxs: np.ndarray, *, colors=None,
              static: bool = True) -> None:
        mins, maxs = np.atleast_2d(mins), np.atleast_2d(maxs)
        self.rec.log(entity, rr.Boxes3D(centers=(mins + maxs) / 2, sizes=maxs - mins,
                                        colors=colors), static=static)

    def scalar(self, entity: str, value: float) -> None:
        self.rec.log(entity, rr.Scalars(float(value)))

    def text(self, entity: str, text: str) -> None:
        self.rec.log(entity, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))

    # -- lifetime -----------------------------------------------------------------------------
    def close(self) -> Path:
        """Flush and move the recording to its final name."""
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self._tmp, self.path)
        return self.path

    def __enter__(self) -> Viz:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.rec.disconnect()
            self._tmp.unlink(missing_ok=True)


def load_rrd_entities(path: str | os.PathLike) -> set[str]:
    """The entity paths (``/world/cam0``, ...) in an ``.rrd`` file, read with rerun's reader."""
    from rerun.chunk import RrdReader

    return {str(e) for e in RrdReader(Path(path)).store().schema().entity_paths()}
