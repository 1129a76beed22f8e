"""The recording folder (design section 4, contract): read it, and write it as frames arrive.

::

    REC/recording.json        {"format": "rig-recording", "version": 1,
                               "cameras": {"cam0": {"width": 640, "height": 480}, ...},
                               "meta": {...}}
    REC/<camera>/frames.csv   header "index,timestamp_ns,file"; one row per frame
    REC/<camera>/<file>       any image cv2.imread reads (PNG, JPEG), grey or colour
    REC/heads.csv             optional: "timestamp_ns,head,pan_deg,tilt_deg"

Crash safety of :class:`RecordingWriter`: ``recording.json`` is (re)written atomically whenever
a camera's size becomes known, each image is written atomically *before* its row is appended
to ``frames.csv``, and the CSV files are flushed after every row (fsynced about once a second
and on close). A recording cut short by Ctrl-C, a crash or SIGKILL is therefore valid: at
worst the last CSV line is incomplete, which :class:`Recording` ignores with a warning.
(The CSV files are append-only logs, the one kind of output that cannot go through
``drivers.files.atomic_write``.)
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import os
import re
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.camera import Frame, decode_image
from drivers.errors import FormatError, RigError, UsageError
from drivers.files import read_json, write_bytes, write_json
from drivers.validate import Where, integer, mapping, string

__all__ = [
    "FORMAT", "VERSION", "CameraInfo", "FrameRecord", "HeadSample", "Recording",
    "RecordingWriter", "check_camera_name", "encode_image", "is_recording",
]

log = logging.getLogger(__name__)

FORMAT, VERSION = "rig-recording", 1
MANIFEST = "recording.json"
FRAMES_HEADER = ["index", "timestamp_ns", "file"]
HEADS_HEADER = ["timestamp_ns", "head", "pan_deg", "tilt_deg"]
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
_EXT = {"jpeg": "jpg", "png": "png"}
_FILE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")


@dataclass(frozen=True)
class CameraInfo:
    width: int
    height: int


@dataclass(frozen=True)
class FrameRecord:
    """One row of ``<camera>/frames.csv``; ``path`` is the image file's full path."""

    index: int
    timestamp_ns: int
    file: str
    path: Path


@dataclass(frozen=True)
class HeadSample:
    """One row of ``heads.csv``."""

    timestamp_ns: int
    head: str
    pan_deg: float
    tilt_deg: float


def check_camera_name(name: str) -> str:
    """Camera names become folder names: a letter, then letters, digits, ``_`` or ``-``."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise UsageError(f"camera name {name!r}: expected a letter followed by letters, "
                         "digits, '_' or '-'")
    return name


def is_recording(path: str | os.PathLike) -> bool:
    """True when ``path`` is a folder holding a ``recording.json``."""
    return (Path(path) / MANIFEST).is_file()


# -- reading ---------------------------------------------------------------------------------
class Recording:
    """A recording folder, validated on open.

    Raises
    ------
    FormatError : naming the file (and line, field) of whatever is broken.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise FormatError("no such recording folder", file=str(self.path))
        manifest = self.path / MANIFEST
        doc = read_json(manifest, kind="recording manifest")
        at = Where(str(manifest))
        doc = mapping(doc, at)
        fmt = doc.get("format")
        if fmt != FORMAT:
            raise (at / "format").expected(f"{FORMAT!r}", fmt)
        version = integer(doc.get("version"), at / "version")
        if version != VERSION:
            raise (at / "version").error(f"unsupported version {version} (this rig reads "
                                         f"version {VERSION})")
        if "cameras" not in doc:
            raise (at / "cameras").error("missing required field")
        cams = mapping(doc["cameras"], at / "cameras")
        self.cameras: dict[str, CameraInfo] = {}
        for name, c in cams.items():
            ac = at / "cameras" / name
            if not _NAME.match(name):
                raise ac.error("camera names start with a letter and hold letters, digits, "
                               "_ or -")
            c = mapping(c, ac)
            for k in ("width", "height"):
                if k not in c:
                    raise (ac / k).error("missing required field")
            self.cameras[name] = CameraInfo(integer(c["width"], ac / "width", min=1),
                                            integer(c["height"], ac / "height", min=1))
        self.meta: dict = dict(mapping(doc.get("meta", {}), at / "meta"))
        self._frames: dict[str, list[FrameRecord]] = {}

    def camera(self, name: str) -> CameraInfo:
        """The camera ``name``; an unknown name is a one-line error listing the known ones."""
        if name not in self.cameras:
            known = ", ".join(self.cameras) or "none"
            raise UsageError(f"no camera {name!r} in this recording (cameras: {known})",
                             where=str(self.path))
        return self.cameras[name]

    def frames(self, name: str) -> list[FrameRecord]:
        """The rows of ``<name>/frames.csv`` in file order (validated, cached)."""
        self.camera(name)
        if name not in self._frames:
            self._frames[name] = _read_frames_csv(self.path / name / "frames.csv")
        return self._frames[name]

    def read_bytes(self, record: FrameRecord) -> bytes:
        """The stored image bytes; FormatError naming the file when it is missing."""
        try:
            return record.path.read_bytes()
        except OSError as exc:
            raise FormatError(f"cannot read frame {record.index}: {exc.strerror or exc}",
                              file=str(record.path)) from None

    def read_image(self, record: FrameRecord) -> np.ndarray:
        """The decoded image (grey or BGR uint8); FormatError naming the file when corrupt."""
        data = self.read_bytes(record)
        try:
            return decode_image(data)
        except RigError:
            raise FormatError(f"frame {record.index} is not a readable image",
                              file=str(record.path)) from None

    def heads(self) -> list[HeadSample]:
        """The rows of ``heads.csv`` (empty when the recording has none)."""
        p = self.path / "heads.csv"
        if not p.exists():
            return []
        out = []
        for line, row in _csv_rows(p, HEADS_HEADER):
            at = Where(str(p), line=line)
            try:
                out.append(HeadSample(int(row[0]), string(row[1], at / "head"),
                                      float(row[2]), float(row[3])))
            except ValueError:
                raise at.error(f"expected integer timestamp_ns and numbers pan_deg, tilt_deg, "
                               f"got {','.join(row)!r}") from None
        return out

    def summary(self) -> dict:
        """Per camera: frames, duration, mean fps, index gaps; plus heads and meta."""
        cams = {}
        for name, info in self.cameras.items():
            rows = self.frames(name)
            stamps = np.array([r.timestamp_ns for r in rows], dtype=np.int64)
            idx = np.array([r.index for r in rows], dtype=np.int64)
            dur_s = float(stamps[-1] - stamps[0]) / 1e9 if len(rows) > 1 else 0.0
            cams[name] = {
                "width": info.width, "height": info.height, "frames": len(rows),
                "duration_s": dur_s,
                "fps": (len(rows) - 1) / dur_s if dur_s > 0 else None,
                "dropped": int(np.sum(np.maximum(np.diff(idx) - 1, 0))) if len(rows) > 1 else 0,
                "first_timestamp_ns": int(stamps[0]) if len(rows) else None,
            }
        heads = self.heads()
        return {"path": str(self.path), "cameras": cams, "head_samples": len(heads),
                "heads": sorted({h.head for h in heads}), "meta": self.meta}


def _csv_rows(p: Path, header: list[str]):
    """Yield (line number, row) of a CSV log; a cut-off last line is skipped with a warning."""
    try:
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise FormatError("missing file", file=str(p)) from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"not UTF-8 text (byte {exc.start})", file=str(p)) from None
    except OSError as exc:
        raise FormatError(f"cannot read: {exc.strerror}", file=str(p)) from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    elif lines:
        # no newline at the end: the writer was stopped mid-row (crash); drop the fragment
        log.warning("%s: ignoring the incomplete last line %d (recording cut short)",
                    p, len(lines))
        lines.pop()
    if not lines:
        raise FormatError(f"empty file, expected the header {','.join(header)!r}", file=str(p),
                          line=1)
    got = [h.strip() for h in lines[0].split(",")]
    if got != header:
        raise FormatError(f"expected the header {','.join(header)!r}, got {lines[0]!r}",
                          file=str(p), line=1, field="header")
    for no, row in enumerate(csv.reader(lines[1:]), 2):
        if not row:
            continue
        if len(row) != len(header):
            raise FormatError(f"expected {len(header)} columns ({','.join(header)}), got "
                              f"{len(row)}", file=str(p), line=no)
        yield no, [c.strip() for c in row]


def _read_frames_csv(p: Path) -> list[FrameRecord]:
    out: list[FrameRecord] = []
    for no, (index, stamp, file) in _csv_rows(p, FRAMES_HEADER):
        for fld, v in (("index", index), ("timestamp_ns", stamp)):
            if not re.fullmatch(r"-?\d+", v):
                raise FormatError(f"expected an integer, got {v!r}", file=str(p), line=no,
                                  field=fld)
        if not file or "/" in file or "\\" in file or file.startswith("."):
            raise FormatError(f"expected a file name in the camera folder, got {file!r}",
                              file=str(p), line=no, field="file")
        out.append(FrameRecord(int(index), int(stamp), file, p.parent / file))
    return out


# -- writing ---------------------------------------------------------------------------------
def encode_image(image: np.ndarray, fmt: str, *, jpeg_quality: int = 95,
                 png_level: int = 1) -> bytes:
    """Encode a grey/BGR uint8 image as ``"png"`` (lossless) or ``"jpeg"``."""
    if fmt == "png":
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, png_level])
    elif fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    else:
        raise UsageError(f"image format must be png or jpeg, got {fmt!r}")
    if not ok:
        raise RigError(f"cannot encode a {image.shape} {image.dtype} image as {fmt}")
    return buf.tobytes()


@dataclass
class _CameraLog:
    folder: Path
    csv: io.TextIOWrapper
    pending: deque = field(default_factory=deque)   # (Future, index, stamp, file), in order
    width: int | None = None
    height: int | None = None
    written: int = 0


class RecordingWriter:
    """Stream frames into a recording folder (design section 4) as they arrive.

    Frames are encoded (unless they carry ``encoded`` bytes, which are stored as they came)
    and written by a small thread pool; at most ``max_pending`` frames wait in memory, after
    which :meth:`write` blocks (a live camera's grab thread then drops frames, which shows as
    index gaps). Rows reach ``frames.csv`` in the order frames were given.

    Parameters
    ----------
    path : the folder; created; an existing recording is refused unless ``overwrite``.
    image_format : ``"png"`` (lossless, slow) or ``"jpeg"`` for frames that come decoded.
    meta : stored under ``"meta"`` in ``recording.json``.
    workers : frames encoded at once (OpenCV releases the GIL while encoding); about the
        number of cores.
    io_threads : files written at once. Each image is fsynced (atomic_write), which can take
        tens of ms on a busy disk; several writers in flight keep that off the frame rate.
    """

    def __init__(self, path: str | os.PathLike, *, image_format: str = "png",
                 meta: dict | None = None, workers: int = 2, max_pending: int = 16,
                 jpeg_quality: int = 95, png_level: int = 1, overwrite: bool = False,
                 io_threads: int = 8) -> None:
        if image_format not in _EXT:
            raise UsageError(f"image format must be png or jpeg, got {image_format!r}")
        self.path = Path(path)
        if self.path.exists() and any(self.path.iterdir()) and not overwrite:
            raise UsageError("output folder exists and is not empty (choose another --out)",
                             where=str(self.path))
        self.path.mkdir(parents=True, exist_ok=True)
        self.image_format = image_format
        self.meta = dict(meta or {})
        self._enc = {"jpeg_quality": jpeg_quality, "png_level": png_level}
        self._cams: dict[str, _CameraLog] = {}
        self._encoders = threading.BoundedSemaphore(max(1, workers))
        self._pool = ThreadPoolExecutor(max_workers=max(1, workers) + max(1, io_threads),
                                        thread_name_prefix="rec-writer")
        max_pending = max(max_pending, workers + io_threads)
        self._slots = threading.BoundedSemaphore(max(1, max_pending))
        self._heads: io.TextIOWrapper | None = None
        self._last_sync = time.monotonic()
        self._lock = threading.Lock()
        self._closed = False
        self._write_manifest()

    # public ------------------------------------------------------------------------------
    def add_camera(self, name: str, width: int | None = None,
                   height: int | None = None) -> None:
        """Declare a camera (its size may come with its first frame)."""
        with self._lock:
            self._add_camera(name, width, height)

    def write(self, frame: Frame, *, file: str | None = None) -> None:
        """Queue ``frame`` for writing (blocks while ``max_pending`` frames are in flight).

        ``file`` names the image file in the camera folder (default ``<index>.png|jpg``).
        """
        if self._closed:
            raise RigError("recording writer is closed", where=str(self.path))
        w, h = frame.size
        with self._lock:
            cam = self._cams.get(frame.camera) or self._add_camera(frame.camera, w, h)
            if cam.width is None:
                cam.width, cam.height = w, h
                self._write_manifest()
            elif (cam.width, cam.height) != (w, h):
                raise RigError(f"frame {frame.index} is {w}x{h}, the camera recorded "
                               f"{cam.width}x{cam.height} so far", where=frame.camera)
            enc = frame.encoding if frame.encoded is not None else self.image_format
            if file is None:
                file = f"{frame.index:06d}.{_EXT.get(enc or '', 'png')}"
            elif not _FILE.match(file):
                raise UsageError(f"frame file name {file!r}: expected a plain file name")
        self._slots.acquire()
        try:
            fut = self._pool.submit(self._store, cam.folder / file, frame)
        except BaseException:
            self._slots.release()
            raise
        fut.add_done_callback(lambda _f: self._slots.release())
        with self._lock:
            cam.pending.append((fut, frame.index, frame.stamp_ns, file))
            self._commit(cam, wait=False)

    def write_head(self, timestamp_ns: int, head: str, pan_deg: float, tilt_deg: float) -> None:
        """Append one ``heads.csv`` row (angles in degrees, stored exactly)."""
        with self._lock:
            if self._heads is None:
                self._heads = self._open_csv(self.path / "heads.csv", HEADS_HEADER)
            self._heads.write(f"{int(timestamp_ns)},{head},{float(pan_deg)!r},"
                              f"{float(tilt_deg)!r}\n")
            self._heads.flush()
            self._maybe_sync()

    def counts(self) -> dict[str, int]:
        """Frames committed to ``frames.csv`` so far, per camera."""
        with self._lock:
            return {n: c.written for n, c in self._cams.items()}

    def close(self) -> None:
        """Wait for queued frames, flush and fsync everything (idempotent)."""
        if self._closed:
            return
        self._closed = True
        error: BaseException | None = None
        try:
            with self._lock:
                for cam in self._cams.values():
                    try:
                        self._commit(cam, wait=True)
                    except Exception as exc:  # keep closing the other cameras
                        error = error or exc
        finally:
            self._pool.shutdown(wait=True)
            with self._lock:
                for f in [c.csv for c in self._cams.values()] + [self._heads]:
                    if f is not None and not f.closed:
                        f.flush()
                        os.fsync(f.fileno())
                        f.close()
                self._write_manifest()
        if error is not None:
            raise error

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # internals ---------------------------------------------------------------------------
    def _add_camera(self, name: str, width: int | None, height: int | None) -> _CameraLog:
        check_camera_name(name)
        if name in self._cams:
            return self._cams[name]
        folder = self.path / name
        folder.mkdir(parents=True, exist_ok=True)
        cam = _CameraLog(folder, self._open_csv(folder / "frames.csv", FRAMES_HEADER),
                         width=width, height=height)
        self._cams[name] = cam
        if width is not None:
            self._write_manifest()
        return cam

    @staticmethod
    def _open_csv(p: Path, header: list[str]) -> io.TextIOWrapper:
        f = open(p, "x", encoding="utf-8", newline="")  # noqa: SIM115 (kept open: a log)
        f.write(",".join(header) + "\n")
        f.flush()
        return f

    def _store(self, path: Path, frame: Frame) -> None:
        data = frame.encoded
        if data is None:
            with self._encoders:   # CPU-bound: at most `workers` at once
                data = encode_image(frame.image, self.image_format, **self._enc)
        write_bytes(path, data)

    def _commit(self, cam: _CameraLog, *, wait: bool) -> None:
        # Rows go out in submission order, each only after its image is on disk.
        while cam.pending and (wait or cam.pending[0][0].done()):
            fut, index, stamp, file = cam.pending.popleft()
            fut_result(fut, cam.folder / file)
            cam.csv.write(f"{index},{stamp},{file}\n")
            cam.written += 1
        cam.csv.flush()
        self._maybe_sync()

    def _maybe_sync(self) -> None:
        # fsync can take tens of ms: never in the caller's (a camera loop's) thread
        now = time.monotonic()
        if now - self._last_sync > 1.0 and not self._closed:
            self._last_sync = now
            fds = [f.fileno() for f in [c.csv for c in self._cams.values()] + [self._heads]
                   if f is not None and not f.closed]
            self._pool.submit(_fsync_all, fds)

    def _write_manifest(self) -> None:
        cams = {n: {"width": c.width, "height": c.height}
                for n, c in self._cams.items() if c.width is not None}
        doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "cameras": cams,
                               "meta": self.meta}
        write_json(self.path / MANIFEST, doc)


def _fsync_all(fds: list[int]) -> None:
    for fd in fds:
        with contextlib.suppress(OSError):   # closed meanwhile: close() fsyncs itself
            os.fsync(fd)


def fut_result(fut: Future, path: Path) -> None:
    """The result of a frame-writing future, with the file named on failure."""
    try:
        fut.result()
    except RigError:
        raise
    except Exception as exc:
        raise RigError(f"cannot write frame: {exc}", where=str(path)) from exc
