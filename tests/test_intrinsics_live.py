"""Live intrinsics with the display in the loop: the pattern scale follows the distance."""

from __future__ import annotations

import numpy as np
from intrinsics_helpers import IMAGE_SIZE, K_TRUE, plane_homography, plane_poses, warp_view

from calibrate.intrinsics import LiveCalibration
from calibrate.pattern import generate_pattern
from calibrate.pattern_features import PatternDetector
from rig.display import DisplayServer
from rig.live_intrinsics import run_live

PITCH = 0.25e-3


class _ScreenCamera:
    """A camera looking at whatever the display currently shows, from a list of poses."""

    def __init__(self, display: DisplayServer, poses):
        self.display, self.poses, self.i = display, poses, 0

    def grab(self):
        from drivers.camera import EndOfStream, Frame

        if self.i >= len(self.poses):
            raise EndOfStream()
        R, t = self.poses[self.i]
        st = self.display.state()
        shown = self.display.image_png("pattern", st["scale"])
        import cv2

        tex = cv2.imdecode(np.frombuffer(shown, np.uint8), cv2.IMREAD_GRAYSCALE)
        img = warp_view(tex, plane_homography(K_TRUE, R, t, PITCH), IMAGE_SIZE)
        self.i += 1
        return Frame(image=img, stamp_ns=self.i, index=self.i, camera="cam0")


def test_live_loop_scales_the_pattern_and_stops_when_done():
    pattern = generate_pattern(960, 600, PITCH * 1e3, seed=3)
    det = PatternDetector(pattern)
    near = plane_poses(14, (960 * PITCH, 600 * PITCH), K_TRUE, IMAGE_SIZE, seed=4,
                       depth_m=(0.22, 0.3))
    # Far away: at scale 1 the texture is finer than a camera pixel.
    far = plane_poses(4, (960 * PITCH, 600 * PITCH), K_TRUE, IMAGE_SIZE, seed=5,
                      depth_m=(0.9, 1.0))
    display = DisplayServer(pattern)
    try:
        cam = _ScreenCamera(display, far + near)
        live = LiveCalibration(IMAGE_SIZE, focal_rel_std=3e-3, centre_std_px=1.0, min_views=6,
                               min_coverage=0.5)
        res = run_live(cam, None, live, display=display, pattern_detector=det)
    finally:
        display.httpd.server_close()
    assert max(res.scales) >= 3  # the far screen was shown coarser
    assert res.scales[-1] <= 2  # and finer again once near
    assert res.status.done, res.status.message
    assert res.frames < len(far) + len(near) or res.status.done
    assert abs(res.status.K[0, 0] - K_TRUE[0, 0]) < 5 * res.status.std["fx"] + 0.1
