"""Live intrinsics with the display in the loop: scale follows distance, sequences when still."""

from __future__ import annotations

import json
import threading
import urllib.request

import cv2
import numpy as np
from intrinsics_helpers import IMAGE_SIZE, K_TRUE, plane_homography, plane_poses, warp_view

from calibrate.intrinsics import LiveCalibration
from calibrate.pattern import generate_pattern
from calibrate.pattern_features import PatternDetector
from drivers.camera import EndOfStream, Frame
from rig.display import DisplayServer
from rig.live_intrinsics import run_live

PITCH = 0.25e-3


class _ScreenCamera:
    """A camera looking at whatever the display shows; the screen moves between pattern frames
    (one pose per pattern-mode grab) and stays put while the sequence plays."""

    def __init__(self, display: DisplayServer, poses):
        self.display, self.poses, self.i, self.n = display, poses, 0, 0

    def grab(self):
        st = self.display.state()
        if st["mode"] == "pattern":
            if self.i >= len(self.poses):
                raise EndOfStream()
            R, t = self.poses[self.i]
            self.i += 1
            png = self.display.image_png("pattern", st["scale"])
        else:
            R, t = self.poses[self.i - 1]
            png = self.display.image_png("sequence", st["frame"])
        tex = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
        self.n += 1
        img = warp_view(tex, plane_homography(K_TRUE, R, t, PITCH), IMAGE_SIZE)
        return Frame(image=img, stamp_ns=self.n, index=self.n, camera="cam0")


def _fake_page(display: DisplayServer, stop: threading.Event) -> None:
    # What page.js does, over HTTP: poll the state, report it shown.
    while not stop.is_set():
        with urllib.request.urlopen(display.url() + "state.json", timeout=5) as r:
            st = json.loads(r.read())
        body = json.dumps({"version": st["version"], "shown": st["mode"]}).encode()
        req = urllib.request.Request(display.url() + "status", data=body, method="POST")
        urllib.request.urlopen(req, timeout=5).close()
        stop.wait(0.005)


def test_live_loop_scales_the_pattern_and_plays_sequences_when_still():
    pattern = generate_pattern(640, 400, PITCH * 1e3, seed=3)
    det = PatternDetector(pattern)
    size = (640 * PITCH, 400 * PITCH)
    near = plane_poses(12, size, K_TRUE, IMAGE_SIZE, seed=4, depth_m=(0.15, 0.2))
    # Far away: at scale 1 the texture is finer than a camera pixel.
    far = plane_poses(3, size, K_TRUE, IMAGE_SIZE, seed=5, depth_m=(0.7, 0.8))
    # Held still in the middle of the view: the sequence plays once.
    R = cv2.Rodrigues(np.array([0.2, -0.15, 0.05]))[0]
    t = np.array([0.0, 0.0, 0.17]) - R @ np.array([size[0] / 2, size[1] / 2, 0.0])
    still = [(R, t)] * 5
    poses = far + still + near
    with DisplayServer(pattern) as display:
        stop = threading.Event()
        page = threading.Thread(target=_fake_page, args=(display, stop), daemon=True)
        page.start()
        try:
            cam = _ScreenCamera(display, poses)
            live = LiveCalibration(IMAGE_SIZE, focal_rel_std=3e-3, centre_std_px=1.0,
                                   min_views=6, min_coverage=0.5)
            res = run_live(cam, None, live, display=display, pattern_detector=det, settle_s=0)
        finally:
            stop.set()
            page.join(5)
    assert max(res.scales) >= 3  # the far screen was shown coarser
    assert res.scales[-1] == 1  # and at 1:1 again once near
    assert res.sequences == 1
    seq_views = [v for v in live.views if v.name.startswith("seq")]
    assert len(seq_views) == 1 and len(seq_views[0].image_xy) > 500
    assert res.status.done, res.status.message
    assert abs(res.status.K[0, 0] - K_TRUE[0, 0]) < 5 * res.status.std["fx"] + 0.2
