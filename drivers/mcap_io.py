"""Recordings as MCAP files that open in Foxglove, and back (lossless).

Layout (JSON message encoding, JSON-schema schemas):

- topic ``/<camera>/image``: ``foxglove.CompressedImage`` ``{"timestamp": {"sec", "nsec"},
  "frame_id": camera, "data": base64, "format": "jpeg" | "png"}``; the stored image bytes go
  in unchanged. The MCAP ``sequence`` and the extra fields ``index`` and ``file`` keep the
  frame index and file name, so folder -> MCAP -> folder gives back the same folder.
  Reading also accepts ``foxglove.RawImage`` (``mono8``, ``bgr8``, ``rgb8``) from other tools.
- topic ``/heads/<head>``: ``rig.HeadJointState`` (after ROS ``sensor_msgs/JointState``):
  ``{"timestamp", "head", "name": ["pan", "tilt"], "position": [rad, rad], "pan_deg",
  "tilt_deg"}``; the degrees are kept exactly.
- metadata record ``rig-recording``: ``{"recording.json": <the manifest as JSON text>}``.

Message log and publish times are the frame's ``timestamp_ns``. ``rig record --format mcap``
writes 256 kB chunks, so a recorder killed mid-way loses at most the last chunk (a few
frames); the importer reads such a cut-off file up to its last complete chunk.
"""

from __future__ import annotations

import base64
import json
import logging
import math
import os
import re
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from struct import error as struct_error
from typing import Any

import numpy as np

from drivers.camera import Frame, encoding_of
from drivers.errors import FormatError, UsageError
from drivers.files import atomic_write
from drivers.recording import (
    FORMAT,
    MANIFEST,
    VERSION,
    Recording,
    RecordingWriter,
    check_camera_name,
    encode_image,
)

__all__ = ["SCHEMAS", "McapRecordingWriter", "folder_to_mcap", "mcap_to_folder"]

log = logging.getLogger(__name__)

_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
SCHEMAS: dict[str, dict] = {
    "foxglove.CompressedImage": {
        "title": "foxglove.CompressedImage", "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
        },
    },
    "foxglove.RawImage": {
        "title": "foxglove.RawImage", "description": "A raw image", "type": "object",
        "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"},
            "width": {"type": "integer", "minimum": 0}, "height": {"type": "integer",
                                                                   "minimum": 0},
            "encoding": {"type": "string"}, "step": {"type": "integer", "minimum": 0},
            "data": {"type": "string", "contentEncoding": "base64"},
        },
    },
    "rig.HeadJointState": {
        "title": "rig.HeadJointState",
        "description": "Pan and tilt of one head (after sensor_msgs/JointState)",
        "type": "object",
        "properties": {
            "timestamp": _TIME, "head": {"type": "string"},
            "name": {"type": "array", "items": {"type": "string"}},
            "position": {"type": "array", "items": {"type": "number"}},
            "pan_deg": {"type": "number"}, "tilt_deg": {"type": "number"},
        },
    },
}
_RAW_ENCODINGS = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3, "8UC3": 3}


def _stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _image_msg(camera: str, frame_index: int, stamp_ns: int, data: bytes, fmt: str,
               file: str | None) -> bytes:
    msg = {"timestamp": _stamp(stamp_ns), "frame_id": camera,
           "data": base64.b64encode(data).decode("ascii"), "format": fmt,
           "index": int(frame_index)}
    if file:
        msg["file"] = file
    return json.dumps(msg).encode()


def _head_msg(stamp_ns: int, head: str, pan_deg: float, tilt_deg: float) -> bytes:
    return json.dumps({"timestamp": _stamp(stamp_ns), "head": head, "name": ["pan", "tilt"],
                       "position": [math.radians(pan_deg), math.radians(tilt_deg)],
                       "pan_deg": float(pan_deg), "tilt_deg": float(tilt_deg)}).encode()


class _McapSink:
    """An mcap Writer with our schemas and one channel per camera/head."""

    def __init__(self, stream: Any, chunk_size: int = 1 << 20) -> None:
        from mcap.writer import Writer
        self._w = Writer(stream, chunk_size=chunk_size)
        self._w.start(profile="", library="rig")
        self._schema = {name: self._w.register_schema(name, "jsonschema",
                                                      json.dumps(s).encode())
                        for name, s in SCHEMAS.items()}
        self._channels: dict[str, int] = {}

    def _channel(self, topic: str, schema: str) -> int:
        if topic not in self._channels:
            self._channels[topic] = self._w.register_channel(topic, "json",
                                                             self._schema[schema])
        return self._channels[topic]

    def image(self, camera: str, index: int, stamp_ns: int, data: bytes, fmt: str,
              file: str | None = None) -> None:
        ch = self._channel(f"/{camera}/image", "foxglove.CompressedImage")
        self._w.add_message(ch, log_time=int(stamp_ns), publish_time=int(stamp_ns),
                            sequence=int(index) & 0xFFFFFFFF,
                            data=_image_msg(camera, index, stamp_ns, data, fmt, file))

    def head(self, stamp_ns: int, head: str, pan_deg: float, tilt_deg: float) -> None:
        ch = self._channel(f"/heads/{head}", "rig.HeadJointState")
        self._w.add_message(ch, log_time=int(stamp_ns), publish_time=int(stamp_ns),
                            data=_head_msg(stamp_ns, head, pan_deg, tilt_deg))

    def manifest(self, doc: dict) -> None:
        self._w.add_metadata("rig-recording", {MANIFEST: json.dumps(doc)})

    def finish(self) -> None:
        self._w.finish()


def folder_to_mcap(rec_path: str | os.PathLike, out: str | os.PathLike, *,
                   progress=None) -> dict:
    """Export a recording folder to one MCAP file (written atomically). Returns counts."""
    rec = Recording(rec_path)
    counts = {}
    with atomic_write(out, "wb") as f:
        sink = _McapSink(f)
        sink.manifest({"format": FORMAT, "version": VERSION,
                       "cameras": {n: {"width": c.width, "height": c.height}
                                   for n, c in rec.cameras.items()}, "meta": rec.meta})
        for name in rec.cameras:
            rows = rec.frames(name)
            for r in rows:
                data = rec.read_bytes(r)
                fmt = encoding_of(data)
                if fmt is None:
                    raise FormatError(f"frame {r.index} is neither PNG nor JPEG",
                                      file=str(r.path))
                sink.image(name, r.index, r.timestamp_ns, data, fmt, r.file)
                if progress:
                    progress(1)
            counts[name] = len(rows)
        heads = rec.heads()
        for h in heads:
            sink.head(h.timestamp_ns, h.head, h.pan_deg, h.tilt_deg)
        sink.finish()
    return {"frames": counts, "head_samples": len(heads)}


def mcap_to_folder(mcap_path: str | os.PathLike, out: str | os.PathLike, *,
                   progress=None) -> dict:
    """Import an MCAP file (ours, or images from other tools) into a recording folder.

    The file is read as a stream, so an MCAP cut short (a recorder killed before writing its
    summary) gives every message up to the last complete chunk, with a warning.
    """
    p = Path(mcap_path)
    try:
        stream = open(p, "rb")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise FormatError(f"cannot read: {exc.strerror or exc}", file=str(p)) from None
    with stream:
        return _import(stream, p, Path(out), progress)


def _records(stream: Any, p: Path):
    """(schema name, topic, Message) of every message, and Metadata records, in file order."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}
    n = 0
    try:
        for r in StreamReader(stream, record_size_limit=1 << 31).records:
            n += 1
            if isinstance(r, Schema):
                schemas[r.id] = r.name
            elif isinstance(r, Channel):
                channels[r.id] = (r.topic, r.schema_id)
            elif isinstance(r, Message):
                topic, sid = channels.get(r.channel_id, ("?", 0))
                yield schemas.get(sid, ""), topic, r
            elif isinstance(r, Metadata):
                yield "metadata", "", r
    except EndOfFile:
        if n <= 1:
            raise FormatError("empty or truncated MCAP file", file=str(p)) from None
        log.warning("%s: the MCAP file is cut short (a recording stopped by a crash?); "
                    "imported what was complete", p)
    except (McapError, ValueError, struct_error) as exc:
        if n == 0:
            raise FormatError(f"not an MCAP file ({type(exc).__name__})", file=str(p)) from None
        log.warning("%s: corrupt MCAP data after record %d (%s: %s); imported what came "
                    "before", p, n, type(exc).__name__, exc)


def _import(stream: Any, p: Path, out: Path, progress) -> dict:
    counts: dict[str, int] = {}
    heads = 0
    manifest: dict | None = None
    with RecordingWriter(out, meta={"imported_from": str(p)}) as w:
        for sname, topic, message in _records(stream, p):
            if sname == "metadata":
                if message.name == "rig-recording" and MANIFEST in message.metadata:
                    try:
                        manifest = json.loads(message.metadata[MANIFEST])
                    except ValueError:
                        raise FormatError("the rig-recording metadata is not JSON",
                                          file=str(p)) from None
                continue
            if sname not in SCHEMAS:
                continue
            try:
                msg = json.loads(message.data)
                if not isinstance(msg, dict):
                    raise ValueError
            except (ValueError, UnicodeDecodeError):
                raise FormatError(f"message on {topic} at {message.log_time} ns is not a "
                                  "JSON object", file=str(p)) from None
            if sname == "rig.HeadJointState":
                w.write_head(message.log_time, *_head_fields(msg, topic, message.log_time, p))
                heads += 1
                continue
            camera = _camera_name(msg.get("frame_id") or topic)
            index = msg.get("index", counts.get(camera, 0))
            if not isinstance(index, int):
                raise FormatError(f"image on {topic} at {message.log_time} ns: index "
                                  f"{index!r} is not an integer", file=str(p))
            frame = _frame(sname, msg, camera, index, message.log_time, p, topic)
            file = msg.get("file") if isinstance(msg.get("file"), str) else None
            w.write(frame, file=file)
            counts[camera] = counts.get(camera, 0) + 1
            if progress:
                progress(1)
        if manifest is not None and isinstance(manifest.get("meta"), dict):
            w.meta = dict(manifest["meta"])
    return {"frames": counts, "head_samples": heads}


def _head_fields(msg: dict, topic: str, stamp_ns: int, p: Path) -> tuple[str, float, float]:
    try:
        head = str(msg.get("head") or topic.rsplit("/", 1)[-1])
        if "pan_deg" in msg:
            return head, float(msg["pan_deg"]), float(msg["tilt_deg"])
        return head, math.degrees(msg["position"][0]), math.degrees(msg["position"][1])
    except (KeyError, IndexError, TypeError, ValueError):
        raise FormatError(f"joint state on {topic} at {stamp_ns} ns has no pan/tilt",
                          file=str(p)) from None


def _camera_name(s: str) -> str:
    name = s.strip("/").split("/")[0] if "/" in s else s
    name = re.sub(r"[^A-Za-z0-9_-]", "_", name) or "cam"
    if not name[0].isalpha():
        name = "cam" + name
    return check_camera_name(name)


def _frame(sname: str, msg: dict, camera: str, index: int, stamp_ns: int, p: Path,
           topic: str) -> Frame:
    try:
        data = base64.b64decode(msg["data"], validate=True)
    except (KeyError, ValueError, TypeError):
        raise FormatError(f"image on {topic} at {stamp_ns} ns has no valid base64 data",
                          file=str(p)) from None
    if sname == "foxglove.CompressedImage":
        fmt = encoding_of(data)
        if fmt is None:
            raise FormatError(f"image on {topic} at {stamp_ns} ns is neither JPEG nor PNG "
                              f"(format {msg.get('format')!r})", file=str(p))
        return Frame(None, stamp_ns, index, camera, encoded=data, encoding=fmt)
    enc = msg.get("encoding")
    if enc not in _RAW_ENCODINGS:
        raise FormatError(f"RawImage encoding {enc!r} on {topic} is not supported "
                          f"(supported: {', '.join(_RAW_ENCODINGS)})", file=str(p))
    ch = _RAW_ENCODINGS[enc]
    try:
        w, h = int(msg["width"]), int(msg["height"])
        step = int(msg.get("step", w * ch))
        rows = np.frombuffer(data, np.uint8)[:h * step].reshape(h, step)
    except (KeyError, ValueError, TypeError):
        raise FormatError(f"RawImage on {topic} at {stamp_ns} ns: width/height/step do not "
                          f"match {len(data)} bytes of data", file=str(p)) from None
    img = rows[:, :w * ch].reshape(h, w, ch) if ch == 3 else rows[:, :w]
    if enc == "rgb8":
        img = img[:, :, ::-1]
    return Frame(np.ascontiguousarray(img), stamp_ns, index, camera)


class McapRecordingWriter:
    """Stream frames straight into an MCAP file (``rig record --format mcap``).

    Same calls as :class:`~drivers.recording.RecordingWriter` (``add_camera``, ``write``,
    ``write_head``, ``counts``, ``close``). Decoded frames are encoded by a thread pool;
    messages are written in the order frames were given. On close (also after Ctrl-C) the
    manifest and the MCAP summary are written.
    """

    def __init__(self, path: str | os.PathLike, *, image_format: str = "png",
                 meta: dict | None = None, workers: int = 2, max_pending: int = 16,
                 jpeg_quality: int = 95, png_level: int = 1, overwrite: bool = False) -> None:
        if image_format not in ("png", "jpeg"):
            raise UsageError(f"image format must be png or jpeg, got {image_format!r}")
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise UsageError("output file exists (choose another --out)", where=str(self.path))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")  # noqa: SIM115 (a stream, closed in close())
        # small chunks: a recorder killed mid-way loses at most ~256 kB of frames
        self._sink = _McapSink(self._f, chunk_size=1 << 18)
        self.image_format, self.meta = image_format, dict(meta or {})
        self._enc = {"jpeg_quality": jpeg_quality, "png_level": png_level}
        self._sizes: dict[str, tuple[int | None, int | None]] = {}
        self._counts: dict[str, int] = {}
        self._pending: deque = deque()
        self._pool = ThreadPoolExecutor(max_workers=max(1, workers),
                                        thread_name_prefix="mcap-writer")
        self._slots = threading.BoundedSemaphore(max(1, max_pending))
        self._lock = threading.Lock()
        self._closed = False

    def add_camera(self, name: str, width: int | None = None,
                   height: int | None = None) -> None:
        check_camera_name(name)
        with self._lock:
            self._sizes.setdefault(name, (width, height))
            self._counts.setdefault(name, 0)

    def write(self, frame: Frame, *, file: str | None = None) -> None:
        w, h = frame.size
        self.add_camera(frame.camera, w, h)
        with self._lock:
            if self._sizes[frame.camera][0] is None:
                self._sizes[frame.camera] = (w, h)
        self._slots.acquire()
        fut = self._pool.submit(self._encode, frame)
        fut.add_done_callback(lambda _f: self._slots.release())
        with self._lock:
            self._pending.append((fut, frame, file))
            self._commit(wait=False)

    def _encode(self, frame: Frame) -> tuple[bytes, str]:
        if frame.encoded is not None and frame.encoding:
            return frame.encoded, frame.encoding
        return encode_image(frame.image, self.image_format, **self._enc), self.image_format

    def _commit(self, *, wait: bool) -> None:
        while self._pending and (wait or self._pending[0][0].done()):
            fut, frame, file = self._pending.popleft()
            data, fmt = fut.result()
            self._sink.image(frame.camera, frame.index, frame.stamp_ns, data, fmt, file)
            self._counts[frame.camera] += 1

    def write_head(self, timestamp_ns: int, head: str, pan_deg: float, tilt_deg: float) -> None:
        with self._lock:
            self._sink.head(timestamp_ns, head, pan_deg, tilt_deg)

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            with self._lock:
                self._commit(wait=True)
        finally:
            self._pool.shutdown(wait=True)
            with self._lock:
                self._sink.manifest({"format": FORMAT, "version": VERSION, "meta": self.meta,
                                     "cameras": {n: {"width": w, "height": h}
                                                 for n, (w, h) in self._sizes.items()
                                                 if w is not None}})
                self._sink.finish()
                self._f.flush()
                os.fsync(self._f.fileno())
                self._f.close()

    def __enter__(self) -> McapRecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
