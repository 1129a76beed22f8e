"""The LCD calibration pattern: a seeded, non-repeating, multi-scale texture dense in SIFT features.

The pattern is band-limited noise summed over octaves (each octave: random values on a grid
``2**o`` pixels apart, smoothly interpolated), so it has blob-like structure at every scale a
camera may see it at: SIFT finds keypoints whether the screen fills the view or a quarter of it,
and the sub-pixel alignment (:mod:`calibrate.refine`) has gradients at every pyramid level.
Seeded noise never repeats, so every descriptor is distinctive.

Files (design section 4): ``DIR/pattern.png``, ``DIR/pattern.json``
``{"image": "pattern.png", "width_px": W, "height_px": H, "pixel_pitch_mm": P, ...}`` and the
feature database ``DIR/pattern_features.npz`` (see :class:`PatternDB`).
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.errors import FormatError, UsageError
from drivers.files import read_json, write_bytes, write_json
from drivers.validate import Where, integer, mapping, number, require, string

__all__ = ["Pattern", "PatternDB", "build_db", "generate_pattern", "read_pattern",
           "write_pattern"]

DB_FILE = "pattern_features.npz"
DB_VERSION = 4
# Pattern pyramid levels (factor 2 each) whose SIFT features form the database: the camera sees
# the pattern minified, by 1.5x to 12x at sensible distances (and the detector runs SIFT at half
# the frame's resolution), so level 0's many fine features would never match.
DB_LEVELS = (1, 2, 3, 4)


@dataclass
class Pattern:
    """A pattern image (H, W) uint8 shown 1:1 on a screen of ``pixel_pitch_mm`` pixels."""

    image: np.ndarray
    pixel_pitch_mm: float
    seed: int = 0
    folder: Path | None = None

    @property
    def size_px(self) -> tuple[int, int]:
        return int(self.image.shape[1]), int(self.image.shape[0])

    @property
    def pixel_pitch_m(self) -> float:
        return self.pixel_pitch_mm * 1e-3

    def object_points(self, xy_px: np.ndarray) -> np.ndarray:
        """Pattern pixel coordinates (N, 2) -> points on the screen plane (N, 3) in metres."""
        # Texture pixel (i, j) is the square centred at ((j + 0.5) p, (i + 0.5) p): the screen
        # plane origin is the outer corner of the top-left pixel.
        xy = (np.asarray(xy_px, np.float64).reshape(-1, 2) + 0.5) * self.pixel_pitch_m
        return np.column_stack([xy, np.zeros(len(xy))])

    def to_json(self) -> dict:
        w, h = self.size_px
        return {"image": "pattern.png", "width_px": w, "height_px": h,
                "pixel_pitch_mm": self.pixel_pitch_mm, "seed": self.seed,
                "generator": "rig multi-scale noise v1"}


def generate_pattern(width_px: int, height_px: int, pixel_pitch_mm: float, *,
                     seed: int = 0) -> Pattern:
    """A seeded multi-scale noise pattern of ``height_px`` x ``width_px`` pixels."""
    if width_px < 64 or height_px < 64:
        raise UsageError(f"pattern must be at least 64x64 pixels, got {width_px}x{height_px}")
    if not pixel_pitch_mm > 0:
        raise UsageError(f"pixel pitch must be positive, got {pixel_pitch_mm} mm")
    rng = np.random.default_rng(seed)
    acc = np.zeros((height_px, width_px), np.float64)
    # Octaves from 2 px up to ~1/8 of the short side. Equal amplitude per octave ("pink"
    # weighting in 2D) keeps features at every scale.
    top = max(2, int(np.log2(min(width_px, height_px) / 8)))
    for o in range(1, top + 1):
        step = 2**o
        gh, gw = height_px // step + 3, width_px // step + 3
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        up = cv2.resize(grid, (gw * step, gh * step), interpolation=cv2.INTER_CUBIC)
        acc += up[step:step + height_px, step:step + width_px]
    acc = (acc - acc.mean()) / acc.std()
    # Soft saturation: high contrast while keeping gradients (no flat clipped plateaus).
    img = 127.5 + 127.0 * np.tanh(0.9 * acc)
    return Pattern(np.clip(np.round(img), 0, 255).astype(np.uint8), float(pixel_pitch_mm), seed)


@dataclass
class PatternDB:
    """SIFT features of a pattern, per pyramid level, in level-0 pattern pixel coordinates.

    ``xy`` (N, 2) float32, ``size`` (N,) keypoint diameter in level-0 pixels, ``level`` (N,)
    int8, ``desc`` (N, 128) float32 (SIFT's values are whole numbers 0-255; stored as uint8).
    """

    xy: np.ndarray
    size: np.ndarray
    level: np.ndarray
    desc: np.ndarray


def _sift() -> cv2.SIFT:
    return cv2.SIFT_create(nfeatures=0, contrastThreshold=0.03)


def build_db(pattern: Pattern, levels: tuple[int, ...] = DB_LEVELS) -> PatternDB:
    """SIFT on the pattern at each pyramid level (keypoints mapped back to level 0)."""
    sift = _sift()
    img = pattern.image
    xs, sizes, lv, descs = [], [], [], []
    for level in range(max(levels) + 1):
        if level in levels:
            kps, desc = sift.detectAndCompute(img, None)
            if kps:
                f = 2.0**level
                pts = np.array([k.pt for k in kps], np.float64)
                # cv2.pyrDown centres level pixel i on level-0 pixel 2 i.
                xs.append((f * pts).astype(np.float32))
                sizes.append(np.array([k.size for k in kps], np.float32) * f)
                lv.append(np.full(len(kps), level, np.int8))
                descs.append(desc.astype(np.float32))
        img = cv2.pyrDown(img)
    if not xs:
        raise FormatError("the pattern has no SIFT features", file="pattern.png")
    return PatternDB(np.concatenate(xs), np.concatenate(sizes), np.concatenate(lv),
                     np.concatenate(descs))


def write_pattern(folder: str | Path, pattern: Pattern) -> PatternDB:
    """Write ``pattern.png``, ``pattern.json`` and the feature database into ``folder``."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", pattern.image)
    if not ok:
        raise FormatError("could not encode the pattern PNG", file=str(d / "pattern.png"))
    write_bytes(d / "pattern.png", png.tobytes())
    write_json(d / "pattern.json", pattern.to_json())
    db = build_db(pattern)
    _write_db(d / DB_FILE, db, pattern)
    pattern.folder = d
    return db


def _fingerprint(pattern: Pattern) -> np.ndarray:
    # Ties the cached database to the exact image it was computed from.
    img = pattern.image
    return np.array([img.shape[0], img.shape[1], int(img.astype(np.int64).sum()),
                     int(img[::7, ::5].astype(np.int64).sum()), DB_VERSION], np.int64)


def _write_db(path: Path, db: PatternDB, pattern: Pattern) -> None:
    buf = io.BytesIO()
    desc = np.clip(np.round(db.desc), 0, 255).astype(np.uint8)
    np.savez_compressed(buf, xy=db.xy, size=db.size, level=db.level, desc=desc,
                        fingerprint=_fingerprint(pattern))
    write_bytes(path, buf.getvalue())


def load_db(pattern: Pattern) -> PatternDB:
    """The pattern's cached feature database; rebuilt (and re-cached if writable) when stale."""
    if pattern.folder is not None:
        path = pattern.folder / DB_FILE
        try:
            with np.load(path) as z:
                if np.array_equal(z["fingerprint"], _fingerprint(pattern)):
                    return PatternDB(z["xy"], z["size"], z["level"], z["desc"].astype(np.float32))
        except (OSError, KeyError, ValueError):
            pass
        db = build_db(pattern)
        with contextlib.suppress(OSError):  # a read-only pattern folder: just don't cache
            _write_db(path, db, pattern)
        return db
    return build_db(pattern)


def read_pattern(path: str | Path) -> Pattern:
    """Read ``DIR/pattern.json`` (or ``DIR``) and its image."""
    p = Path(path)
    if p.is_dir():
        p = p / "pattern.json"
    at = Where(str(p))
    doc = mapping(read_json(p, kind="pattern file"), at)
    image = string(require(doc, "image", at), at / "image")
    w = integer(require(doc, "width_px", at), at / "width_px", min=1)
    h = integer(require(doc, "height_px", at), at / "height_px", min=1)
    pitch = number(require(doc, "pixel_pitch_mm", at), at / "pixel_pitch_mm")
    if not pitch > 0:
        raise (at / "pixel_pitch_mm").expected("a positive pitch in mm", pitch)
    img_path = p.parent / image
    img = cv2.imread(str(img_path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FormatError("cannot read the pattern image", file=str(img_path))
    if img.shape != (h, w):
        raise (at / "width_px").error(f"expected the image to be {w}x{h}, "
                                      f"got {img.shape[1]}x{img.shape[0]}")
    seed = doc.get("seed", 0)
    return Pattern(img, float(pitch), int(seed) if isinstance(seed, int) else 0, p.parent)
