"""The residual plot of one camera's calibration: a PNG (matplotlib) and rerun entities."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from calibrate.intrinsics import CalibrationResult
from drivers.files import write_bytes

__all__ = ["log_residuals", "residual_png", "write_residual_plot"]


def residual_png(result: CalibrationResult, camera: str) -> bytes:
    """PNG bytes: residual vectors over the image (scaled), per-view RMS, residual histogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xy = np.concatenate(result.image_points) if result.image_points else np.zeros((0, 2))
    res = np.concatenate(result.residuals) if result.residuals else np.zeros((0, 2))
    norm = np.linalg.norm(res, axis=1)
    w, h = result.image_size
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2), gridspec_kw={"width_ratios": [1.6, 1, 1]})
    scale = 20.0 / max(float(np.percentile(norm, 95)) if len(norm) else 1.0, 1e-6)
    sc = ax[0].quiver(xy[:, 0], xy[:, 1], res[:, 0] * scale, -res[:, 1] * scale, norm,
                      angles="xy", scale_units="xy", scale=1.0, cmap="viridis", width=0.002)
    ax[0].set_xlim(0, w)
    ax[0].set_ylim(h, 0)
    ax[0].set_aspect("equal")
    ax[0].set_title(f"{camera}: residuals x{scale:.0f} (reprojected - measured)")
    fig.colorbar(sc, ax=ax[0], label="px")
    ax[1].bar(np.arange(len(result.per_view_rms_px)), result.per_view_rms_px)
    ax[1].set_xlabel("view")
    ax[1].set_ylabel("RMS px")
    ax[1].set_title(f"per view (overall {result.rms_px:.3f} px)")
    ax[2].hist(norm, bins=50)
    ax[2].set_xlabel("|residual| px")
    ax[2].set_title(f"{result.points_used} points, {result.views_used} views")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def write_residual_plot(path: str | Path, result: CalibrationResult, camera: str) -> None:
    write_bytes(path, residual_png(result, camera))


def log_residuals(viz, result: CalibrationResult, camera: str) -> None:
    """Residuals into a :class:`rig.viz.Viz`: points coloured by error, and the PNG."""
    xy = np.concatenate(result.image_points)
    norm = np.linalg.norm(np.concatenate(result.residuals), axis=1)
    t = np.clip(norm / max(float(np.percentile(norm, 99)), 1e-9), 0, 1)
    colors = np.column_stack([255 * t, 255 * (1 - t), np.full(len(t), 80)]).astype(np.uint8)
    viz.points2d(f"intrinsics/{camera}/residuals", xy, colors=colors, radius_px=1.5)
    import cv2

    png = np.frombuffer(residual_png(result, camera), np.uint8)
    viz.image(f"intrinsics/{camera}/plot", cv2.imdecode(png, cv2.IMREAD_COLOR))
