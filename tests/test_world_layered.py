"""The layered renderer (static layer cached per camera pose) gives the very same frames as a
full render, also after the camera, the static scene or the dynamic objects change."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.registry import open_device
from mocks.world.render import Sensor, Sphere, render_primitives


def _full(world, camera, ss):
    R, t = world.camera_pose(camera)
    cam = world.camera_spec(camera)
    r = world.scene.render
    return render_primitives(world.primitives(), R, t, cam.K, cam.dist, cam.image_size,
                             supersample=ss, background=(0, 0, 0), channels=3,
                             sensor=Sensor(blur_px=r.blur_px, exposure=r.exposure, noise_std=0,
                                           shot_noise=0, rng=np.random.default_rng(0)))


@pytest.mark.parametrize("ss", [1, 2])
def test_layered_equals_full_render(ss):
    world = open_device("simulators", f"world://walls?instance=layered-{ss}")
    try:
        T = world.screen_poses_facing("cam1", 2, seed=1)
        steps = [("marker", lambda: world.set_time(4.0)),
                 ("marker again", lambda: world.set_time(9.5)),
                 ("screen", lambda: world.set_screen_pose(T[0])),
                 ("screen moves", lambda: world.set_screen_pose(T[1])),
                 ("head turns", lambda: world.set_head_angles("head1", 0.2, -0.1)),
                 ("static scene changes", lambda: world.add_primitive(
                     Sphere(np.array([4.0, 2.0, 0.5]), 0.3, (0, 200, 0), name="dot"))),
                 ("no screen", world.hide_screen)]
        for what, change in steps:
            change()
            a = world.render("cam1", supersample=ss, noise=False)
            assert np.array_equal(a, _full(world, "cam1", ss)), what
    finally:
        world.close()
