"""SLAT pictures: the cameras with their 95 % regions, as a PNG (matplotlib) and in rerun.

A camera whose yaw is still broad (seen once or from far away) gets its region drawn as
samples of the ROP Gaussian, which form the ring of the paper's Fig. 4b; the others get the
95 % ellipse of their (x, y) marginal and a yaw arrow.
"""

from __future__ import annotations

import io
import os

import numpy as np

from drivers.files import write_bytes

__all__ = ["RING_YAW_STD_RAD", "log_rerun", "plot_png"]

RING_YAW_STD_RAD = 0.3
CHI2_95 = 5.991464547107979


def _ellipse(m: np.ndarray, P: np.ndarray, n: int = 64) -> np.ndarray:
    lam, V = np.linalg.eigh(0.5 * (P + P.T))
    a = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(a), np.sin(a)], 1)
    return m + (circle * np.sqrt(CHI2_95 * np.clip(lam, 0, None))) @ V.T


def plot_png(path: str | os.PathLike, result, truth_gauge: dict | None = None,
             title: str = "") -> None:
    """Write a PNG of the estimate (``result``: track.slat.SlatResult), truth optional
    (camera name -> (x, y, yaw) in the gauge frame)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    tr = np.asarray(result.trajectory)
    ax.plot(tr[:, 0], tr[:, 1], ":", color="0.6", lw=0.8, label="object (estimate)")
    for n, (m, P) in result.poses.items():
        ring = P[2, 2] > RING_YAW_STD_RAD ** 2 and n in result.rop
        if ring:
            s = result.region_samples(n, 300)
            ax.scatter(s[:, 0], s[:, 1], s=2, color="tab:orange", alpha=0.4)
        elif n != result.gauge:
            e = _ellipse(m[:2], P[:2, :2])
            ax.plot(e[:, 0], e[:, 1], color="tab:blue", lw=0.8)
        ax.arrow(m[0], m[1], 0.4 * np.cos(m[2]), 0.4 * np.sin(m[2]), head_width=0.08,
                 color="tab:red" if n == result.gauge else "tab:blue", length_includes_head=True)
        ax.annotate(n, m[:2], fontsize=6, xytext=(3, 3), textcoords="offset points")
        if truth_gauge and n in truth_gauge:
            t = truth_gauge[n]
            ax.plot([t[0]], [t[1]], "k+", ms=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, gauge frame)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"SLAT {result.method}: 95 % regions (rings: seen once)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def log_rerun(path: str | os.PathLike, result) -> None:
    """Write a rerun recording: trajectory, camera positions, 95 % ellipses or ring samples."""
    from rig.viz import Viz

    with Viz(path, "rig-slat") as viz:
        tr = np.asarray(result.trajectory)
        viz.lines("world/object", [np.c_[tr, np.zeros(len(tr))]])
        for n, (m, P) in result.poses.items():
            viz.points(f"world/cameras/{n}", np.array([[m[0], m[1], 0.0]]))
            if n == result.gauge:
                continue
            if P[2, 2] > RING_YAW_STD_RAD ** 2 and n in result.rop:
                s = result.region_samples(n, 300)
                viz.points(f"world/regions/{n}", np.c_[s, np.zeros(len(s))])
            else:
                e = _ellipse(m[:2], P[:2, :2])
                viz.lines(f"world/regions/{n}", [np.c_[e, np.zeros(len(e))]])
