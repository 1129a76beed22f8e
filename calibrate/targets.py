"""Calibration targets named on the command line (design section 5).

``DIR/pattern.json`` (the LCD pattern), ``chessboard:COLSxROWS:SQUARE_M`` (inner corners, as
``cv2.findChessboardCorners``) and ``charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT`` (squares, as
``cv2.aruco.CharucoBoard``, e.g. ``charuco:5x7:0.04:0.03:DICT_5X5_100``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2

from drivers.errors import UsageError

__all__ = ["CharucoTarget", "ChessboardTarget", "PatternTarget", "Target", "parse_target"]


@dataclass(frozen=True)
class ChessboardTarget:
    cols: int
    rows: int
    square_m: float

    @property
    def spec(self) -> str:
        return f"chessboard:{self.cols}x{self.rows}:{self.square_m:g}"


@dataclass(frozen=True)
class CharucoTarget:
    cols: int
    rows: int
    square_m: float
    marker_m: float
    dictionary: str

    @property
    def spec(self) -> str:
        return (f"charuco:{self.cols}x{self.rows}:{self.square_m:g}:{self.marker_m:g}:"
                f"{self.dictionary}")

    def board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)


@dataclass(frozen=True)
class PatternTarget:
    path: Path

    @property
    def spec(self) -> str:
        return str(self.path)


Target = ChessboardTarget | CharucoTarget | PatternTarget

_SIZE = re.compile(r"^(\d+)x(\d+)$")
_EXAMPLES = ("DIR/pattern.json, chessboard:9x6:0.025 or "
             "charuco:5x7:0.04:0.03:DICT_5X5_100")


def _size(text: str, spec: str, what: str) -> tuple[int, int]:
    m = _SIZE.match(text)
    if not m:
        raise UsageError(f"target {spec!r}: expected {what} as COLSxROWS (e.g. 9x6), got "
                         f"{text!r}")
    return int(m.group(1)), int(m.group(2))


def _length(text: str, spec: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not v > 0 or v == float("inf"):
        raise UsageError(f"target {spec!r}: expected {what} as a positive length in metres, "
                         f"got {text!r}")
    return v


def parse_target(spec: str) -> Target:
    """Parse a target spec; a :class:`UsageError` (one line) names what is wrong."""
    kind, _, rest = spec.partition(":")
    if kind == "chessboard":
        parts = rest.split(":")
        if len(parts) != 2:
            raise UsageError(f"target {spec!r}: expected chessboard:COLSxROWS:SQUARE_M "
                             "(inner corners), e.g. chessboard:9x6:0.025")
        cols, rows = _size(parts[0], spec, "the inner corners")
        if cols < 2 or rows < 2 or cols == rows:
            raise UsageError(f"target {spec!r}: expected at least 2x2 inner corners and "
                             "COLS != ROWS (a square board's orientation is ambiguous)")
        return ChessboardTarget(cols, rows, _length(parts[1], spec, "the square size"))
    if kind == "charuco":
        parts = rest.split(":")
        if len(parts) != 4:
            raise UsageError(f"target {spec!r}: expected charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT"
                             ", e.g. charuco:5x7:0.04:0.03:DICT_5X5_100")
        cols, rows = _size(parts[0], spec, "the squares")
        if cols < 2 or rows < 2:
            raise UsageError(f"target {spec!r}: expected at least 2x2 squares")
        square = _length(parts[1], spec, "the square size")
        marker = _length(parts[2], spec, "the marker size")
        if marker >= square:
            raise UsageError(f"target {spec!r}: the marker ({marker:g} m) must be smaller than "
                             f"the square ({square:g} m)")
        name = parts[3]
        if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
            raise UsageError(f"target {spec!r}: unknown ArUco dictionary {name!r} (e.g. "
                             "DICT_4X4_50, DICT_5X5_100, DICT_6X6_250, DICT_APRILTAG_36h11)")
        t = CharucoTarget(cols, rows, square, marker, name)
        n_markers = (cols * rows) // 2
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        if n_markers > d.bytesList.shape[0]:
            raise UsageError(f"target {spec!r}: the board needs {n_markers} markers but "
                             f"{name} has only {d.bytesList.shape[0]}")
        return t
    p = Path(spec)
    if p.is_dir():
        p = p / "pattern.json"
    if p.name.endswith(".json"):
        if not p.is_file():
            raise UsageError(f"target {spec!r}: no such pattern file (make one with "
                             "'rig pattern --out DIR ...')")
        return PatternTarget(p)
    raise UsageError(f"target {spec!r}: expected {_EXAMPLES}")
