"""Scene files: validation with file and field in every error; what the world renders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from world_helpers import TINY_SCENE, write_tiny_scene

from drivers.errors import FormatError
from mocks.world.render import project_points
from mocks.world.scene import load_scene
from mocks.world.simulator import World


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    return World(load_scene(write_tiny_scene(tmp_path_factory.mktemp("scene"))))


def test_default_scene_loads_with_six_cameras_and_twelve_servos() -> None:
    s = load_scene("default")
    assert list(s.cameras) == [f"cam{i}" for i in range(6)]
    ids = sorted(i for h in s.heads.values() for i in (h.pan_id, h.tilt_id))
    assert ids == list(range(1, 13))
    assert np.allclose(s.room_max - s.room_min, [8, 6, 3])


@pytest.mark.parametrize("old, new, field", [
    ('dist = [-0.1, 0.02, 0.0, 0.0, 0.0]', 'dist = [-0.1, 0.02, 0.0]', "cameras.cam0.dist"),
    ('head = "head0"', 'head = "head7"', "cameras.cam0.head"),
    ("tilt_id = 4", "tilt_id = 1", "heads"),
    ("pan = {direction = -1", "pan = {direction = 2", "heads.head1.pan.direction"),
    ("radius_m = 0.08", "radius_m = -0.08", "marker.radius_m"),
    ('kind = "ellipse"', 'kind = "spiral"', "marker.trajectory.kind"),
    ("seed = 3", "sed = 3", "scene.sed"),
    ("K = [[130.0, 0.0, 80.5]", "K = [[130.0, 0.0]", "cameras.cam0.K"),
])
def test_bad_scene_files_name_the_field(tmp_path: Path, old: str, new: str, field: str) -> None:
    assert old in TINY_SCENE
    p = write_tiny_scene(tmp_path, TINY_SCENE.replace(old, new, 1))
    with pytest.raises(FormatError) as err:
        load_scene(p)
    assert err.value.field is not None and err.value.field.startswith(field)
    assert str(p) in str(err.value)


def test_broken_toml_and_missing_file(tmp_path: Path) -> None:
    p = write_tiny_scene(tmp_path, "[scene\nname=")
    with pytest.raises(FormatError, match="invalid TOML"):
        load_scene(p)
    with pytest.raises(FormatError, match="no such scene file"):
        load_scene(tmp_path / "none.toml")


def test_marker_is_rendered_where_it_projects(world: World) -> None:
    world.set_time(3.0)
    pos = world.marker_position()
    R, t = world.camera_pose("cam0")
    cam = world.camera_spec("cam0")
    u, v = project_points(pos[None], R, t, cam.K, cam.dist)[0]
    img = world.render("cam0", noise=False)
    b, g, r = img[round(v), round(u)].astype(int)
    assert r > 150 and g < 80 and b < 80          # the red ball (BGR colour_bgr)


def test_screen_shows_its_image_with_bezel_and_a_dark_back(world: World) -> None:
    img = np.full((60, 80, 3), (0, 255, 0), np.uint8)
    world.set_screen_image(img, 0.004)
    T = world.screen_poses_facing("cam0", 1, seed=2)[0]
    world.set_screen_pose(T)
    geom = world.screen_geometry()
    assert geom["width_px"] == 80 and geom["pixel_pitch_m"] == 0.004
    R, t = world.camera_pose("cam0")
    cam = world.camera_spec("cam0")
    centre = T[:3, :3] @ [0.16, 0.12, 0] + T[:3, 3]
    u, v = project_points(centre[None], R, t, cam.K, cam.dist)[0]
    front = world.render("cam0", noise=False)
    assert front[round(v), round(u)].tolist() == [0, 255, 0]
    # just outside the active area: the bezel (dark)
    edge = T[:3, :3] @ [-0.005, 0.12, 0] + T[:3, 3]
    ue, ve = project_points(edge[None], R, t, cam.K, cam.dist)[0]
    assert front[round(ve), round(ue)].max() < 60
    # turned around, the screen shows its back
    flip = T.copy()
    flip[:3, 0] *= -1
    flip[:3, 2] *= -1
    flip[:3, 3] = centre - flip[:3, :3] @ [0.16, 0.12, 0]
    world.set_screen_pose(flip)
    back = world.render("cam0", noise=False)
    assert back[round(v), round(u)].max() < 60
    world.set_screen_pose(None)
    world.set_screen_image(None)


def test_scene_frames_are_feature_rich_and_repeatable(world: World) -> None:
    world = World(world.scene)      # fresh frame counters: noise is seeded per frame
    a = world.render("cam0")
    sift = cv2.SIFT_create()
    kps = sift.detect(cv2.cvtColor(a, cv2.COLOR_BGR2GRAY))
    assert len(kps) > 60      # 160 x 120 px
    world2 = World(world.scene)
    world2.set_time(0.0)
    assert np.array_equal(world2.render("cam0"), a)     # same seed, same frame, same noise
    assert not np.array_equal(world2.render("cam0"), a)  # the next frame's noise differs


def test_ground_truth_is_consistent_with_the_kinematics(world: World) -> None:
    world.set_head_angles("head0", 0.1, -0.05)
    gt = world.ground_truth()
    c = gt["cameras"]["cam0"]
    kin = world.scene.heads["head0"].kinematics
    R, t = kin.rt_cam_world(0.1, -0.05)
    assert np.allclose(c["R"], R) and np.allclose(c["t"], t)
    assert gt["heads"]["head1"]["pan"] == {"direction": -1, "offset_deg": 5.0}
    assert gt["marker"]["radius_m"] == 0.08
    world.clear_head_angles()
    assert world.head_angles("head0") == (0.0, 0.0)


def test_marker_trajectories_and_screen_path(tmp_path: Path) -> None:
    text = TINY_SCENE.replace('''[marker.trajectory]
kind = "ellipse"
centre = [2.0, 1.5]
radii = [1.0, 0.6]
period_s = 20.0''', '''[marker.trajectory]
kind = "waypoints"
points = [[1.0, 1.0], [3.0, 1.0], [3.0, 2.0]]
speed_m_s = 0.5''').replace('''bezel_mm = 10.0''', '''bezel_mm = 10.0

[[screen.path]]
t_s = 0.0
centre = [1.0, 1.0, 1.2]
facing = [0.2, 0.2, 2.2]

[[screen.path]]
t_s = 4.0
centre = [3.0, 1.0, 1.2]
facing = [3.8, 0.2, 2.2]''')
    w = World(load_scene(write_tiny_scene(tmp_path, text)))
    m = w.scene.marker
    assert np.allclose(m.position(0.0), [1.0, 1.0, 1.0])
    assert np.allclose(m.position(5.0), [3.0, 1.5, 1.0])          # 2.5 m along
    loop = 2 + 1 + np.sqrt(5)                                    # back to the start
    assert np.allclose(m.position(2 * loop + 1.0), [1.5, 1.0, 1.0])
    w.set_time(2.0)
    T = w.screen_geometry()["T_world_screen"]
    centre = T[:3, :3] @ [320 * 0.0005, 240 * 0.0005, 0] + T[:3, 3]
    assert np.allclose(centre, [2.0, 1.0, 1.2])
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))
    w.advance(1.0)
    assert w.time_s == 3.0
    w.hide_screen()
    assert w.screen_geometry()["T_world_screen"] is None
    assert all(p.name != "screen" for p in w.primitives())


def test_disc_marker_is_rendered_where_it_projects(tmp_path: Path) -> None:
    text = TINY_SCENE.replace('kind = "ball"', 'kind = "disc"')
    w = World(load_scene(write_tiny_scene(tmp_path, text)))
    w.set_time(4.0)
    pos = w.marker_position()
    R, t = w.camera_pose("cam0")
    cam = w.camera_spec("cam0")
    u, v = project_points(pos[None], R, t, cam.K, cam.dist)[0]
    img = w.render("cam0", noise=False)
    b, g, r = img[round(v), round(u)].astype(int)
    assert r > 150 and g < 80 and b < 80
    assert any(p.name == "marker" and type(p).__name__ == "Disc" for p in w.primitives())


def test_unreadable_image_files_and_bad_screen_images_are_refused(tmp_path: Path,
                                                                  world: World) -> None:
    from drivers.errors import UsageError
    from mocks.world.mip import Mip

    text = TINY_SCENE + '\n[[planes]]\nname = "poster"\norigin = [1, 0.01, 2]\n' \
        'axis_u = [1, 0, 0]\naxis_v = [0, 0, -1]\nsize_m = [0.5, 0.7]\nimage = "missing.png"\n'
    with pytest.raises(FormatError, match="cannot read image") as err:
        load_scene(write_tiny_scene(tmp_path, text))
    assert err.value.field == "planes[0].image"
    with pytest.raises(UsageError, match="uint8 grey or BGR"):
        world.set_screen_image(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="uint8"):
        Mip(np.zeros((4, 4, 2), np.uint8))


def test_plane_with_an_image_file_shows_it(tmp_path: Path) -> None:
    poster = np.zeros((70, 50, 3), np.uint8)
    poster[:] = (0, 200, 0)
    cv2.imwrite(str(tmp_path / "poster.png"), poster)
    text = TINY_SCENE + '\n[[planes]]\nname = "poster"\norigin = [1.5, 2.99, 2.0]\n' \
        'axis_u = [1, 0, 0]\naxis_v = [0, 0, -1]\nsize_m = [1.0, 1.4]\nimage = "poster.png"\n'
    w = World(load_scene(write_tiny_scene(tmp_path, text)))
    R, t = w.camera_pose("cam0")
    cam = w.camera_spec("cam0")
    u, v = project_points(np.array([[2.0, 2.99, 1.3]]), R, t, cam.K, cam.dist)[0]
    b, g, r = w.render("cam0", noise=False)[round(v), round(u)].astype(int)
    assert g > 100 and r < 30 and b < 30
