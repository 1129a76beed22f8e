"""The devices of one rig run: cameras and heads opened from the config's URLs.

A simulated rig (``[rig] scene = "world://default?bus=demo"``) also gets the world handle: the
pipeline then plays the person who waves the screen and carries the marker. Everything else
(grabbing frames, moving heads over the Dynamixel bus) goes through the same drivers a real rig
uses.
"""

from __future__ import annotations

import contextlib
import logging
from typing import Any

from drivers.camera import Camera
from drivers.dynamixel.head import PanTiltHead
from drivers.registry import open_device
from rig.config import RigConfig

log = logging.getLogger("rig.pipeline")

__all__ = ["Session"]


class Session:
    """Cameras, heads and (simulated rigs) the world of ``config``; a context manager that
    closes every device on exit and, when leaving on an exception or Ctrl-C, first turns the
    torque off on every head configured so (a finished run leaves the heads holding)."""

    def __init__(self, config: RigConfig) -> None:
        self.config = config
        self.cameras: dict[str, Camera] = {}
        self.heads: dict[str, PanTiltHead] = {}
        self.buses: dict[str, Any] = {}
        self.world: Any = None
        try:
            if config.scene:
                self.world = open_device("simulators", config.scene)
            for name, h in config.heads.items():
                if h.bus not in self.buses:
                    self.buses[h.bus] = open_device("buses", h.bus)
                self.heads[name] = PanTiltHead(self.buses[h.bus], h)
            for name, c in config.cameras.items():
                self.cameras[name] = open_device("cameras", c.url)
        except BaseException:
            self.close(abort=True)
            raise

    @property
    def simulated(self) -> bool:
        return self.world is not None

    def head_of(self, camera: str) -> PanTiltHead | None:
        h = self.config.cameras[camera].head
        return self.heads.get(h) if h else None

    def close(self, *, abort: bool = False) -> None:
        for head in self.heads.values() if abort else ():
            if head.config.torque_off_on_abort:
                with contextlib.suppress(Exception):
                    head.torque(False)
        for dev in [*self.cameras.values(), *self.buses.values()]:
            with contextlib.suppress(Exception):
                dev.close()
        if self.world is not None:
            with contextlib.suppress(Exception):
                self.world.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(abort=exc_type is not None)
