"""``rig record CONFIG --out REC``: record every camera of a rig (and its head angles)."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

from drivers.camera import EndOfStream
from drivers.errors import RigError, UsageError
from drivers.mcap_io import McapRecordingWriter
from drivers.recording import RecordingWriter
from drivers.registry import open_device
from rig.cli.common import add_command, emit, positive_float, positive_int
from rig.config import RigConfig, load_config

log = logging.getLogger(__name__)

HEAD_POLL_S = 0.05   # head angles sampled at 20 Hz


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "record", func=run,
        help="record every camera of a rig (and head angles) to a folder or MCAP",
        description="Open every camera of the rig config by its URL and record the frames as\n"
                    "they come: MJPG cameras' JPEG bytes are stored as they arrive, decoded\n"
                    "frames are encoded as PNG (lossless) or JPEG (--image-format). With\n"
                    "[heads] in the config, head angles go to heads.csv beside the frames.\n"
                    "Stops after --duration seconds, --frames frames per camera, at the end of\n"
                    "replayed cameras, or on Ctrl-C; what was recorded is always a valid\n"
                    "recording. The progress line shows frames, fps and drops per camera.",
        epilog="examples:\n  rig record rig.toml --out rec/ --duration 10\n"
               "  rig record rig.toml --out rec.mcap --format mcap --frames 300\n"
               "  rig recording info rec/",
    )
    p.add_argument("config", metavar="CONFIG", help="rig config (TOML)")
    p.add_argument("--out", required=True, help="recording folder (or .mcap file) to create")
    p.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop after S seconds")
    p.add_argument("--frames", type=positive_int, metavar="N",
                   help="stop after N frames per camera")
    p.add_argument("--format", choices=("folder", "mcap"), default=None,
                   help="folder (default) or mcap (default when --out ends in .mcap)")
    p.add_argument("--image-format", choices=("png", "jpeg"), default="png",
                   help="how frames that arrive decoded are stored (default png, lossless)")
    p.add_argument("--camera", action="append", metavar="NAME",
                   help="record only this camera (repeatable)")
    p.add_argument("--no-heads", action="store_true", help="do not record head angles")


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    names = list(config.cameras)
    if args.camera:
        unknown = [n for n in args.camera if n not in config.cameras]
        if unknown:
            raise UsageError(f"no camera {unknown[0]!r} in the config (cameras: "
                             f"{', '.join(config.cameras)})", where=args.config)
        names = args.camera
    fmt = args.format or ("mcap" if str(args.out).endswith(".mcap") else "folder")
    out = Path(args.out)
    if out.exists() and (out.is_file() or any(out.iterdir())):
        raise UsageError("output exists (choose another --out)", where=str(out))
    cameras: dict[str, Any] = {}
    heads: dict[str, Any] = {}
    buses: dict[str, Any] = {}
    try:
        for n in names:
            cameras[n] = open_device("cameras", config.cameras[n].url)
        heads_note = "none configured" if not config.heads else "off (--no-heads)"
        if config.heads and not args.no_heads:
            heads = _open_heads(config, buses)
            heads_note = "recorded" if heads else "NOT recorded: head driver unavailable"
        meta = {"config": str(config.path), "rig": config.name, "started_unix_s": time.time(),
                "cameras": {n: _settings(c) for n, c in cameras.items()},
                "heads": sorted(heads), "head_angles": heads_note,
                "clock": "host monotonic (CLOCK_MONOTONIC) ns"}
        cls = McapRecordingWriter if fmt == "mcap" else RecordingWriter
        writer = cls(out, image_format=args.image_format, meta=meta)
        with writer:
            for n, c in cameras.items():
                writer.add_camera(n, *_size(c))
            stats = _Recorder(writer, cameras, heads, args).run()
    finally:
        for c in cameras.values():
            c.close()
        for b in buses.values():
            b.close()
    result = {"out": str(out), "format": fmt, "cameras": stats["cameras"],
              "head_angles": heads_note,
              "head_samples": stats["head_samples"], "duration_s": stats["duration_s"],
              "stopped_by": stats["stopped_by"]}
    lines = [f"wrote {out} ({fmt}, {stats['duration_s']:.1f} s, stopped by "
             f"{stats['stopped_by']})"]
    for n, c in stats["cameras"].items():
        lines.append(f"  {n}: {c['frames']} frames, {c['fps']:.1f} fps, {c['dropped']} dropped")
    if heads:
        lines.append(f"  heads: {stats['head_samples']} samples")
    elif config.heads:
        lines.append(f"  heads: {heads_note}")
    emit(args, result, "\n".join(lines))
    if stats["error"] is not None:
        raise stats["error"]
    return 0


def _settings(cam: Any) -> dict:
    try:
        return cam.settings()
    except RigError:
        return {}


def _size(cam: Any) -> tuple[int | None, int | None]:
    try:
        return cam.width, cam.height
    except RigError:
        return None, None


def _open_heads(config: RigConfig, buses: dict[str, Any]) -> dict[str, Any]:
    """PanTiltHead per configured head; each bus URL is opened once (into ``buses``)."""
    try:
        head_mod = importlib.import_module("drivers.dynamixel.head")
    except ImportError as exc:
        log.warning("head angles are NOT recorded: the head driver is not available (%s)", exc)
        return {}
    heads = {}
    for name, hc in config.heads.items():
        if hc.bus not in buses:
            buses[hc.bus] = open_device("buses", hc.bus)
        heads[name] = head_mod.PanTiltHead(buses[hc.bus], hc)
    return heads


def _angles_deg(head: Any) -> tuple[float, float]:
    """(pan_deg, tilt_deg) from ``head.angles()`` (radians inside the code, design §3)."""
    import math

    a = head.angles()
    if isinstance(a, dict):
        if "pan_deg" in a:
            return float(a["pan_deg"]), float(a["tilt_deg"])
        return math.degrees(a["pan_rad"]), math.degrees(a["tilt_rad"])
    if hasattr(a, "pan_deg"):
        return float(a.pan_deg), float(a.tilt_deg)
    if hasattr(a, "pan_rad"):
        return math.degrees(a.pan_rad), math.degrees(a.tilt_rad)
    pan, tilt = a
    return math.degrees(pan), math.degrees(tilt)


class _Recorder:
    """One grab thread per camera and one head-polling thread feed the writer."""

    def __init__(self, writer: Any, cameras: dict[str, Any], heads: dict[str, Any],
                 args: argparse.Namespace) -> None:
        self.writer, self.cameras, self.heads, self.args = writer, cameras, heads, args
        self.stop = threading.Event()
        self.frames = dict.fromkeys(cameras, 0)
        self.first_ns: dict[str, int] = {}
        self.last_ns: dict[str, int] = {}
        self.finished: set[str] = set()
        self.error: BaseException | None = None
        self.head_samples = 0
        self.stopped_by = "end of stream"
        self._lock = threading.Lock()

    def run(self) -> dict:
        threads = [threading.Thread(target=self._camera_loop, args=(n, c), daemon=True,
                                    name=f"record-{n}") for n, c in self.cameras.items()]
        if self.heads:
            threads.append(threading.Thread(target=self._head_loop, daemon=True,
                                            name="record-heads"))
        t0 = time.monotonic()
        for t in threads:
            t.start()
        try:
            while not self.stop.is_set():
                if self.args.duration and time.monotonic() - t0 >= self.args.duration:
                    self.stopped_by = "--duration"
                    break
                if len(self.finished) == len(self.cameras):
                    self.stopped_by = "--frames" if self.args.frames else "end of stream"
                    break
                self._progress()
                self.stop.wait(0.25)
        except KeyboardInterrupt:
            self.stopped_by = "Ctrl-C"
        finally:
            self.stop.set()
            for t in threads:
                t.join(timeout=10.0)
            self._progress(final=True)
        if self.error is not None:
            self.stopped_by = "error"
        return {"cameras": {n: self._cam_stats(n) for n in self.cameras},
                "head_samples": self.head_samples, "duration_s": time.monotonic() - t0,
                "stopped_by": self.stopped_by, "error": self.error}

    def _camera_loop(self, name: str, cam: Any) -> None:
        try:
            while not self.stop.is_set():
                try:
                    frame = cam.grab(timeout_s=2.0)
                except EndOfStream:
                    break
                frame.camera = name   # the config's name, whatever the backend calls it
                self.writer.write(frame)
                with self._lock:   # host arrival times: the rate the recorder achieves
                    now_ns = time.monotonic_ns()
                    self.frames[name] += 1
                    self.first_ns.setdefault(name, now_ns)
                    self.last_ns[name] = now_ns
                if self.args.frames and self.frames[name] >= self.args.frames:
                    break
        except BaseException as exc:   # report in the main thread; stop everything
            self.error = self.error or exc
            self.stop.set()
        finally:
            with self._lock:
                self.finished.add(name)

    def _head_loop(self) -> None:
        while not self.stop.is_set():
            for name, head in self.heads.items():
                try:
                    pan_deg, tilt_deg = _angles_deg(head)
                except RigError as exc:
                    log.warning("head %s: angles not read: %s", name, exc)
                    continue
                self.writer.write_head(time.monotonic_ns(), name, pan_deg, tilt_deg)
                self.head_samples += 1
            self.stop.wait(HEAD_POLL_S)

    def _cam_stats(self, name: str) -> dict:
        n = self.frames[name]
        span = (self.last_ns.get(name, 0) - self.first_ns.get(name, 0)) / 1e9
        return {"frames": n, "fps": (n - 1) / span if n > 1 and span > 0 else 0.0,
                "dropped": int(getattr(self.cameras[name], "frames_dropped", 0))}

    def _progress(self, final: bool = False) -> None:
        if self.args.quiet:
            return
        parts = []
        for n in self.cameras:
            s = self._cam_stats(n)
            parts.append(f"{n}: {s['frames']} fr {s['fps']:.1f} fps {s['dropped']} drop")
        sys.stderr.write("\r" + " | ".join(parts) + ("\n" if final else ""))
        sys.stderr.flush()
