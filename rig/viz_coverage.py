"""Coverage before/after as pictures: a top-view PNG (matplotlib) and a rerun recording.

The PNG shows, for every (x, y) column of the grid, the (weighted) fraction of its points that
are covered, at the initial poses and at the plan's, with obstacles and each camera's heading.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from drivers.files import write_bytes
from rig.coverage.evaluate import evaluate
from rig.coverage.instance import CoverageInstance
from rig.coverage.visibility import pose_rotation

__all__ = ["column_coverage", "coverage_picture", "coverage_rerun"]


def _poses(inst: CoverageInstance, plan: Mapping | None) -> dict[str, tuple[float, float]]:
    if plan is None:
        return {n: (c.initial_pan_deg, c.initial_tilt_deg) for n, c in inst.cameras.items()}
    return {n: (float(p["pan_deg"]), float(p["tilt_deg"])) for n, p in plan["poses"].items()}


def column_coverage(inst: CoverageInstance, poses: Mapping[str, tuple[float, float]]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xs (X,), ys (Y,), frac (Y, X)): covered weight fraction of each (x, y) grid column
    (NaN where the column holds no point that counts)."""
    X = inst.grid()
    ev = evaluate(inst, poses)
    w = np.ones(X.shape[0]) if inst.weights is None else np.asarray(inst.weights, float)
    valid = np.ones(X.shape[0], bool)
    for lo, hi in inst.obstacles:
        valid &= ~np.all((lo < X) & (hi > X), axis=1)
    covered = ev["covered_points"]        # M-fold, and the ray angle when the instance sets it
    xs, xi = np.unique(np.round(X[:, 0], 9), return_inverse=True)
    ys, yi = np.unique(np.round(X[:, 1], 9), return_inverse=True)
    tot = np.zeros((ys.size, xs.size))
    cov = np.zeros((ys.size, xs.size))
    np.add.at(tot, (yi[valid], xi[valid]), w[valid])
    np.add.at(cov, (yi[covered], xi[covered]), w[covered])
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(tot > 0, cov / tot, np.nan)
    return xs, ys, frac


def coverage_picture(inst: CoverageInstance, plan: Mapping[str, Any], path: str | Path) -> Path:
    """Write the before/after top view of ``plan`` on ``inst`` to the PNG ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True)
    for ax, (title, poses) in zip(axes, (("before", _poses(inst, None)),
                                         ("after", _poses(inst, plan)))):
        xs, ys, frac = column_coverage(inst, poses)
        cov = evaluate(inst, poses)["coverage"]
        im = ax.pcolormesh(xs, ys, frac, shading="nearest", vmin=0, vmax=1, cmap="viridis")
        for lo, hi in inst.obstacles:
            ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False,
                                   hatch="//", edgecolor="white", linewidth=0.8))
        for name, cam in inst.cameras.items():
            pan, tilt = poses[name]
            axis = pose_rotation(cam.R0, np.deg2rad(pan), np.deg2rad(tilt))[2]
            c = cam.position
            ax.plot(c[0], c[1], "o", color="red", markersize=4)
            ax.annotate("", xy=(c[0] + 0.8 * axis[0], c[1] + 0.8 * axis[1]), xytext=(c[0], c[1]),
                        arrowprops={"arrowstyle": "->", "color": "red", "lw": 1.2})
        ax.set_title(f"{title}: {100 * cov:.1f} % covered (M = {inst.min_cameras})")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.colorbar(im, ax=axes, label="covered fraction of the column")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes(path, buf.getvalue())
    return Path(path)


def coverage_rerun(inst: CoverageInstance, plan: Mapping[str, Any], path: str | Path) -> Path:
    """A rerun recording: step 0 the initial poses, step 1 the plan's; covered points green."""
    from rig.viz import Viz

    X = inst.grid()
    with Viz(path, "rig-coverage") as viz:
        if inst.obstacles:
            viz.boxes("world/obstacles", np.array([b[0] for b in inst.obstacles]),
                      np.array([b[1] for b in inst.obstacles]))
        for step, poses in enumerate((_poses(inst, None), _poses(inst, plan))):
            viz.step("plan", step)
            ev = evaluate(inst, poses)
            ok = ev["covered_points"]
            colors = np.where(ok[:, None], [[40, 200, 80]], [[200, 60, 60]]).astype(np.uint8)
            viz.points("world/grid", X, colors=colors, radius_m=0.03)
            for name, cam in inst.cameras.items():
                R = pose_rotation(cam.R0, *np.deg2rad(poses[name]))
                th, tv = np.tan(cam.hfov_rad / 2), np.tan(cam.vfov_rad / 2)
                corners = [R.T @ (cam.range_m * np.array([sx * th, sy * tv, 1.0])) + cam.position
                           for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
                strips = [np.array([cam.position, q]) for q in corners]
                strips.append(np.array([*corners, corners[0]]))
                viz.lines(f"world/cameras/{name}", strips, colors=[(255, 200, 0)])
            viz.scalar("coverage", ev["coverage"])
    return Path(path)
