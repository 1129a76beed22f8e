"""Atomic output files and checked JSON input.

Every output the rig writes goes through :func:`atomic_write`: the data goes to a temporary file
in the same folder, is fsynced, and only then renamed over the target. A failed or interrupted
write (exception, Ctrl-C, SIGKILL, full disk) never leaves a half-written file and never clobbers
the file that was there before.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from drivers.errors import FormatError, RigError

__all__ = ["atomic_write", "read_json", "to_jsonable", "write_bytes", "write_json", "write_text"]


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **open_kw: Any) -> Iterator[IO]:
    """Open a temporary file beside ``path``; on a clean exit rename it to ``path``.

    Parameters
    ----------
    path : target file; its folder must exist (it is created if missing).
    mode : ``"w"`` (text, UTF-8) or ``"wb"``.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise RigError(f"cannot write: {exc.strerror or exc}", where=str(target)) from exc
    try:
        kw = {"encoding": "utf-8"} if mode == "w" else {}
        kw.update(open_kw)
        with os.fdopen(fd, mode, **kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, FileNotFoundError):
            raise RigError(f"cannot write: {exc.strerror or exc}", where=str(target)) from exc
        raise
    _fsync_dir(target.parent)


def _fsync_dir(folder: Path) -> None:
    # The rename is durable only once the directory entry is on disk.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)


def to_jsonable(obj: Any) -> Any:
    """Convert numpy arrays and scalars (recursively) to plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 2) -> None:
    """Serialise ``obj`` (numpy allowed) fully in memory, then write it atomically.

    Serialising first means a value JSON cannot hold fails before the file is touched.
    """
    text = json.dumps(to_jsonable(obj), indent=indent, allow_nan=False) + "\n"
    write_text(path, text)


def read_json(path: str | os.PathLike, *, kind: str = "JSON file") -> Any:
    """Read a JSON file, turning every failure into a one-line :class:`FormatError`."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FormatError(f"no such {kind}", file=str(p)) from None
    except IsADirectoryError:
        raise FormatError(f"expected a {kind}, got a folder", file=str(p)) from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"not UTF-8 text (byte {exc.start})", file=str(p)) from None
    except OSError as exc:
        raise FormatError(f"cannot read: {exc.strerror}", file=str(p)) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(
            f"invalid JSON: {exc.msg} (column {exc.colno})", file=str(p), line=exc.lineno
        ) from None
