"""Extrinsics for other tools: a Kalibr camchain YAML and a COLMAP text model.

- Kalibr (``camchain.yaml``): per camera ``camera_model: pinhole``, ``intrinsics [fu, fv, pu,
  pv]``, ``distortion_model: radtan`` with ``[k1, k2, p1, p2]``, ``resolution``, and for every
  camera after the first ``T_cn_cnm1``, the 4x4 transform from the previous camera's frame to
  this one's.
- COLMAP (``cameras.txt``, ``images.txt``, ``points3D.txt``): the ``OPENCV`` camera model
  (fx, fy, cx, cy, k1, k2, p1, p2), world-to-camera quaternion (qw, qx, qy, qz) and
  translation, which is our file's convention already; points and their tracks if given.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibrate.extrinsics_file import Extrinsics
from calibrate.intrinsics_file import Intrinsics
from drivers.errors import CalibrationError
from drivers.files import write_text

__all__ = ["colmap_text", "kalibr_camchain", "quaternion_wxyz", "write_colmap",
           "write_kalibr"]


def _radtan(intr: Intrinsics) -> list[float]:
    d = np.zeros(8)
    d[:len(intr.dist)] = intr.dist
    if np.any(np.abs(d[4:]) > 1e-12):
        raise CalibrationError(f"camera {intr.camera}: Kalibr's radtan model holds k1, k2, p1, "
                               "p2 only; this camera also has k3 or more")
    return [float(v) for v in d[:4]]


def _fmt(v: float) -> str:
    return repr(float(v))


def kalibr_camchain(ext: Extrinsics, intrinsics: dict[str, Intrinsics],
                    order: list[str] | None = None) -> str:
    """The camchain YAML text; ``order`` is the chain (default: camera names sorted)."""
    names = order or sorted(ext.cameras)
    lines = []
    prev = None
    for i, n in enumerate(names):
        if n not in intrinsics:
            raise CalibrationError(f"no intrinsics for camera {n}")
        intr = intrinsics[n]
        K = intr.K
        lines.append(f"cam{i}:")
        lines.append("  camera_model: pinhole")
        lines.append(f"  intrinsics: [{_fmt(K[0, 0])}, {_fmt(K[1, 1])}, {_fmt(K[0, 2])}, "
                     f"{_fmt(K[1, 2])}]")
        lines.append("  distortion_model: radtan")
        lines.append("  distortion_coeffs: [" + ", ".join(_fmt(v) for v in _radtan(intr)) + "]")
        lines.append(f"  resolution: [{intr.image_size[0]}, {intr.image_size[1]}]")
        lines.append(f"  rostopic: /{n}/image_raw")
        lines.append(f"  camera_name: {n}")
        pose = ext.cameras[n]
        T_c_w = np.eye(4)
        T_c_w[:3, :3], T_c_w[:3, 3] = pose.R_cam_world, pose.t_cam_world
        if prev is not None:
            T = T_c_w @ np.linalg.inv(prev)  # previous camera -> this camera
            lines.append("  T_cn_cnm1:")
            for row in T:
                lines.append("  - [" + ", ".join(_fmt(v) for v in row) + "]")
        prev = T_c_w
    return "\n".join(lines) + "\n"


def quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, float)
    tr = np.trace(m)
    if tr > 0:
        s = 2 * np.sqrt(tr + 1)
        q = [s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * np.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0] * 4
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = s / 4
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.array(q)
    return q if q[0] >= 0 else -q


def colmap_text(ext: Extrinsics, intrinsics: dict[str, Intrinsics],
                points: np.ndarray | None = None,
                observations: list[tuple[str, int, float, float]] | None = None,
                image_names: dict[str, str] | None = None) -> dict[str, str]:
    """The three COLMAP text files as strings.

    Parameters
    ----------
    points : (P, 3) optional scene points.
    observations : optional ``(camera, point index, x_px, y_px)`` rows (tracks).
    image_names : camera -> image file name (default ``<camera>.png``).
    """
    names = sorted(ext.cameras)
    cams = ["# Camera list with one line of data per camera:",
            "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    imgs = ["# Image list with two lines of data per image:",
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
            "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    obs_by_cam: dict[str, list[tuple[int, float, float]]] = {}
    for cam, p, x, y in observations or []:
        obs_by_cam.setdefault(cam, []).append((int(p), float(x), float(y)))
    track: dict[int, list[tuple[int, int]]] = {}
    for i, n in enumerate(names, start=1):
        if n not in intrinsics:
            raise CalibrationError(f"no intrinsics for camera {n}")
        intr = intrinsics[n]
        d = np.zeros(4)
        k = min(4, len(intr.dist))
        d[:k] = intr.dist[:k]
        K = intr.K
        params = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d]
        cams.append(f"{i} OPENCV {intr.image_size[0]} {intr.image_size[1]} "
                    + " ".join(_fmt(v) for v in params))
        pose = ext.cameras[n]
        q = quaternion_wxyz(pose.R_cam_world)
        name = (image_names or {}).get(n, f"{n}.png")
        imgs.append(f"{i} " + " ".join(_fmt(v) for v in (*q, *pose.t_cam_world))
                    + f" {i} {name}")
        row = []
        for j, (p, x, y) in enumerate(obs_by_cam.get(n, [])):
            row.append(f"{_fmt(x)} {_fmt(y)} {p + 1}")
            track.setdefault(p, []).append((i, j))
        imgs.append(" ".join(row))
    pts = ["# 3D point list with one line of data per point:",
           "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    for p, X in enumerate(np.zeros((0, 3)) if points is None else np.asarray(points)):
        tr = " ".join(f"{i} {j}" for i, j in track.get(p, []))
        pts.append(f"{p + 1} " + " ".join(_fmt(v) for v in X) + " 128 128 128 0 " + tr)
    return {"cameras.txt": "\n".join(cams) + "\n", "images.txt": "\n".join(imgs) + "\n",
            "points3D.txt": "\n".join(pts) + "\n"}


def write_kalibr(path: str | Path, ext: Extrinsics, intrinsics: dict[str, Intrinsics]) -> None:
    write_text(path, kalibr_camchain(ext, intrinsics))


def write_colmap(folder: str | Path, ext: Extrinsics, intrinsics: dict[str, Intrinsics],
                 **kw) -> None:
    for name, text in colmap_text(ext, intrinsics, **kw).items():
        write_text(Path(folder) / name, text)
