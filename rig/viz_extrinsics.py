"""Extrinsics in rerun: camera frustums, scene points, per-observation residuals."""

from __future__ import annotations

import os

import numpy as np

from calibrate.extrinsics_file import Extrinsics
from calibrate.intrinsics_file import Intrinsics
from rig.viz import Viz

__all__ = ["log_extrinsics"]


def log_extrinsics(path: str | os.PathLike, ext: Extrinsics, intrinsics: dict[str, Intrinsics],
                   points: np.ndarray | None = None, residuals: dict | None = None) -> None:
    """Write ``path`` (.rrd): ``world/cameras/<name>``, ``world/points`` and, per camera,
    the residual norms (px) as ``residuals/<name>`` scalars over the ``observation`` timeline.

    ``residuals`` is :attr:`calibrate.scene_solve.SceneSolution.residuals`.
    """
    with Viz(path, app_id="rig-extrinsics") as viz:
        for name, pose in ext.cameras.items():
            intr = intrinsics[name]
            viz.camera(f"world/cameras/{name}", intr.K, intr.image_size, pose.R_cam_world,
                       pose.t_cam_world, static=True)
        if points is not None and len(points):
            viz.points("world/points", np.asarray(points))
        if residuals and len(residuals.get("err_px", [])):
            cams = np.asarray(residuals["cam"])
            err = np.asarray(residuals["err_px"])
            for c in np.unique(cams):
                sel = np.flatnonzero(cams == c)[:2000]
                for k, m in enumerate(sel):
                    viz.step("observation", k)
                    viz.scalar(f"residuals/{c}", float(err[m]))
