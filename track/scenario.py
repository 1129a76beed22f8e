"""The SLAT scenario folder and the SLAT result file (design section 4)."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import FormatError
from drivers.files import read_json, write_json, write_text
from drivers.validate import (
    Where,
    choice,
    integer,
    mapping,
    matrix,
    number,
    require,
    vector,
)

__all__ = ["Scenario", "ScenarioCamera", "read_scenario", "write_result", "write_scenario"]


@dataclass
class ScenarioCamera:
    K: np.ndarray            # (3, 3)
    dist: np.ndarray         # (n,) OpenCV order
    image_size: tuple[int, int]
    height: float            # metres above the floor
    tilt_rad: float          # below the horizon; overhead cameras have pi/2


@dataclass
class Scenario:
    """Observations are rows (t, camera index, u, v); ``camera_names[i]`` names index i."""

    object_height: float
    pixel_noise_std: float
    velocity_noise_std: float
    cameras: dict[str, ScenarioCamera]
    t: np.ndarray            # (N,) int time steps
    cam: np.ndarray          # (N,) int index into camera_names
    uv: np.ndarray           # (N, 2) pixels
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def camera_names(self) -> list[str]:
        return list(self.cameras)

    @property
    def steps(self) -> int:
        return int(self.t.max()) + 1 if self.t.size else 0

    def first_steps(self, n: int) -> Scenario:
        """The rows of steps 0..n-1: what a live run has seen after n steps (the filters are
        causal, so their estimate there is this scenario's final one)."""
        keep = self.t < n
        return replace(self, t=self.t[keep], cam=self.cam[keep], uv=self.uv[keep])


def read_scenario(folder: str | Path) -> Scenario:
    d = Path(folder)
    meta_path = d / "scenario.json"
    if not d.is_dir():
        raise FormatError("expected a SLAT scenario folder (scenario.json, observations.csv)",
                          file=str(d))
    doc = read_json(meta_path, kind="SLAT scenario file")
    at = Where(str(meta_path))
    mapping(doc, at)
    if doc.get("format") != "rig-slat-scenario":
        raise (at / "format").expected("'rig-slat-scenario'", doc.get("format"))
    integer(require(doc, "version", at), at / "version", min=1, max=1)
    cams = {}
    for name, c in mapping(require(doc, "cameras", at), at / "cameras").items():
        ca = at / "cameras" / name
        size = vector(require(c, "image_size", ca), ca / "image_size", 2)
        cams[name] = ScenarioCamera(
            K=matrix(require(c, "K", ca), ca / "K", (3, 3)),
            dist=vector(c.get("dist", [0, 0, 0, 0, 0]), ca / "dist"),
            image_size=(int(size[0]), int(size[1])),
            height=number(require(c, "height", ca), ca / "height"),
            tilt_rad=np.deg2rad(number(require(c, "tilt_deg", ca), ca / "tilt_deg",
                                       min=-90, max=90)),
        )
    if not cams:
        raise (at / "cameras").error("expected at least one camera")
    t, cam, uv = _read_observations(d / "observations.csv", list(cams))
    extra = {k: v for k, v in doc.items() if k not in (
        "format", "version", "object_height", "pixel_noise_std", "velocity_noise_std", "cameras")}
    return Scenario(
        object_height=number(require(doc, "object_height", at), at / "object_height"),
        pixel_noise_std=number(require(doc, "pixel_noise_std", at), at / "pixel_noise_std",
                               positive=True),
        velocity_noise_std=number(require(doc, "velocity_noise_std", at),
                                  at / "velocity_noise_std", positive=True),
        cameras=cams, t=t, cam=cam, uv=uv, extra=extra)


def _read_observations(path: Path, names: list[str]):
    index = {n: i for i, n in enumerate(names)}
    try:
        f = path.open(newline="", encoding="utf-8")
    except FileNotFoundError:
        raise FormatError("no such observations file", file=str(path)) from None
    t, cam, uv = [], [], []
    with f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header != ["t", "camera", "u", "v"]:
            raise FormatError(f"expected header 't,camera,u,v', got {','.join(header or [])!r}",
                              file=str(path), line=1)
        for row in reader:
            line = reader.line_num
            if not row:
                continue
            if len(row) != 4:
                raise FormatError(f"expected 4 columns, got {len(row)}", file=str(path), line=line)
            try:
                ti, ui, vi = int(row[0]), float(row[2]), float(row[3])
            except ValueError:
                raise FormatError(f"expected integer t and numeric u, v, got {row!r}",
                                  file=str(path), line=line) from None
            if ti < 0 or not (np.isfinite(ui) and np.isfinite(vi)):
                raise FormatError(f"expected t >= 0 and finite u, v, got {row!r}",
                                  file=str(path), line=line)
            cam.append(index[choice(row[1], Where(str(path), "camera", line=line), names)])
            t.append(ti)
            uv.append((ui, vi))
    t_arr = np.asarray(t, dtype=np.int64)
    if t_arr.size and np.any(np.diff(t_arr) < 0):
        bad = int(np.argmax(np.diff(t_arr) < 0)) + 3
        raise FormatError("expected rows sorted by t", file=str(path), line=bad)
    return t_arr, np.asarray(cam, dtype=np.int64), np.asarray(uv, dtype=float).reshape(-1, 2)


def write_scenario(folder: str | Path, sc: Scenario) -> None:
    """Write a scenario folder (each file atomically)."""
    d = Path(folder)
    doc = {"format": "rig-slat-scenario", "version": 1, "object_height": sc.object_height,
           "pixel_noise_std": sc.pixel_noise_std, "velocity_noise_std": sc.velocity_noise_std,
           "cameras": {n: {"K": c.K.tolist(), "dist": c.dist.tolist(),
                           "image_size": list(c.image_size), "height": c.height,
                           "tilt_deg": float(np.rad2deg(c.tilt_rad))}
                       for n, c in sc.cameras.items()}, **sc.extra}
    names = sc.camera_names
    lines = ["t,camera,u,v"] + [f"{t},{names[c]},{float(u)!r},{float(v)!r}"
                                for t, c, (u, v) in zip(sc.t, sc.cam, sc.uv)]
    write_text(d / "observations.csv", "\n".join(lines) + "\n")
    write_json(d / "scenario.json", doc)


def write_result(path: str | Path, poses: dict[str, dict[str, Any]],
                 trajectory: np.ndarray, **extra: Any) -> None:
    """Write ``poses.json``: per camera x, y, yaw and cov (3, 3); trajectory (T, 2)."""
    write_json(path, {"cameras": poses, "trajectory": np.asarray(trajectory).tolist(), **extra})
