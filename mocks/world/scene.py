"""A simulated scene: the room, its cameras on pan-tilt heads, an LCD screen and a marker.

Read from TOML (:func:`load_scene`; format in docs/world.md, example
``mocks/world/scenes/default.toml``). ``SCENE`` in a URL is a path to such a file or the name
of an embedded scene (``default``). All geometry is in the world frame (metres, z up); angles
in files are degrees (``_deg``), in code radians.
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.errors import FormatError
from drivers.head_config import JointConfig
from drivers.kinematics import HeadKinematics, axis_angle, to_T
from drivers.validate import (
    Where,
    boolean,
    integer,
    mapping,
    matrix,
    number,
    sequence,
    string,
    vector,
)

__all__ = ["CameraSpec", "HeadSpec", "MarkerSpec", "RenderSpec", "Scene", "ScreenSpec",
           "load_scene", "resolve_scene_path", "screen_pose"]


@dataclass(frozen=True)
class RenderSpec:
    supersample: int = 1
    blur_px: float = 0.5
    noise_std: float = 1.5
    shot_noise: float = 0.2
    exposure: float = 1.0
    fps: float = 15.0
    ambient: float = 0.6
    light: tuple[float, float, float] = (0.3, 0.2, 1.0)   # toward the light


@dataclass(frozen=True)
class HeadSpec:
    """A head: its kinematics and how its servos map to joint angles."""

    name: str
    kinematics: HeadKinematics
    pan_id: int
    tilt_id: int
    pan: JointConfig = field(default_factory=JointConfig)
    tilt: JointConfig = field(default_factory=JointConfig)
    initial_pan_rad: float = 0.0     # joint angles used when no servo bus drives the head
    initial_tilt_rad: float = 0.0

    def joint_rad(self, pan_servo_rad: float, tilt_servo_rad: float) -> tuple[float, float]:
        """Joint angles from servo angles: ``direction * servo_rad + offset``."""
        return (self.pan.direction * pan_servo_rad + np.deg2rad(self.pan.offset_deg),
                self.tilt.direction * tilt_servo_rad + np.deg2rad(self.tilt.offset_deg))


@dataclass(frozen=True)
class CameraSpec:
    name: str
    head: str
    K: np.ndarray                 # (3, 3)
    dist: np.ndarray              # (n,) OpenCV order
    image_size: tuple[int, int]   # (w, h)
    colour: bool = True


@dataclass(frozen=True)
class ScreenSpec:
    """An LCD: ``width_px x height_px`` pixels of pitch ``pitch_m`` inside a bezel.

    Screen frame (as in ``render_plane_view``): origin at the top-left corner of the active
    area, x along pixel columns, y along rows (down), z into the screen (away from a viewer).
    ``path``: keyframes ``(t_s, centre (3,), facing (3,), roll_rad)``, interpolated linearly
    (``facing`` is the point the screen faces); empty means the screen is put in place at run
    time or absent.
    """

    width_px: int = 1920
    height_px: int = 1080
    pitch_m: float = 0.000265
    bezel_m: float = 0.008
    image: np.ndarray | None = None
    brightness: float = 1.0
    path: tuple[tuple[float, np.ndarray, np.ndarray, float], ...] = ()


@dataclass(frozen=True)
class MarkerSpec:
    """A coloured ball (or horizontal disc) whose centre moves at ``height_m``."""

    kind: str = "ball"
    radius_m: float = 0.06
    colour_bgr: tuple[float, float, float] = (40.0, 40.0, 230.0)
    height_m: float = 1.0
    trajectory: dict[str, Any] = field(default_factory=dict)

    def position(self, t_s: float) -> np.ndarray:
        """(3,) centre at time ``t_s``."""
        tr = self.trajectory
        if tr.get("kind", "ellipse") == "ellipse":
            c, r = tr["centre"], tr["radii"]
            a = 2 * np.pi * t_s / tr["period_s"] + tr.get("phase_rad", 0.0)
            xy = np.array([c[0] + r[0] * np.cos(a), c[1] + r[1] * np.sin(a)])
        else:   # waypoints at constant speed
            pts = np.asarray(tr["points"], float)
            if tr.get("loop", True):
                pts = np.vstack([pts, pts[:1]])
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            s = t_s * tr["speed_m_s"]
            total = float(seg.sum())
            s = s % total if tr.get("loop", True) else min(s, total)
            cum = np.concatenate([[0], np.cumsum(seg)])
            i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
            f = (s - cum[i]) / seg[i] if seg[i] > 0 else 0.0
            xy = pts[i] + f * (pts[i + 1] - pts[i])
        return np.array([xy[0], xy[1], self.height_m])


@dataclass
class Scene:
    name: str
    path: Path | None
    seed: int
    room_min: np.ndarray
    room_max: np.ndarray
    texel_m: float
    boxes: list[tuple[str, np.ndarray, np.ndarray, float]]
    planes: list[dict[str, Any]]
    heads: dict[str, HeadSpec]
    cameras: dict[str, CameraSpec]
    screen: ScreenSpec | None
    marker: MarkerSpec | None
    render: RenderSpec


def screen_pose(centre: np.ndarray, facing: np.ndarray, roll_rad: float,
                screen: ScreenSpec) -> np.ndarray:
    """(4, 4) ``T_world_screen`` for a screen whose active-area centre is at ``centre`` and
    which faces the point ``facing`` (rows point down as far as the facing allows)."""
    z = np.asarray(centre, float) - np.asarray(facing, float)
    z /= np.linalg.norm(z)
    down = np.array([0.0, 0.0, -1.0])
    y = down - (down @ z) * z
    if np.linalg.norm(y) < 1e-6:      # facing straight up/down: rows along world -y
        y = np.array([0.0, -1.0, 0.0]) - z[1] * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=1) @ axis_angle((0, 0, 1), roll_rad)
    half = 0.5 * np.array([screen.width_px, screen.height_px, 0.0]) * screen.pitch_m
    return to_T(R, np.asarray(centre, float) - R @ half)


# -- files -----------------------------------------------------------------------------------
def resolve_scene_path(scene: str) -> Path:
    """A scene name (``default``) or a path to a scene TOML."""
    p = Path(scene)
    if p.suffix == ".toml" or p.exists() or "/" in scene:
        if not p.exists():
            raise FormatError("no such scene file", file=scene)
        return p
    embedded = resources.files("mocks.world") / "scenes" / f"{scene}.toml"
    if not embedded.is_file():
        known = sorted(q.name[:-5] for q in (resources.files("mocks.world") / "scenes").iterdir()
                       if q.name.endswith(".toml"))
        raise FormatError(f"no embedded scene {scene!r} (embedded: {', '.join(known)}; or give "
                          "a path to a scene .toml)", file=scene)
    return Path(str(embedded))


def load_scene(scene: str | Path) -> Scene:
    """Read and validate a scene (a name of an embedded scene or a TOML path)."""
    p = resolve_scene_path(str(scene))
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"cannot read: {exc}", file=str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise FormatError(f"invalid TOML: {exc}", file=str(p)) from None
    return _parse(doc, p, Where(str(p)))


def _known(d: dict, allowed: set[str], at: Where) -> None:
    for k in d:
        if k not in allowed:
            raise (at / k).error(f"unknown field (known: {', '.join(sorted(allowed))})")


def _parse(doc: dict, p: Path, at: Where) -> Scene:
    _known(doc, {"scene", "render", "room", "boxes", "planes", "heads", "cameras", "screen",
                 "marker"}, at)
    sc = mapping(doc.get("scene", {}), at / "scene")
    _known(sc, {"name", "seed"}, at / "scene")
    name = string(sc.get("name", p.stem), at / "scene" / "name")
    seed = integer(sc.get("seed", 0), at / "scene" / "seed", min=0)
    render = _render(mapping(doc.get("render", {}), at / "render"), at / "render")
    room = mapping(doc.get("room", {}), at / "room")
    _known(room, {"min", "max", "texel_m"}, at / "room")
    lo = vector(room.get("min", [0, 0, 0]), at / "room" / "min", 3)
    hi = vector(room.get("max", [8, 6, 3]), at / "room" / "max", 3)
    if np.any(hi <= lo):
        raise (at / "room" / "max").error("expected max > min on every axis")
    texel = number(room.get("texel_m", 0.006), at / "room" / "texel_m", positive=True)
    boxes = []
    for i, b in enumerate(sequence(doc.get("boxes", []), at / "boxes")):
        w = at / "boxes" / i
        b = mapping(b, w)
        _known(b, {"name", "min", "max", "texel_m"}, w)
        bl, bh = vector(b.get("min"), w / "min", 3), vector(b.get("max"), w / "max", 3)
        if np.any(bh <= bl):
            raise (w / "max").error("expected max > min on every axis")
        boxes.append((string(b.get("name", f"box{i}"), w / "name"), bl, bh,
                      number(b.get("texel_m", texel), w / "texel_m", positive=True)))
    planes = []
    for i, q in enumerate(sequence(doc.get("planes", []), at / "planes")):
        w = at / "planes" / i
        q = mapping(q, w)
        _known(q, {"name", "origin", "axis_u", "axis_v", "size_m", "texel_m", "image"}, w)
        planes.append({
            "name": string(q.get("name", f"plane{i}"), w / "name"),
            "origin": vector(q.get("origin"), w / "origin", 3),
            "axis_u": vector(q.get("axis_u"), w / "axis_u", 3),
            "axis_v": vector(q.get("axis_v"), w / "axis_v", 3),
            "size_m": tuple(vector(q.get("size_m"), w / "size_m", 2)),
            "texel_m": number(q.get("texel_m", texel), w / "texel_m", positive=True),
            "image": _image(q["image"], p, w / "image") if "image" in q else None})
    heads = {n: _head(n, h, at / "heads" / n)
             for n, h in mapping(doc.get("heads", {}), at / "heads").items()}
    ids = [i for h in heads.values() for i in (h.pan_id, h.tilt_id)]
    if len(ids) != len(set(ids)):
        raise (at / "heads").error(f"servo ids must be unique, got {sorted(ids)}")
    cameras = {n: _camera(n, c, at / "cameras" / n, heads)
               for n, c in mapping(doc.get("cameras", {}), at / "cameras").items()}
    if not cameras:
        raise (at / "cameras").error("a scene needs at least one camera")
    screen = _screen(doc["screen"], p, at / "screen") if "screen" in doc else None
    marker = _marker(doc["marker"], at / "marker") if "marker" in doc else None
    return Scene(name, p, seed, lo, hi, texel, boxes, planes, heads, cameras, screen, marker,
                 render)


def _render(r: dict, at: Where) -> RenderSpec:
    _known(r, {"supersample", "blur_px", "noise_std", "shot_noise", "exposure", "fps",
               "ambient", "light"}, at)
    d = RenderSpec()
    return RenderSpec(
        supersample=integer(r.get("supersample", d.supersample), at / "supersample", min=1,
                            max=8),
        blur_px=number(r.get("blur_px", d.blur_px), at / "blur_px", min=0),
        noise_std=number(r.get("noise_std", d.noise_std), at / "noise_std", min=0),
        shot_noise=number(r.get("shot_noise", d.shot_noise), at / "shot_noise", min=0),
        exposure=number(r.get("exposure", d.exposure), at / "exposure", positive=True),
        fps=number(r.get("fps", d.fps), at / "fps", positive=True),
        ambient=number(r.get("ambient", d.ambient), at / "ambient", min=0, max=1),
        light=tuple(vector(r.get("light", list(d.light)), at / "light", 3)))


def _joint(v: Any, at: Where) -> JointConfig:
    j = mapping(v, at)
    _known(j, {"direction", "offset_deg"}, at)
    direction = integer(j.get("direction", 1), at / "direction")
    if direction not in (1, -1):
        raise (at / "direction").expected("1 or -1", direction)
    return JointConfig(offset_deg=number(j.get("offset_deg", 0.0), at / "offset_deg"),
                       direction=direction)


def _head(name: str, v: Any, at: Where) -> HeadSpec:
    h = mapping(v, at)
    _known(h, {"position", "yaw_deg", "pitch_deg", "roll_deg", "pan_id", "tilt_id", "pan",
               "tilt", "pan_axis", "pan_point", "tilt_axis", "tilt_point", "camera_offset_m",
               "camera_rpy_deg", "initial_pan_deg", "initial_tilt_deg"}, at)
    pos = vector(h.get("position"), at / "position", 3)
    ang = {k: np.deg2rad(number(h.get(k, 0.0), at / k)) for k in
           ("yaw_deg", "pitch_deg", "roll_deg")}
    R_base = (axis_angle((0, 0, 1), ang["yaw_deg"]) @ axis_angle((0, 1, 0), ang["pitch_deg"])
              @ axis_angle((1, 0, 0), ang["roll_deg"]))
    ideal = HeadKinematics.ideal()
    rpy = np.deg2rad(vector(h.get("camera_rpy_deg", [0, 0, 0]), at / "camera_rpy_deg", 3))
    # A small mounting error of the camera on the tilt link: rotations about the camera's own
    # z (roll), y, x axes applied to the ideal orientation.
    R_cam = (ideal.T_tilt_cam[:3, :3] @ axis_angle((0, 0, 1), rpy[0])
             @ axis_angle((0, 1, 0), rpy[1]) @ axis_angle((1, 0, 0), rpy[2]))
    try:
        kin = HeadKinematics(
            T_world_base=to_T(R_base, pos),
            pan_axis=vector(h.get("pan_axis", [0, 0, 1]), at / "pan_axis", 3),
            pan_point=vector(h.get("pan_point", [0, 0, 0]), at / "pan_point", 3),
            tilt_axis=vector(h.get("tilt_axis", [0, 1, 0]), at / "tilt_axis", 3),
            tilt_point=vector(h.get("tilt_point", [0, 0, 0]), at / "tilt_point", 3),
            T_tilt_cam=to_T(R_cam, vector(h.get("camera_offset_m", [0, 0, 0]),
                                          at / "camera_offset_m", 3)))
    except ValueError as exc:
        raise at.error(str(exc)) from None
    for k in ("pan_id", "tilt_id"):
        if k not in h:
            raise (at / k).error("missing required field")
    return HeadSpec(
        name, kin, integer(h["pan_id"], at / "pan_id", min=0, max=252),
        integer(h["tilt_id"], at / "tilt_id", min=0, max=252),
        _joint(h.get("pan", {}), at / "pan"), _joint(h.get("tilt", {}), at / "tilt"),
        float(np.deg2rad(number(h.get("initial_pan_deg", 0.0), at / "initial_pan_deg"))),
        float(np.deg2rad(number(h.get("initial_tilt_deg", 0.0), at / "initial_tilt_deg"))))


def _camera(name: str, v: Any, at: Where, heads: dict[str, HeadSpec]) -> CameraSpec:
    c = mapping(v, at)
    _known(c, {"head", "K", "dist", "image_size", "colour"}, at)
    head = string(c.get("head"), at / "head")
    if head not in heads:
        raise (at / "head").expected(f"one of {', '.join(sorted(heads)) or '(no heads)'}", head)
    K = matrix(c.get("K"), at / "K", (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
        raise (at / "K").error("expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    dist = vector(c.get("dist", [0, 0, 0, 0, 0]), at / "dist")
    if dist.size not in (4, 5, 8, 12):
        raise (at / "dist").expected("4, 5, 8 or 12 coefficients", dist.tolist())
    size = vector(c.get("image_size"), at / "image_size", 2)
    if np.any(size < 16) or np.any(size != np.round(size)):
        raise (at / "image_size").expected("[width, height] in whole pixels >= 16", size.tolist())
    return CameraSpec(name, head, K, dist, (int(size[0]), int(size[1])),
                      boolean(c.get("colour", True), at / "colour"))


def _image(v: Any, base: Path, at: Where) -> np.ndarray:
    f = Path(string(v, at))
    f = f if f.is_absolute() else base.parent / f
    img = cv2.imread(str(f), cv2.IMREAD_COLOR)
    if img is None:
        raise at.error(f"cannot read image {f}")
    return img


def _screen(v: Any, base: Path, at: Where) -> ScreenSpec:
    s = mapping(v, at)
    _known(s, {"width_px", "height_px", "pixel_pitch_mm", "bezel_mm", "image", "brightness",
               "path"}, at)
    path = []
    for i, k in enumerate(sequence(s.get("path", []), at / "path")):
        w = at / "path" / i
        k = mapping(k, w)
        _known(k, {"t_s", "centre", "facing", "roll_deg"}, w)
        path.append((number(k.get("t_s"), w / "t_s"), vector(k.get("centre"), w / "centre", 3),
                     vector(k.get("facing"), w / "facing", 3),
                     float(np.deg2rad(number(k.get("roll_deg", 0.0), w / "roll_deg")))))
    if any(b[0] <= a[0] for a, b in itertools.pairwise(path)):
        raise (at / "path").error("keyframe times t_s must increase")
    return ScreenSpec(
        width_px=integer(s.get("width_px", 1920), at / "width_px", min=16),
        height_px=integer(s.get("height_px", 1080), at / "height_px", min=16),
        pitch_m=number(s.get("pixel_pitch_mm", 0.265), at / "pixel_pitch_mm", positive=True)
        / 1000,
        bezel_m=number(s.get("bezel_mm", 8.0), at / "bezel_mm", min=0) / 1000,
        image=_image(s["image"], base, at / "image") if "image" in s else None,
        brightness=number(s.get("brightness", 1.0), at / "brightness", positive=True),
        path=tuple(path))


def _marker(v: Any, at: Where) -> MarkerSpec:
    m = mapping(v, at)
    _known(m, {"kind", "radius_m", "colour_bgr", "height_m", "trajectory"}, at)
    kind = string(m.get("kind", "ball"), at / "kind")
    if kind not in ("ball", "disc"):
        raise (at / "kind").expected("'ball' or 'disc'", kind)
    tr = dict(mapping(m.get("trajectory", {}), at / "trajectory"))
    w = at / "trajectory"
    tk = tr.get("kind", "ellipse")
    if tk == "ellipse":
        _known(tr, {"kind", "centre", "radii", "period_s", "phase_deg"}, w)
        traj = {"kind": "ellipse", "centre": vector(tr.get("centre"), w / "centre", 2).tolist(),
                "radii": vector(tr.get("radii"), w / "radii", 2).tolist(),
                "period_s": number(tr.get("period_s", 30.0), w / "period_s", positive=True),
                "phase_rad": float(np.deg2rad(number(tr.get("phase_deg", 0.0),
                                                     w / "phase_deg")))}
    elif tk == "waypoints":
        _known(tr, {"kind", "points", "speed_m_s", "loop"}, w)
        pts = [vector(q, w / "points" / i, 2).tolist()
               for i, q in enumerate(sequence(tr.get("points"), w / "points", min_len=2))]
        traj = {"kind": "waypoints", "points": pts,
                "speed_m_s": number(tr.get("speed_m_s", 0.5), w / "speed_m_s", positive=True),
                "loop": boolean(tr.get("loop", True), w / "loop")}
    else:
        raise (w / "kind").expected("'ellipse' or 'waypoints'", tk)
    col = vector(m.get("colour_bgr", [40, 40, 230]), at / "colour_bgr", 3)
    return MarkerSpec(kind, number(m.get("radius_m", 0.06), at / "radius_m", positive=True),
                      tuple(float(c) for c in col),
                      number(m.get("height_m", 1.0), at / "height_m", min=0), traj)
