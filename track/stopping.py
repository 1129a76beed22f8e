"""Knowing when to stop (the paper's point about explicit uncertainty).

A camera's pose is known well enough when its 95 % position region (the ellipse of its
marginal (x, y) covariance at chi-square 2 dof, 95 %) has a semi-major axis below
``max_radius_m`` and its yaw 95 % half-width is below ``max_yaw_deg``. Cameras that are not
there yet still need the marker; the walker is told where each of them looks (the point of
the object plane at its image centre, from the current estimate), nearest first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from track.observation import CameraModel

__all__ = ["CameraStatus", "status", "where_to_walk"]

CHI2_95 = 5.991464547107979


@dataclass
class CameraStatus:
    name: str
    seen: bool
    radius95_m: float          # semi-major axis of the 95 % position ellipse (inf if unseen)
    yaw95_deg: float           # 95 % half-width of the yaw
    done: bool


def status(poses: dict[str, tuple[np.ndarray, np.ndarray]], names: list[str],
           max_radius_m: float = 0.10, max_yaw_deg: float = 2.0) -> list[CameraStatus]:
    out = []
    for n in names:
        if n not in poses:
            out.append(CameraStatus(n, False, np.inf, np.inf, False))
            continue
        P = poses[n][1]
        r = float(np.sqrt(CHI2_95 * max(np.linalg.eigvalsh(P[:2, :2]).max(), 0.0)))
        y = float(np.rad2deg(1.96 * np.sqrt(max(P[2, 2], 0.0))))
        out.append(CameraStatus(n, True, r, y, r <= max_radius_m and y <= max_yaw_deg))
    return out


def where_to_walk(poses: dict[str, tuple[np.ndarray, np.ndarray]],
                  models: dict[str, CameraModel], todo: list[str],
                  here_xy: np.ndarray | None = None,
                  seen_at: dict[str, np.ndarray] | None = None,
                  max_yaw95_deg: float = 20.0) -> list[tuple[str, np.ndarray]]:
    """(camera, target (x, y)) for the posed cameras in ``todo``, nearest to ``here_xy`` first.

    The target is the point of the object's plane at the image centre, from the estimate,
    when the camera's yaw is known to ``max_yaw95_deg`` (95 % half-width); a camera seen only
    briefly knows its yaw no better than a ring (Fig. 4b), so its target is then where it saw
    the marker, ``seen_at[name]`` (x, y), when given. Unseen cameras have no estimate: the
    caller says "walk where no camera has seen you"."""
    out = []
    for n in todo:
        if n not in poses:
            continue
        (x, y, yaw), P = poses[n]
        if seen_at is not None and n in seen_at and \
                1.96 * np.sqrt(max(P[2, 2], 0.0)) > np.deg2rad(max_yaw95_deg):
            out.append((n, np.asarray(seen_at[n], float)))
            continue
        m = models[n]
        w, h = m.image_size
        ab, ok = m.ground_offset(np.array([[(w - 1) / 2, (h - 1) / 2]]))
        a, b = (ab[0] if ok[0] else (1.5, 0.0))
        c, s = np.cos(yaw), np.sin(yaw)
        out.append((n, np.array([x + c * a - s * b, y + s * a + c * b])))
    if here_xy is not None:
        out.sort(key=lambda p: float(np.linalg.norm(p[1] - here_xy)))
    return out
