"""Validators for data at the API edge (pytransform3d's idea: say expected vs. got).

A :class:`Where` names the place being checked (file, field path, line); each checker returns
the value converted (numpy arrays for matrices) or raises :class:`FormatError` with
``file: field: expected X, got Y``.

>>> at = Where("intrinsics.json")
>>> matrix([[1, 0], [0, 1]], at / "K", (3, 3))
Traceback (most recent call last):
...
drivers.errors.FormatError: intrinsics.json: K: expected a 3x3 matrix, got a 2x2 matrix
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.errors import ConfigError, FormatError

__all__ = [
    "Where", "boolean", "choice", "describe", "integer", "mapping", "matrix", "number",
    "optional", "require", "sequence", "string", "vector",
]


@dataclass(frozen=True)
class Where:
    """A place in a file: ``Where("a.json") / "cameras" / "cam0"`` names field ``cameras.cam0``.

    ``locate`` (optional) maps a field path to a line number, for files (TOML) whose parser
    keeps no positions; ``config=True`` raises :class:`ConfigError` instead of FormatError.
    """

    file: str | None = None
    field: str = ""
    line: int | None = None
    locate: Callable[[str], int | None] | None = None
    config: bool = False

    def __truediv__(self, key: str | int) -> Where:
        part = f"[{key}]" if isinstance(key, int) else str(key)
        if self.field and not isinstance(key, int):
            part = "." + part
        return Where(self.file, self.field + part, None, self.locate, self.config)

    def error(self, message: str) -> FormatError:
        line = self.line
        if line is None and self.locate is not None and self.field:
            line = self.locate(self.field)
        cls = ConfigError if self.config else FormatError
        return cls(message, file=self.file, line=line, field=self.field or None)

    def expected(self, what: str, got: Any) -> FormatError:
        return self.error(f"expected {what}, got {describe(got)}")


def describe(value: Any) -> str:
    """A short description of a value for 'got ...' messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"{str(value).lower()}"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return repr(value) if len(value) <= 40 else f"a string of {len(value)} characters"
    if isinstance(value, Mapping):
        return "an object" if value else "an empty object"
    if isinstance(value, (list, tuple, np.ndarray)):
        try:
            arr = np.asarray(value, dtype=float)
        except (ValueError, TypeError):
            return f"a list of length {len(value)}"
        if arr.ndim == 2:
            return f"a {arr.shape[0]}x{arr.shape[1]} matrix"
        return f"a list of length {len(value)}"
    return type(value).__name__


def require(obj: Mapping, key: str, at: Where) -> Any:
    """``obj[key]``, or an error naming the missing field."""
    if not isinstance(obj, Mapping):
        raise at.expected("an object", obj)
    if key not in obj:
        raise (at / key).error("missing required field")
    return obj[key]


def optional(obj: Mapping, key: str, default: Any = None) -> Any:
    return obj.get(key, default) if isinstance(obj, Mapping) else default


def mapping(value: Any, at: Where) -> Mapping:
    if not isinstance(value, Mapping):
        raise at.expected("an object", value)
    return value


def sequence(value: Any, at: Where, *, min_len: int = 0) -> list:
    if not isinstance(value, (list, tuple)):
        raise at.expected("a list", value)
    if len(value) < min_len:
        raise at.expected(f"a list of at least {min_len} items", value)
    return list(value)


def string(value: Any, at: Where, *, nonempty: bool = True) -> str:
    if not isinstance(value, str) or (nonempty and not value):
        raise at.expected("a non-empty string" if nonempty else "a string", value)
    return value


def boolean(value: Any, at: Where) -> bool:
    if not isinstance(value, bool):
        raise at.expected("true or false", value)
    return value


def number(
    value: Any, at: Where, *, min: float | None = None, max: float | None = None,
    positive: bool = False,
) -> float:
    """A finite real number within the given bounds (inclusive; ``positive`` is > 0)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise at.expected("a number", value)
    v = float(value)
    if not math.isfinite(v):
        raise at.expected("a finite number", value)
    if positive and v <= 0:
        raise at.expected("a positive number", value)
    if min is not None and v < min:
        raise at.expected(f"a number >= {min:g}", value)
    if max is not None and v > max:
        raise at.expected(f"a number <= {max:g}", value)
    return v


def integer(value: Any, at: Where, *, min: int | None = None, max: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise at.expected("an integer", value)
    v = int(value)
    if min is not None and v < min:
        raise at.expected(f"an integer >= {min}", value)
    if max is not None and v > max:
        raise at.expected(f"an integer <= {max}", value)
    return v


def choice(value: Any, at: Where, options: Iterable[str]) -> str:
    opts = list(options)
    if value not in opts:
        raise at.expected("one of " + ", ".join(repr(o) for o in opts), value)
    return value


def vector(value: Any, at: Where, length: int | None = None, *, min_len: int = 0) -> np.ndarray:
    """A 1-D list of finite numbers, as a float array of shape (length,)."""
    what = f"a list of {length} numbers" if length is not None else "a list of numbers"
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise at.expected(what, value)
    try:
        arr = np.asarray(value, dtype=float)
    except (ValueError, TypeError):
        raise at.expected(what, value) from None
    if arr.ndim != 1 or (length is not None and arr.shape[0] != length) or arr.shape[0] < min_len:
        raise at.expected(what, value)
    if any(isinstance(v, bool) for v in value):
        raise at.expected(what, value)
    if not np.all(np.isfinite(arr)):
        raise at.expected("finite numbers", value)
    return arr


def matrix(value: Any, at: Where, shape: tuple[int | None, int | None]) -> np.ndarray:
    """A nested list of finite numbers of the given shape (None: any size on that axis)."""
    rows = "N" if shape[0] is None else str(shape[0])
    cols = "N" if shape[1] is None else str(shape[1])
    what = f"a {rows}x{cols} matrix"
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise at.expected(what, value)
    try:
        arr = np.asarray(value, dtype=float)
    except (ValueError, TypeError):
        raise at.expected(what, value) from None
    if arr.ndim != 2 or any(s is not None and s != g for s, g in zip(shape, arr.shape)):
        raise at.expected(what, value)
    if not np.all(np.isfinite(arr)):
        raise at.expected("finite numbers", value)
    return arr


def rotation(value: Any, at: Where, *, tol: float = 1e-6) -> np.ndarray:
    """A 3x3 rotation matrix (orthonormal, det +1 within ``tol``)."""
    R = matrix(value, at, (3, 3))
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if err > tol or np.linalg.det(R) < 0:
        raise at.error(
            f"expected a rotation matrix (R R^T = I, det +1), got one off by {err:.2g}"
        )
    return R
