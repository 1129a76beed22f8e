"""The intrinsics file of design section 4 (one camera) and a folder of them."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import FormatError
from drivers.files import read_json, write_json
from drivers.validate import Where, integer, mapping, matrix, require, string, vector

__all__ = ["Intrinsics", "read_intrinsics", "read_intrinsics_dir", "write_intrinsics"]


@dataclass
class Intrinsics:
    """OpenCV pinhole camera: ``K`` (3, 3), ``dist`` (n,) in OpenCV order, ``image_size`` (w, h).

    ``extra`` keeps every other field of the file (``rms_px``, ``views_used``, ``std``, ...).
    """

    camera: str
    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"camera": self.camera, "image_size": list(self.image_size),
                "K": self.K.tolist(), "dist": self.dist.tolist(), **self.extra}

    @property
    def fov_rad(self) -> tuple[float, float]:
        """Horizontal and vertical field of view of the undistorted pinhole (radians)."""
        w, h = self.image_size
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        hfov = np.arctan((w - 0.5 - cx) / fx) + np.arctan((cx + 0.5) / fx)
        vfov = np.arctan((h - 0.5 - cy) / fy) + np.arctan((cy + 0.5) / fy)
        return float(hfov), float(vfov)


def parse_intrinsics(doc: Any, at: Where) -> Intrinsics:
    d = mapping(doc, at)
    camera = string(require(d, "camera", at), at / "camera")
    size = require(d, "image_size", at)
    if not isinstance(size, list) or len(size) != 2:
        raise (at / "image_size").expected("[width, height]", size)
    w = integer(size[0], at / "image_size" / 0, min=1)
    h = integer(size[1], at / "image_size" / 1, min=1)
    K = matrix(require(d, "K", at), at / "K", (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
        raise (at / "K").error("expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    dist = vector(require(d, "dist", at), at / "dist")
    if dist.shape[0] not in (4, 5, 8, 12, 14):
        raise (at / "dist").expected("4, 5, 8, 12 or 14 coefficients (OpenCV order)",
                                     d["dist"])
    extra = {k: v for k, v in d.items() if k not in ("camera", "image_size", "K", "dist")}
    return Intrinsics(camera, (w, h), K, dist, extra)


def read_intrinsics(path: str | Path) -> Intrinsics:
    """Read one camera's intrinsics JSON."""
    return parse_intrinsics(read_json(path, kind="intrinsics file"), Where(str(path)))


def read_intrinsics_dir(folder: str | Path) -> dict[str, Intrinsics]:
    """Read every ``<camera>.json`` of a folder; the file name must match its ``camera``."""
    d = Path(folder)
    if not d.is_dir():
        raise FormatError("expected a folder of <camera>.json intrinsics files", file=str(d))
    out = {}
    for f in sorted(d.glob("*.json")):
        intr = read_intrinsics(f)
        if intr.camera != f.stem:
            raise FormatError(f"expected camera {f.stem!r} (the file name), got "
                              f"{intr.camera!r}", file=str(f), field="camera")
        out[intr.camera] = intr
    if not out:
        raise FormatError("no <camera>.json intrinsics files in the folder", file=str(d))
    return out


def write_intrinsics(path: str | Path, intr: Intrinsics) -> None:
    write_json(path, intr.to_json())
