"""The rig configuration file (TOML): cameras, heads, the room, coverage requirements.

Every field is validated; an error names the file, line and field, e.g.
``rig.toml:14: heads.head0.pan.min_deg: expected a number, got 'x'``.
See ``examples/sim-rig.toml`` and ``examples/real-rig.toml``.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import ConfigError
from drivers.head_config import HeadConfig, JointConfig
from drivers.validate import (
    Where,
    boolean,
    choice,
    integer,
    mapping,
    number,
    sequence,
    string,
    vector,
)

__all__ = ["CameraConfig", "CoverageConfig", "RigConfig", "RoomConfig", "TrackingConfig",
           "load_config"]


@dataclass(frozen=True)
class CameraConfig:
    name: str
    url: str
    head: str | None = None
    intrinsics: Path | None = None  # a known intrinsics JSON (skips that stage)
    # Tape-measure facts about the mount: they put the calibrated rig into the room frame
    # (position) and give SLAT its known height and tilt below the horizon.
    position_m: np.ndarray | None = None   # (3,) approximate camera centre in the room
    tilt_deg: float | None = None          # optical axis below the horizon at the head's zero


@dataclass(frozen=True)
class RoomConfig:
    min: np.ndarray                      # (3,) metres
    max: np.ndarray                      # (3,) metres
    obstacles: tuple[tuple[np.ndarray, np.ndarray], ...] = ()


@dataclass(frozen=True)
class CoverageConfig:
    grid_spacing: float = 0.25           # metres
    min_cameras: int = 1                 # M-fold coverage
    sampling_px_per_cm2: float | None = None  # required resolution -> range (paper section 3)
    range: float | None = None           # metres; overrides the resolution-derived range
    pan_samples: int = 9
    tilt_samples: int = 9
    weights: tuple[tuple[np.ndarray, np.ndarray, float], ...] = ()  # (min, max, weight) boxes
    min_overlap: int = 0                 # pairs of views that must share points (vision graph)
    min_ray_angle_deg: float | None = None  # M >= 2: two rays at least this far apart


@dataclass(frozen=True)
class CalibrationConfig:
    intrinsics_target: str | None = None   # design section 5 target syntax
    extrinsics_target: str | None = None   # None: scene features


@dataclass(frozen=True)
class TrackingConfig:
    """The marker carried through the room for SLAT."""

    marker: str = "170-10"             # HSV hue range (track.marker.MarkerSpec.parse); red
    marker_height_m: float = 1.0       # the marker's (known) height above the floor
    step_s: float = 0.25               # one SLAT time step
    steps: int = 160
    method: str = "bk"                 # kf | bk | batch
    clique_size: int = 3
    pixel_noise_std: float = 1.0       # detection noise (px)
    velocity_noise_std: float = 0.05   # std of the velocity change per step (m)
    done_radius_m: float = 0.10        # a camera is known when its 95 % region is this small
    stop_when_done: bool = False       # end the walk early once every camera is known
    walk_page: str = "local"           # the walker's page on a real rig: off | local | lan
    walk_page_port: int = 0            # its TCP port (0: any free port)
    walk_page_wait_s: float = 0.0      # the walk waits this long for the page to be opened


@dataclass(frozen=True)
class RigConfig:
    path: Path
    name: str
    state_dir: Path
    room: RoomConfig
    coverage: CoverageConfig
    calibration: CalibrationConfig
    heads: dict[str, HeadConfig] = field(default_factory=dict)
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    scene: str | None = None   # simulated rigs: the world the sim:// cameras render
    tracking: TrackingConfig = field(default_factory=TrackingConfig)


_TOP = {"rig", "room", "coverage", "calibration", "tracking", "heads", "cameras"}
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")


def load_config(path: str | Path) -> RigConfig:
    """Read and validate a rig configuration file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("no such config file", file=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read: {exc}", file=str(p)) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        msg = re.sub(r"\s*\(at line.*\)", "", str(exc))
        raise ConfigError(f"invalid TOML: {msg}", file=str(p),
                          line=int(m.group(1)) if m else None) from None
    at = Where(str(p), locate=lambda f: locate_line(text, f), config=True)
    return _parse(doc, p, at)


def _parse(doc: Mapping, p: Path, at: Where) -> RigConfig:
    _known(doc, _TOP, at)
    rig = mapping(doc.get("rig", {}), at / "rig")
    _known(rig, {"name", "state_dir", "scene"}, at / "rig")
    name = string(rig.get("name", p.stem), at / "rig" / "name")
    state = Path(string(rig.get("state_dir", f"state/{name}"), at / "rig" / "state_dir"))
    if not state.is_absolute():
        state = p.parent / state
    scene = rig.get("scene")
    if scene is not None:
        scene = string(scene, at / "rig" / "scene")

    room = _room(doc.get("room"), at / "room")
    coverage = _coverage(mapping(doc.get("coverage", {}), at / "coverage"), at / "coverage")
    cal = mapping(doc.get("calibration", {}), at / "calibration")
    _known(cal, {"intrinsics_target", "extrinsics_target"}, at / "calibration")
    calibration = CalibrationConfig(
        *(string(cal[k], at / "calibration" / k) if k in cal else None
          for k in ("intrinsics_target", "extrinsics_target")))

    heads = {}
    for hname, h in mapping(doc.get("heads", {}), at / "heads").items():
        heads[hname] = _head(hname, h, at / "heads" / hname)
    cameras = {}
    cams = mapping(doc.get("cameras", {}), at / "cameras")
    if not cams:
        raise (at / "cameras").error("a rig needs at least one camera")
    for cname, c in cams.items():
        cameras[cname] = _camera(cname, c, at / "cameras" / cname, heads, p.parent)
    used = [c.head for c in cameras.values() if c.head]
    for h in {h for h in used if used.count(h) > 1}:
        raise (at / "cameras").error(f"head {h!r} carries more than one camera")
    tracking = _tracking(mapping(doc.get("tracking", {}), at / "tracking"), at / "tracking")
    return RigConfig(p, name, state, room, coverage, calibration, heads, cameras, scene,
                     tracking)


def _tracking(t: Mapping, at: Where) -> TrackingConfig:
    d = TrackingConfig()
    _known(t, {"marker", "marker_height_m", "step_s", "steps", "method", "clique_size",
               "pixel_noise_std", "velocity_noise_std", "done_radius_m", "stop_when_done",
               "walk_page", "walk_page_port", "walk_page_wait_s"}, at)
    marker = string(t.get("marker", d.marker), at / "marker")
    if not re.match(r"^\d+-\d+(:\d+(:\d+)?)?$", marker):
        raise (at / "marker").expected("an HSV hue range HLO-HHI[:SMIN[:VMIN]], e.g. '170-10'",
                                       marker)
    return TrackingConfig(
        marker=marker,
        marker_height_m=number(t.get("marker_height_m", d.marker_height_m),
                               at / "marker_height_m", min=0),
        step_s=number(t.get("step_s", d.step_s), at / "step_s", positive=True),
        steps=integer(t.get("steps", d.steps), at / "steps", min=2),
        method=choice(t.get("method", d.method), at / "method", ("kf", "bk", "batch")),
        clique_size=integer(t.get("clique_size", d.clique_size), at / "clique_size", min=1),
        pixel_noise_std=number(t.get("pixel_noise_std", d.pixel_noise_std),
                               at / "pixel_noise_std", positive=True),
        velocity_noise_std=number(t.get("velocity_noise_std", d.velocity_noise_std),
                                  at / "velocity_noise_std", positive=True),
        done_radius_m=number(t.get("done_radius_m", d.done_radius_m), at / "done_radius_m",
                             positive=True),
        stop_when_done=boolean(t.get("stop_when_done", d.stop_when_done),
                               at / "stop_when_done"),
        walk_page=choice(t.get("walk_page", d.walk_page), at / "walk_page",
                         ("off", "local", "lan")),
        walk_page_port=integer(t.get("walk_page_port", d.walk_page_port),
                               at / "walk_page_port", min=0, max=65535),
        walk_page_wait_s=number(t.get("walk_page_wait_s", d.walk_page_wait_s),
                                at / "walk_page_wait_s", min=0))


def _room(value: Any, at: Where) -> RoomConfig:
    if value is None:
        raise at.error("missing required table [room]")
    room = mapping(value, at)
    _known(room, {"min", "max", "obstacles"}, at)
    lo, hi = _box(room, at)
    obstacles = []
    for i, ob in enumerate(sequence(room.get("obstacles", []), at / "obstacles")):
        obstacles.append(_box(mapping(ob, at / "obstacles" / i), at / "obstacles" / i))
    return RoomConfig(lo, hi, tuple(obstacles))


def _box(d: Mapping, at: Where) -> tuple[np.ndarray, np.ndarray]:
    for k in ("min", "max"):
        if k not in d:
            raise (at / k).error("missing required field")
    lo, hi = vector(d["min"], at / "min", 3), vector(d["max"], at / "max", 3)
    if np.any(hi <= lo):
        raise (at / "max").error(f"expected max > min on every axis, got min {lo.tolist()} "
                                 f"and max {hi.tolist()}")
    return lo, hi


def _coverage(c: Mapping, at: Where) -> CoverageConfig:
    _known(c, {"grid_spacing", "min_cameras", "sampling_px_per_cm2", "range", "pan_samples",
               "tilt_samples", "weights", "min_overlap", "min_ray_angle_deg"}, at)
    weights = []
    for i, w in enumerate(sequence(c.get("weights", []), at / "weights")):
        wi = mapping(w, at / "weights" / i)
        lo, hi = _box(wi, at / "weights" / i)
        weights.append((lo, hi, number(wi.get("weight", 1.0), at / "weights" / i / "weight",
                                       positive=True)))
    opt = {k: number(c[k], at / k, positive=True)
           for k in ("sampling_px_per_cm2", "range") if k in c}
    M = integer(c.get("min_cameras", 1), at / "min_cameras", min=1)
    angle = None
    if c.get("min_ray_angle_deg") is not None:
        angle = number(c["min_ray_angle_deg"], at / "min_ray_angle_deg")
        if not 0.0 < angle < 90.0:
            raise (at / "min_ray_angle_deg").expected(
                "an angle between 0 and 90 degrees (both excluded)", angle)
        if M < 2:
            raise (at / "min_ray_angle_deg").error(
                f"a minimum angle between two rays needs min_cameras >= 2, got {M}")
    return CoverageConfig(
        grid_spacing=number(c.get("grid_spacing", 0.25), at / "grid_spacing", positive=True),
        min_cameras=M,
        sampling_px_per_cm2=opt.get("sampling_px_per_cm2"),
        range=opt.get("range"),
        pan_samples=integer(c.get("pan_samples", 9), at / "pan_samples", min=1),
        tilt_samples=integer(c.get("tilt_samples", 9), at / "tilt_samples", min=1),
        weights=tuple(weights),
        min_overlap=integer(c.get("min_overlap", 0), at / "min_overlap", min=0),
        min_ray_angle_deg=angle,
    )


def _joint(value: Any, at: Where) -> JointConfig:
    j = mapping(value, at)
    _known(j, {"offset_deg", "direction", "min_deg", "max_deg"}, at)
    direction = integer(j.get("direction", 1), at / "direction")
    if direction not in (1, -1):
        raise (at / "direction").expected("1 or -1", direction)
    lo = number(j["min_deg"], at / "min_deg", min=-180, max=180) if "min_deg" in j else None
    hi = number(j["max_deg"], at / "max_deg", min=-180, max=180) if "max_deg" in j else None
    if lo is not None and hi is not None and hi <= lo:
        raise (at / "max_deg").error(f"expected max_deg > min_deg ({lo:g}), got {hi:g}")
    return JointConfig(number(j.get("offset_deg", 0.0), at / "offset_deg", min=-180, max=180),
                       direction, lo, hi)


def _head(name: str, value: Any, at: Where) -> HeadConfig:
    h = mapping(value, at)
    _known(h, {"bus", "pan_id", "tilt_id", "pan", "tilt", "profile_velocity_deg_s",
               "profile_acceleration_deg_s2", "arrival_tolerance_deg", "move_timeout_s",
               "torque_off_on_abort"}, at)
    for k in ("bus", "pan_id", "tilt_id"):
        if k not in h:
            raise (at / k).error("missing required field")
    pan_id = integer(h["pan_id"], at / "pan_id", min=0, max=252)
    tilt_id = integer(h["tilt_id"], at / "tilt_id", min=0, max=252)
    if pan_id == tilt_id:
        raise (at / "tilt_id").error(f"expected an id other than pan_id ({pan_id}), got {tilt_id}")
    return HeadConfig(
        name=name,
        bus=string(h["bus"], at / "bus"),
        pan_id=pan_id,
        tilt_id=tilt_id,
        pan=_joint(h.get("pan", {}), at / "pan"),
        tilt=_joint(h.get("tilt", {}), at / "tilt"),
        profile_velocity_deg_s=number(h.get("profile_velocity_deg_s", 90.0),
                                      at / "profile_velocity_deg_s", positive=True),
        profile_acceleration_deg_s2=number(h.get("profile_acceleration_deg_s2", 360.0),
                                           at / "profile_acceleration_deg_s2", positive=True),
        arrival_tolerance_deg=number(h.get("arrival_tolerance_deg", 0.5),
                                     at / "arrival_tolerance_deg", positive=True),
        move_timeout_s=number(h.get("move_timeout_s", 10.0), at / "move_timeout_s",
                              positive=True),
        torque_off_on_abort=boolean(h.get("torque_off_on_abort", True),
                                    at / "torque_off_on_abort"),
    )


def _camera(name: str, value: Any, at: Where, heads: Mapping, base: Path) -> CameraConfig:
    if not _NAME.match(name):
        raise at.error("camera names start with a letter and hold letters, digits, _ or -")
    c = mapping(value, at)
    _known(c, {"url", "head", "intrinsics", "position_m", "tilt_deg"}, at)
    if "url" not in c:
        raise (at / "url").error("missing required field")
    url = string(c["url"], at / "url")
    if "://" not in url:
        raise (at / "url").expected("a device URL such as v4l2:///dev/video0", url)
    head = None
    if "head" in c:
        if not heads:
            raise (at / "head").error(f"names head {c['head']!r} but no [heads] are configured")
        head = choice(c["head"], at / "head", heads)
    intr = None
    if "intrinsics" in c:
        intr = Path(string(c["intrinsics"], at / "intrinsics"))
        intr = intr if intr.is_absolute() else base / intr
    pos = vector(c["position_m"], at / "position_m", 3) if "position_m" in c else None
    tilt = number(c["tilt_deg"], at / "tilt_deg", min=-90, max=90) if "tilt_deg" in c else None
    return CameraConfig(name, url, head, intr, pos, tilt)


def _known(d: Mapping, allowed: set[str], at: Where) -> None:
    for k in d:
        if k not in allowed:
            raise (at / k).error(f"unknown field (known: {', '.join(sorted(allowed))})")


def locate_line(text: str, field_path: str) -> int | None:
    """The 1-based line of ``field_path`` (dotted) in TOML ``text``, best effort."""
    target = field_path.replace("[", ".").replace("]", "").split(".")
    best: tuple[int, int] | None = None  # (matched parts, line)
    table: list[str] = []
    for no, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        m = re.match(r"^\[\[?\s*([^\]]+?)\s*\]\]?$", line)
        if m:
            table = [s.strip().strip('"') for s in m.group(1).split(".")]
            full = table
        else:
            m = re.match(r'^([A-Za-z0-9_."-]+)\s*=', line)
            if not m:
                continue
            full = table + [s.strip().strip('"') for s in m.group(1).split(".")]
        n = 0
        while n < min(len(full), len(target)) and full[n] == target[n]:
            n += 1
        if n == len(full) and (best is None or n > best[0]):
            best = (n, no)
    return best[1] if best else None

