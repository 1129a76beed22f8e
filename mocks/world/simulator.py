"""The simulated world as one object rig/ can drive through the registry (``world://SCENE``).

``open_device("simulators", "world://default")`` returns a :class:`World`: list its cameras,
advance scene time, render a frame per camera, put the LCD somewhere and show an image on it,
and read the ground truth (intrinsics, camera poses, head kinematics, marker trajectory).
Head angles come, per head, from (first match): :meth:`World.set_head_angles`, the servos of
a simulated bus attached with :meth:`World.attach_bus` (``world://default?bus=demo``), or the
scene's initial angles.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np

from drivers.errors import UsageError
from drivers.kinematics import axis_angle, to_T
from drivers.registry import DeviceUrl
from mocks.world.render import Box, Disc, Mip, Rect, Sensor, Sphere, render_layered
from mocks.world.scene import CameraSpec, Scene, load_scene, resolve_scene_path, screen_pose
from mocks.world.textures import feature_texture

__all__ = ["World", "forget_worlds", "open_url", "shared_world"]

log = logging.getLogger(__name__)


_worlds: dict[tuple[str, str | None, str], World] = {}
_lock = threading.Lock()


def shared_world(scene: str, bus: str | None = None, instance: str = "") -> World:
    """The process-wide world for ``scene`` (+ ``bus``, ``instance``): ``sim://`` cameras and
    ``world://`` handles naming the same scene share one world (time, screen, marker)."""
    path = str(resolve_scene_path(scene).resolve())
    key = (path, bus, instance)
    with _lock:
        world = _worlds.get(key)
        if world is None:
            world = World(load_scene(path))
            world.attach_bus(bus)
            _worlds[key] = world
        return world


def forget_worlds() -> None:
    """Drop the shared worlds (tests start from a fresh scene)."""
    with _lock:
        _worlds.clear()


def open_url(url: DeviceUrl) -> World:
    """``world://SCENE[?bus=NAME&instance=ID&clock=manual|real]``.

    SCENE is an embedded scene name or a scene TOML path; ``bus`` makes the heads follow that
    simulated servo bus; ``instance`` names a separate world of the same scene; ``clock=real``
    makes scene time follow the wall clock; the default ``manual`` makes the holder of this
    handle the only one who moves time (:meth:`World.advance`), even for ``sim://`` cameras
    of the same world opened before or after with their default real clock.
    """
    url.check_keys({"bus", "instance", "clock"})
    if not url.path:
        raise UsageError("world:// needs a scene, e.g. world://default", where=url.raw)
    clock = url.get("clock", "manual")
    if clock not in ("manual", "real"):
        raise UsageError(f"clock must be 'manual' or 'real', got {clock!r}", where=url.raw)
    world = shared_world(url.path, url.get("bus") or None, url.get("instance", ""))
    if clock == "real":
        world.use_real_clock()
    else:
        world.use_manual_clock()
    return world


class World:
    """A scene in motion. Rendering from several threads is safe; changing the scene (time,
    screen, heads) while another thread renders gives that frame either state."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self._time_s = 0.0
        self._real_t0: float | None = None
        self._manual = False
        self._bus_name: str | None = None
        self._angles: dict[str, tuple[float, float]] = {}
        self._frames: dict[str, int] = dict.fromkeys(scene.cameras, 0)
        self._lock = threading.Lock()
        self._warned: set[str] = set()
        self._statics = _static_prims(scene)
        # Per camera, the cast of the static primitives from its last pose (see render_layered).
        self._statics_version = 0
        self._layers: dict[str, dict] = {}
        self._screen_image: np.ndarray | None = None
        self._screen_pitch_m: float | None = None
        self._screen_mip: Mip | None = None
        self._screen_T: np.ndarray | None = None
        self._screen_override = False

    def close(self) -> None:
        """Forget this world in the shared registry (frees its textures once unreferenced)."""
        with _lock:
            for key in [k for k, v in _worlds.items() if v is self]:
                del _worlds[key]

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what is there -----------------------------------------------------------------------
    @property
    def cameras(self) -> list[str]:
        """Camera names, in scene order."""
        return list(self.scene.cameras)

    def camera_spec(self, camera: str) -> CameraSpec:
        if camera not in self.scene.cameras:
            raise UsageError(f"no camera {camera!r} in scene {self.scene.name!r} (cameras: "
                             f"{', '.join(self.scene.cameras)})")
        return self.scene.cameras[camera]

    @property
    def stamp_ns(self) -> int:
        """Scene time in integer nanoseconds."""
        return round(self.time_s * 1e9)

    # -- time --------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Scene time (s): set/advanced by hand, plus wall-clock time with the real clock."""
        if self._real_t0 is None:
            return self._time_s
        return self._time_s + time.monotonic() - self._real_t0

    def use_real_clock(self) -> None:
        """From now on scene time also runs with the wall clock (live ``sim://`` cameras),
        unless someone drives the time by hand (:meth:`use_manual_clock` wins)."""
        if self._real_t0 is None and not self._manual:
            self._real_t0 = time.monotonic()

    def use_manual_clock(self) -> None:
        """Scene time moves only by :meth:`advance`/:meth:`set_time` from now on (a
        ``world://`` handle with the default ``clock=manual`` drives the scene)."""
        self._time_s, self._real_t0, self._manual = self.time_s, None, True

    def advance(self, dt_s: float | None = None) -> float:
        """Move scene time on by ``dt_s`` (default one frame at the scene's fps)."""
        self._time_s += 1.0 / self.scene.render.fps if dt_s is None else float(dt_s)
        return self.time_s

    def set_time(self, t_s: float) -> None:
        self._time_s = float(t_s) - (self.time_s - self._time_s)

    # -- heads -------------------------------------------------------------------------------
    def attach_bus(self, name: str | None) -> None:
        """Follow the present positions of the servos on simulated bus ``name`` (None: stop)."""
        self._bus_name = name

    def set_head_angles(self, head: str, pan_rad: float, tilt_rad: float) -> None:
        """Fix a head's joint angles (overrides the bus)."""
        if head not in self.scene.heads:
            raise UsageError(f"no head {head!r} in scene {self.scene.name!r}")
        self._angles[head] = (float(pan_rad), float(tilt_rad))

    def clear_head_angles(self, head: str | None = None) -> None:
        """Undo :meth:`set_head_angles` for ``head`` (None: all heads)."""
        if head is None:
            self._angles.clear()
        else:
            self._angles.pop(head, None)

    def head_angles(self, head: str) -> tuple[float, float]:
        """Joint angles (pan_rad, tilt_rad) of ``head`` now."""
        spec = self.scene.heads[head]
        if head in self._angles:
            return self._angles[head]
        if self._bus_name is not None:
            from mocks.dxlsim.registry import get_bus  # the bus may be created after the world

            try:
                bus = get_bus(self._bus_name)
            except KeyError:
                # Nobody opened the bus yet: its servos would start at tick 2048 (0 rad),
                # which is where a bus created later will find them too.
                if self._bus_name not in self._warned:
                    self._warned.add(self._bus_name)
                    log.warning("simulated bus %r is not open yet: heads of scene %r rest at "
                                "servo 0 rad until it is", self._bus_name, self.scene.name)
                return spec.joint_rad(0.0, 0.0)
            pan_s = bus.servo(spec.pan_id).present_position_rad()
            tilt_s = bus.servo(spec.tilt_id).present_position_rad()
            return spec.joint_rad(pan_s, tilt_s)
        return spec.initial_pan_rad, spec.initial_tilt_rad

    def camera_pose(self, camera: str) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV world-to-camera ``(R (3, 3), t (3,))`` now."""
        head = self.camera_spec(camera).head
        pan, tilt = self.head_angles(head)
        return self.scene.heads[head].kinematics.rt_cam_world(pan, tilt)

    # -- the screen --------------------------------------------------------------------------
    def set_screen_image(self, image: np.ndarray | None, pixel_pitch_m: float | None = None
                         ) -> None:
        """Show ``image`` 1:1 on the LCD (its active area becomes the image's size); None:
        back to the scene's image. ``pixel_pitch_m`` overrides the screen's pitch."""
        if image is not None:
            image = np.asarray(image)
            if image.ndim == 2:
                image = np.repeat(image[:, :, None], 3, axis=2)
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
                raise UsageError(f"screen image must be uint8 grey or BGR, got {image.shape} "
                                 f"{image.dtype}")
        self._screen_image, self._screen_pitch_m, self._screen_mip = image, pixel_pitch_m, None

    def set_screen_pose(self, T_world_screen: np.ndarray | None) -> None:
        """Put the screen at ``T_world_screen`` (4, 4); None: follow the scene path again."""
        self._screen_T = None if T_world_screen is None else np.asarray(T_world_screen, float)
        self._screen_override = T_world_screen is not None

    def hide_screen(self) -> None:
        """Take the screen out of the scene (until set_screen_pose)."""
        self._screen_T, self._screen_override = None, True

    def screen_geometry(self) -> dict[str, Any] | None:
        """The screen now: pose, pitch, size in pixels, bezel; None when absent."""
        spec = self.scene.screen
        if spec is None:
            return None
        T = self._screen_pose_now()
        img = self._screen_texture_image()
        return {"T_world_screen": T, "pixel_pitch_m": self._pitch(),
                "width_px": int(img.shape[1]), "height_px": int(img.shape[0]),
                "bezel_m": spec.bezel_m}

    def screen_poses_facing(self, camera: str, n: int, seed: int = 0, *,
                            fill: tuple[float, float] = (0.35, 0.8),
                            max_tilt_deg: float = 40.0) -> list[np.ndarray]:
        """``n`` screen poses in front of ``camera`` (as someone waving it would hold it):
        the screen centre on the ray of a random pixel, covering ``fill`` of the image width,
        turned up to ``max_tilt_deg`` away from facing the camera, rolled a little."""
        cam = self.camera_spec(camera)
        R, t = self.camera_pose(camera)
        c = -R.T @ t
        rng = np.random.default_rng(seed)
        img = self._screen_texture_image()
        width_m = img.shape[1] * self._pitch()
        w, h = cam.image_size
        out = []
        for _ in range(n):
            frac = rng.uniform(*fill)
            d = width_m * cam.K[0, 0] / (frac * w)
            # Keep the whole screen in view (roughly: tilt and lens shrink or grow it a bit).
            fv = frac * w * img.shape[0] / img.shape[1] / h
            mu, mv = min(0.5, frac / 2 + 0.06), min(0.5, fv / 2 + 0.06)
            u = rng.uniform(mu, 1 - mu) * w
            v = rng.uniform(mv, 1 - mv) * h
            ray = np.array([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], 1])
            centre = c + R.T @ (ray / np.linalg.norm(ray) * d)
            tilt = np.deg2rad(rng.uniform(0, max_tilt_deg))
            az = rng.uniform(0, 2 * np.pi)
            off = np.array([math.cos(az), math.sin(az), 0.0]) * math.tan(tilt) * d
            facing = c + R.T @ off
            spec = self.scene.screen
            T = screen_pose(centre, facing, rng.uniform(-0.3, 0.3), spec)
            # screen_pose keeps rows pointing down in the world; re-roll so they point down in
            # the camera image (a person holds a screen upright as they see it).
            T = _upright_in_camera(T, R, centre)
            out.append(T)
        return out

    # -- the marker --------------------------------------------------------------------------
    def marker_position(self) -> np.ndarray | None:
        """(3,) marker centre now, or None without a marker."""
        m = self.scene.marker
        return None if m is None else m.position(self.time_s)

    # -- rendering ---------------------------------------------------------------------------
    def add_primitive(self, prim: Rect | Sphere | Disc) -> None:
        """Put one more object (mocks.world.render primitive) into the scene, e.g. test dots."""
        self._statics.append(prim)
        self._statics_version += 1

    def primitives(self) -> list:
        """Everything in the scene now (world coordinates)."""
        prims = list(self._statics)
        T = self._screen_pose_now()
        spec = self.scene.screen
        if T is not None and spec is not None:
            if self._screen_mip is None:
                self._screen_mip = Mip(self._screen_texture_image())
            mip, p, b = self._screen_mip, self._pitch(), spec.bezel_m
            R = T[:3, :3]
            prims.append(Rect(origin=T[:3, 3] - R @ [b, b, 0], axis_u=R[:, 0], axis_v=R[:, 1],
                              size_m=(mip.width * p + 2 * b, mip.height * p + 2 * b),
                              texture=mip, texel_m=p, tex_offset_m=(b, b),
                              border=(25.0, 25.0, 28.0), shade=spec.brightness, one_sided=True,
                              name="screen"))
        m = self.scene.marker
        if m is not None:
            pos = m.position(self.time_s)
            if m.kind == "ball":
                prims.append(Sphere(pos, m.radius_m, m.colour_bgr, name="marker"))
            else:
                prims.append(Disc(pos, (0, 0, 1), m.radius_m, m.colour_bgr, name="marker"))
        return prims

    def render(self, camera: str, *, supersample: int | None = None, noise: bool = True
               ) -> np.ndarray:
        """The frame ``camera`` sees now: (h, w, 3) BGR or (h, w) grey uint8."""
        cam = self.camera_spec(camera)
        R, t = self.camera_pose(camera)
        r = self.scene.render
        with self._lock:   # cameras may grab from several threads; frame numbers stay unique
            k = self._frames[camera]
            self._frames[camera] = k + 1
        idx = self.cameras.index(camera)
        sensor = Sensor(blur_px=r.blur_px, exposure=r.exposure,
                        noise_std=r.noise_std if noise else 0.0,
                        shot_noise=r.shot_noise if noise else 0.0,
                        rng=np.random.default_rng([self.scene.seed, idx, k]))
        prims = self.primitives()
        n_static = len(self._statics)
        return render_layered(prims[:n_static], prims[n_static:], R, t, cam.K, cam.dist,
                              cam.image_size, cache=self._layers.setdefault(camera, {}),
                              static_key=self._statics_version,
                              supersample=supersample or r.supersample,
                              background=(0.0, 0.0, 0.0), channels=3 if cam.colour else 1,
                              sensor=sensor)

    # -- ground truth ------------------------------------------------------------------------
    def ground_truth(self, camera: str | None = None) -> dict[str, Any]:
        """Intrinsics, poses, head kinematics, marker and screen, now (plain lists)."""
        cams = {}
        for name, c in self.scene.cameras.items():
            R, t = self.camera_pose(name)
            pan, tilt = self.head_angles(c.head)
            cams[name] = {"K": c.K.tolist(), "dist": c.dist.tolist(),
                          "image_size": list(c.image_size), "head": c.head,
                          "R": R.tolist(), "t": t.tolist(), "centre": (-R.T @ t).tolist(),
                          "pan_rad": pan, "tilt_rad": tilt}
        if camera is not None:
            self.camera_spec(camera)
            return {"camera": camera, "time_s": self.time_s, **cams[camera],
                    "kinematics": self.scene.heads[cams[camera]["head"]].kinematics.to_dict()}
        heads = {n: {"kinematics": h.kinematics.to_dict(), "pan_id": h.pan_id,
                     "tilt_id": h.tilt_id,
                     "pan": {"direction": h.pan.direction, "offset_deg": h.pan.offset_deg},
                     "tilt": {"direction": h.tilt.direction, "offset_deg": h.tilt.offset_deg}}
                 for n, h in self.scene.heads.items()}
        m = self.scene.marker
        marker = None if m is None else {
            "kind": m.kind, "radius_m": m.radius_m, "height_m": m.height_m,
            "colour_bgr": list(m.colour_bgr), "trajectory": m.trajectory,
            "position": m.position(self.time_s).tolist()}
        scr = self.screen_geometry()
        if scr is not None and scr["T_world_screen"] is not None:
            scr["T_world_screen"] = scr["T_world_screen"].tolist()
        return {"scene": self.scene.name, "time_s": self.time_s, "cameras": cams,
                "heads": heads, "marker": marker, "screen": scr,
                "room": {"min": self.scene.room_min.tolist(), "max": self.scene.room_max.tolist()}}

    # -- internals ---------------------------------------------------------------------------
    def _pitch(self) -> float:
        spec = self.scene.screen
        return self._screen_pitch_m or (spec.pitch_m if spec else 0.000265)

    def _screen_texture_image(self) -> np.ndarray:
        spec = self.scene.screen
        if self._screen_image is not None:
            return self._screen_image
        if spec is not None and spec.image is not None:
            return spec.image
        if spec is None:
            raise UsageError(f"scene {self.scene.name!r} has no [screen]")
        self._screen_image = feature_texture((spec.width_px, spec.height_px),
                                             self.scene.seed + 7777, base_bgr=(200, 200, 200))
        return self._screen_image

    def _screen_pose_now(self) -> np.ndarray | None:
        spec = self.scene.screen
        if spec is None:
            return None
        if self._screen_override:
            return self._screen_T
        if not spec.path:
            return None
        ts = [k[0] for k in spec.path]
        t = float(np.clip(self.time_s, ts[0], ts[-1]))
        i = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, max(0, len(ts) - 2)))
        if len(ts) == 1:
            _, c, f, r = spec.path[0]
            return screen_pose(c, f, r, spec)
        (t0, c0, f0, r0), (t1, c1, f1, r1) = spec.path[i], spec.path[i + 1]
        a = (t - t0) / (t1 - t0)
        return screen_pose(c0 + a * (c1 - c0), f0 + a * (f1 - f0), r0 + a * (r1 - r0), spec)


def _upright_in_camera(T: np.ndarray, R_cam_world: np.ndarray, centre: np.ndarray) -> np.ndarray:
    # Roll the screen about its normal so its rows point along the camera's image y as closely
    # as possible, keeping its centre fixed.
    Rs = T[:3, :3]
    y_cam_in_world = R_cam_world[1]
    z = Rs[:, 2]
    y = y_cam_in_world - (y_cam_in_world @ z) * z
    if np.linalg.norm(y) < 1e-9:
        return T
    y /= np.linalg.norm(y)
    roll = math.atan2(np.cross(Rs[:, 1], y) @ z, Rs[:, 1] @ y)
    R_new = axis_angle(z, roll) @ Rs
    half = Rs.T @ (centre - T[:3, 3])          # the centre in screen coordinates
    return to_T(R_new, centre - R_new @ half)


_SEED_OF = {"top": 0, "y0": 1, "y1": 2, "x0": 3, "x1": 4, "bottom": 5}   # texture seeds


def _static_prims(scene: Scene) -> list:
    """The room, boxes and planes with their seeded textures (built once per world)."""
    light = np.asarray(scene.render.light, float)
    light /= np.linalg.norm(light)
    amb = scene.render.ambient

    def rect(name: str, origin, u, v, size, texel, seed, base, image=None) -> Rect:
        if image is None:
            tex_px = (max(2, round(size[0] / texel)), max(2, round(size[1] / texel)))
            image = feature_texture(tex_px, seed, base_bgr=base)
            texel_u = size[0] / tex_px[0]
        else:
            texel_u = size[0] / image.shape[1]
        n = np.cross(np.asarray(u, float), np.asarray(v, float))
        shade = amb + (1 - amb) * abs(float(n @ light)) / max(np.linalg.norm(n), 1e-12)
        return Rect(origin=origin, axis_u=u, axis_v=v, size_m=tuple(size),
                    texture=Mip(image, exact=False),
                    texel_m=texel_u, shade=shade, name=name)

    lo, hi = scene.room_min, scene.room_max
    dx, dy, dz = hi - lo
    s0 = scene.seed * 1000
    t = scene.texel_m
    room = {
        "floor": rect("floor", lo, (1, 0, 0), (0, 1, 0), (dx, dy), t, s0 + 1, (110, 120, 130)),
        "ceiling": rect("ceiling", [lo[0], lo[1], hi[2]], (1, 0, 0), (0, 1, 0), (dx, dy), t * 2,
                        s0 + 2, (215, 215, 215)),
        "wall_y0": rect("wall_y0", [lo[0], lo[1], hi[2]], (1, 0, 0), (0, 0, -1), (dx, dz), t,
                        s0 + 3, (170, 180, 190)),
        "wall_y1": rect("wall_y1", [hi[0], hi[1], hi[2]], (-1, 0, 0), (0, 0, -1), (dx, dz), t,
                        s0 + 4, (160, 175, 185)),
        "wall_x0": rect("wall_x0", [lo[0], hi[1], hi[2]], (0, -1, 0), (0, 0, -1), (dy, dz), t,
                        s0 + 5, (185, 175, 165)),
        "wall_x1": rect("wall_x1", [hi[0], lo[1], hi[2]], (0, 1, 0), (0, 0, -1), (dy, dz), t,
                        s0 + 6, (175, 185, 170)),
    }
    # Box faces in slab order: x-lo, x-hi, y-lo, y-hi, z-lo, z-hi.
    prims: list = [Box(lo, hi, [room[k] for k in ("wall_x0", "wall_x1", "wall_y0", "wall_y1",
                                                  "floor", "ceiling")], inside=True,
                       name="room")]
    for bi, (name, bl, bh, texel) in enumerate(scene.boxes):
        ex, ey, ez = bh - bl
        faces = [
            ("x0", [bl[0], bh[1], bh[2]], (0, -1, 0), (0, 0, -1), (ey, ez)),
            ("x1", [bh[0], bl[1], bh[2]], (0, 1, 0), (0, 0, -1), (ey, ez)),
            ("y0", [bl[0], bl[1], bh[2]], (1, 0, 0), (0, 0, -1), (ex, ez)),
            ("y1", [bh[0], bh[1], bh[2]], (-1, 0, 0), (0, 0, -1), (ex, ez)),
            ("bottom", list(bl), (1, 0, 0), (0, 1, 0), (ex, ey)),
            ("top", [bl[0], bl[1], bh[2]], (1, 0, 0), (0, 1, 0), (ex, ey)),
        ]
        on_floor = bl[2] <= lo[2] + 1e-9    # its bottom is never seen: no texture for it
        rects = [None if (face == "bottom" and on_floor) else
                 rect(f"{name}.{face}", o, u, v, size, texel, s0 + 100 + 10 * bi + _SEED_OF[face],
                      (90 + 20 * (bi % 5), 120, 150 - 10 * (bi % 4)))
                 for face, o, u, v, size in faces]
        prims.append(Box(bl, bh, rects, name=name))
    for pi, q in enumerate(scene.planes):
        prims.append(rect(q["name"], q["origin"], q["axis_u"], q["axis_v"], q["size_m"],
                          q["texel_m"], s0 + 500 + pi, (140, 140, 140), q["image"]))
    return prims
