"""The rig's pages in a real headless Chromium: the pattern at 1:1 device pixels, driven by the
server; the walker's page, whose disc the tracker takes for the marker."""

from __future__ import annotations

import os
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from calibrate.pattern import generate_pattern
from rig.display import DisplayServer, WalkPage
from track.marker import MarkerSpec, detect_marker

pytestmark = pytest.mark.browser
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
W, H = 320, 240
HINT_PX = 70  # the "tap to go full-screen" hint covers the bottom of the page


@pytest.fixture(scope="module", autouse=True)
def need_chromium():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing in CI (.ci/run installs Debian's chromium)")
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")


def _chromium(tmp_path, url, *extra):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
           f"--window-size={W},{H}", "--force-device-scale-factor=1", "--hide-scrollbars",
           "--virtual-time-budget=5000", *extra, url]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr[-2000:]
    return r


def _screenshot(tmp_path, url, flags=cv2.IMREAD_GRAYSCALE):
    shot = tmp_path / "shot.png"
    _chromium(tmp_path, url, f"--screenshot={shot}")
    img = cv2.imread(str(shot), flags)
    assert img is not None and img.shape[:2] == (H, W)
    return img


@pytest.fixture
def server():
    with DisplayServer(generate_pattern(W, H, 0.2, seed=7)) as srv:
        yield srv


def test_pattern_is_shown_one_to_one_and_reported(server, tmp_path):
    v = server.show_pattern(1)
    img = _screenshot(tmp_path, server.url())
    top = slice(0, H - HINT_PX)
    assert np.array_equal(img[top], server.pattern.image[top])
    st = server.status
    assert st is not None and st["version"] == v and st["shown"] == "pattern"
    assert st["scale"] == 1 and st["dpr"] == 1


def test_scaled_pattern_and_sequence_frames_follow_the_state(server, tmp_path):
    v = server.show_pattern(2)
    img = _screenshot(tmp_path, server.url())
    expect = np.repeat(np.repeat(server.pattern.image[:H // 2, :W // 2], 2, 0), 2, 1)
    assert np.array_equal(img[:H - HINT_PX], expect[:H - HINT_PX])
    assert server.status["version"] == v and server.status["scale"] == 2
    k = server.sequence.names.index("phase_x1")
    v = server.show_sequence_frame(k)
    img = _screenshot(tmp_path, server.url())
    assert np.array_equal(img[:H - HINT_PX], server.sequence.frames[k][:H - HINT_PX])
    st = server.status
    assert st["shown"] == "sequence" and st["frame"] == k and st["version"] == v


def test_dom_records_what_is_shown(server, tmp_path):
    server.show_pattern(3)
    dom = _chromium(tmp_path, server.url(), "--dump-dom").stdout
    assert 'data-shown="pattern:3"' in dom and 'src="pattern/3.png"' in dom


@pytest.mark.parametrize("colour", ["170-10", "50-70:100:60"])
def test_the_walkers_page_is_the_marker_and_says_what_is_left(tmp_path, colour):
    """A screen showing the walker's page is found by the tracker's own detector, at the
    disc's centre (56 % of the short side, 60 % down), the advice text around it not taken
    for the marker; the page shows the advice and the step."""
    spec = MarkerSpec.parse(colour)
    with WalkPage(spec, steps=120) as page:
        page.show(step=17, advice="2/6 cameras known; walk to cam4 (0.8 m away)")
        shot = _screenshot(tmp_path, page.url(), cv2.IMREAD_COLOR)
        uv = detect_marker(shot, spec)
        assert uv is not None and np.allclose(uv, (W / 2, 0.6 * H), atol=1.0), uv
        hsv = cv2.cvtColor(shot, cv2.COLOR_BGR2HSV)
        assert (hsv[..., 1] > spec.sat_min).mean() == pytest.approx(
            np.pi * (0.28 * H) ** 2 / (W * H), rel=0.05)       # the disc and nothing else
        dom = _chromium(tmp_path, page.url(), "--dump-dom").stdout
        assert "walk to cam4 (0.8 m away)" in dom and "step 17 of 120" in dom
        page.show(step=40, advice="6/6 cameras known; the walk can stop", done=True,
                  ended=True)
        dom = _chromium(tmp_path, page.url(), "--dump-dom").stdout
        assert "The walk is over. 6/6 cameras known" in dom and "ended at step 40" in dom
