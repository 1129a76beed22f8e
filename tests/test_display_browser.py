"""The pattern page in a real headless Chromium: 1:1 device pixels, driven by the server."""

from __future__ import annotations

import os
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from calibrate.pattern import generate_pattern
from rig.display import DisplayServer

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


def _screenshot(tmp_path, url):
    shot = tmp_path / "shot.png"
    _chromium(tmp_path, url, f"--screenshot={shot}")
    img = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (H, W)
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
