"""sim:// cameras and world:// simulators through the registry, following the simulated bus."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from world_helpers import TINY_SCENE, write_tiny_scene

from drivers.camera import Camera
from drivers.dynamixel.head import PanTiltHead
from drivers.errors import UserError
from drivers.head_config import HeadConfig, JointConfig
from drivers.registry import open_device
from mocks.dxlsim.registry import remove_bus
from mocks.world.render import Sphere, project_points
from mocks.world.scene import load_scene
from mocks.world.simulator import forget_worlds


@pytest.fixture
def scene(tmp_path: Path):
    forget_worlds()
    yield write_tiny_scene(tmp_path)
    forget_worlds()


def _green_centroid(img: np.ndarray) -> np.ndarray:
    m = (img[..., 1] > 200) & (img[..., 2] < 60) & (img[..., 0] < 60)
    vv, uu = np.nonzero(m)
    assert len(uu) > 3, "the green dot is not in view"
    w = img[vv, uu, 1].astype(float)
    return np.array([(uu * w).sum() / w.sum(), (vv * w).sum() / w.sum()])


def test_registry_opens_sim_camera_with_query_after_fragment(scene: Path) -> None:
    cam = open_device("cameras", f"sim://{scene}#cam1?clock=manual")
    assert isinstance(cam, Camera)
    assert (cam.width, cam.height) == (160, 120)
    f = cam.grab()
    assert f.image.shape == (120, 160) and f.camera == "cam1"   # cam1 is a grey camera
    gt = cam.ground_truth()
    assert gt["camera"] == "cam1" and np.asarray(gt["K"]).shape == (3, 3)
    world = open_device("simulators", f"world://{scene}")
    assert world is cam.world          # the same world: one clock, one screen, one marker
    assert world.cameras == ["cam0", "cam1"]


@pytest.mark.parametrize("url, message", [
    ("sim://{scene}", "name the camera"),
    ("sim://{scene}#cam9", "no camera 'cam9'"),
    ("sim://{scene}#cam0?buss=x", "unknown parameter"),
    ("sim://{scene}#cam0?clock=fast", "clock must be"),
    ("sim://nosuchscene#cam0", "no embedded scene"),
])
def test_bad_sim_urls_say_why(scene: Path, url: str, message: str) -> None:
    with pytest.raises(UserError, match=message):
        open_device("cameras", url.format(scene=scene))


def test_sim_camera_before_its_bus_is_opened_sees_from_the_rest_position(
        scene: Path, caplog: pytest.LogCaptureFixture) -> None:
    # head1 maps servo 0 rad to joint (5 deg, 0): where a bus created later starts too.
    cam = open_device("cameras", f"sim://{scene}#cam1?bus=nobus-here&clock=manual")
    cam.grab()
    assert np.allclose(cam.world.head_angles("head1"), (np.deg2rad(5.0), 0.0))
    assert "not open yet" in caplog.text


def test_moving_the_head_over_the_bus_moves_the_pixel_as_kinematics_predict(
        scene: Path) -> None:
    scene = write_tiny_scene(scene.parent, TINY_SCENE.replace("supersample = 1",
                                                              "supersample = 4"))
    name = "world-test-bus"
    remove_bus(name)
    bus = open_device("buses", f"dxlsim://?ids=1,2,3,4&name={name}&speed=20")
    try:
        cam = open_device("cameras", f"sim://{scene}#cam0?bus={name}&clock=manual&noise=0")
        world = cam.world
        X = np.array([1.9, 1.5, 0.75])          # above the table
        world.add_primitive(Sphere(X, 0.05, (0, 255, 0), emissive=True))
        spec = world.scene.heads["head0"]
        cam_spec = world.camera_spec("cam0")

        def predicted() -> np.ndarray:
            R, t = spec.kinematics.rt_cam_world(*world.head_angles("head0"))
            return project_points(X[None], R, t, cam_spec.K, cam_spec.dist)[0]

        before = _green_centroid(cam.grab().image)
        assert np.linalg.norm(before - predicted()) < 0.3
        head = PanTiltHead(bus, HeadConfig("head0", f"dxlsim://?name={name}", 1, 2))
        measured = head.move_to(np.deg2rad(6.0), np.deg2rad(-4.0))
        assert np.allclose(world.head_angles("head0"), measured, atol=np.deg2rad(0.2))
        after = _green_centroid(cam.grab().image)
        assert np.linalg.norm(after - before) > 10
        assert np.linalg.norm(after - predicted()) < 0.3
    finally:
        bus.close()
        remove_bus(name)


def test_world_applies_the_scene_servo_mapping(scene: Path) -> None:
    # head1 has pan direction -1 and offset 5 deg in the scene; a PanTiltHead configured the
    # same way measures the joint angles the world uses for the camera pose.
    name = "world-test-map"
    remove_bus(name)
    bus = open_device("buses", f"dxlsim://?ids=1,2,3,4&name={name}&speed=20")
    try:
        world = open_device("simulators", f"world://{scene}?bus={name}")
        cfg = HeadConfig("head1", f"dxlsim://?name={name}", 3, 4,
                         pan=JointConfig(offset_deg=5.0, direction=-1))
        measured = PanTiltHead(bus, cfg).move_to(np.deg2rad(-3.0), np.deg2rad(2.0))
        assert np.allclose(world.head_angles("head1"), measured, atol=1e-9)
        assert np.allclose(measured, np.deg2rad([-3.0, 2.0]), atol=np.deg2rad(0.2))
    finally:
        bus.close()
        remove_bus(name)


def test_example_sim_rig_matches_the_default_scene() -> None:
    from rig.config import load_config

    cfg = load_config(Path(__file__).parents[1] / "examples" / "sim-rig.toml")
    assert cfg.scene == "world://default?bus=demo"
    scene = load_scene("default")
    assert sorted(cfg.cameras) == list(scene.cameras)
    for name, cam in cfg.cameras.items():
        head = cfg.heads[cam.head]
        spec = scene.heads[scene.cameras[name].head]
        assert (head.pan_id, head.tilt_id) == (spec.pan_id, spec.tilt_id)
        assert (head.pan.direction, head.pan.offset_deg) == (spec.pan.direction,
                                                             spec.pan.offset_deg)
        assert (head.tilt.direction, head.tilt.offset_deg) == (spec.tilt.direction,
                                                               spec.tilt.offset_deg)
        assert cam.url == f"sim://default#{name}?bus=demo"


def test_a_world_handle_drives_the_clock_of_its_cameras(scene: Path) -> None:
    cam = open_device("cameras", f"sim://{scene}#cam0?clock=real")
    world = open_device("simulators", f"world://{scene}")     # clock=manual: it drives
    assert world is cam.world
    world.set_time(2.0)
    cam.grab()
    assert world.time_s == 2.0
    open_device("cameras", f"sim://{scene}#cam1")              # real clock asked: ignored
    world.advance(0.5)
    assert world.time_s == 2.5
    assert cam.grab().stamp_ns == 2_500_000_000
