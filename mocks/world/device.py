"""``sim://SCENE#cam0[?bus=NAME]``: a camera in the simulated world.

SCENE is an embedded scene name (``default``) or a scene TOML path. With ``bus=NAME`` the
camera's view follows the present positions of its head's servos on the simulated Dynamixel
bus ``NAME`` (``dxlsim://?ids=..&name=NAME``), so moving the head over Protocol 2.0 moves the
view. The query may follow the fragment (``sim://default#cam0?bus=demo``, as in rig configs)
or precede it (``sim://default?bus=demo#cam0``).

Parameters: ``bus``, ``clock`` (``real``: default, scene time runs with the wall clock;
``manual``: time moves only when the world's owner advances it), ``instance`` (a separate
world of the same scene), ``noise`` (``0`` renders ideal frames).
"""

from __future__ import annotations

from urllib.parse import parse_qsl

import numpy as np

from drivers.camera import Camera
from drivers.errors import UsageError
from drivers.registry import DeviceUrl
from mocks.world.simulator import World, shared_world

__all__ = ["SimCamera", "open_url"]

_KEYS = {"bus", "clock", "instance", "noise"}


def open_url(url: DeviceUrl) -> SimCamera:
    fragment, _, fquery = url.fragment.partition("?")
    query = dict(url.query)
    query.update(parse_qsl(fquery, keep_blank_values=True))
    merged = DeviceUrl(url.raw, url.scheme, url.path, query, fragment)
    merged.check_keys(_KEYS)
    if not merged.path:
        raise UsageError("sim:// needs a scene, e.g. sim://default#cam0", where=url.raw)
    clock = merged.get("clock", "real")
    if clock not in ("real", "manual"):
        raise UsageError(f"clock must be 'real' or 'manual', got {clock!r}", where=url.raw)
    noise = merged.get("noise", "1")
    if noise not in ("0", "1"):
        raise UsageError(f"noise must be 0 or 1, got {noise!r}", where=url.raw)
    world = shared_world(merged.path, merged.get("bus") or None, merged.get("instance", ""))
    if not fragment:
        raise UsageError(f"name the camera after '#', e.g. sim://{merged.path}#"
                         f"{world.cameras[0]} (cameras: {', '.join(world.cameras)})",
                         where=url.raw)
    world.camera_spec(fragment)   # refuses an unknown camera, listing the known ones
    if clock == "real":
        world.use_real_clock()
    return SimCamera(fragment, url.raw, world, noise=noise == "1")


class SimCamera(Camera):
    """A camera of a :class:`~mocks.world.simulator.World`: each grab renders the view now."""

    def __init__(self, name: str, url: str, world: World, *, noise: bool = True) -> None:
        super().__init__(name, url)
        self.world = world
        self.noise = noise

    def _grab(self, timeout_s: float) -> tuple[np.ndarray, int, None]:
        stamp = self.world.stamp_ns
        return self.world.render(self.name, noise=self.noise), stamp, None

    def _size(self) -> tuple[int, int]:
        return self.world.camera_spec(self.name).image_size

    def _settings(self) -> dict:
        w, h = self._size()
        return {"width": w, "height": h, "fps": self.world.scene.render.fps,
                "scene": self.world.scene.name}

    def ground_truth(self) -> dict:
        """Intrinsics, pose now (OpenCV R, t), head angles and kinematics."""
        return self.world.ground_truth(self.name)
