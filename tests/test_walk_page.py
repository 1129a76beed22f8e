"""The SLAT walker's page without a browser: state, no input, the marker's colour (its token
and binding: tests/test_display_server.py)."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from rig.display import WalkPage
from track.marker import MarkerSpec, detect_marker


def _get(url):
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.status, r.read(), r.headers


@pytest.fixture
def page():
    with WalkPage(MarkerSpec.parse("170-10"), steps=40) as p:
        yield p


def test_the_page_and_its_script_are_served(page):
    assert b"walk.js" in _get(page.url())[1]
    assert b"textContent" in _get(page.url() + "walk.js")[1]   # the rig's text, as text


def test_the_page_follows_the_walk(page):
    st = json.loads(_get(page.url() + "walk.json")[1])
    assert (st["step"], st["steps"], st["done"], st["ended"]) == (0, 40, False, False)
    assert st["marker"] == "#ff0000"
    page.show(step=5, advice="1/3 cameras known; walk to cam2 (1.2 m away)")
    page.show(step=6)                  # no new advice: the text stays
    st = json.loads(_get(page.url() + "walk.json")[1])
    assert st["step"] == 6 and st["advice"].endswith("(1.2 m away)") and st["version"] == 2
    page.show(step=9, advice="3/3 cameras known; the walk can stop", done=True, ended=True)
    st = json.loads(_get(page.url() + "walk.json")[1])
    assert st["done"] and st["ended"] and st["step"] == 9


def test_opened_once_a_browser_polls_the_state(page):
    assert not page.opened and not page.wait_opened(0.05)
    _get(page.url())                   # the HTML alone is not a page running
    assert not page.opened
    _get(page.url() + "walk.json")
    assert page.opened and page.wait_opened(0.0)


def test_the_page_takes_no_input(page):
    for method, code in (("POST", 404), ("PUT", 405), ("DELETE", 405)):
        req = urllib.request.Request(page.url() + "walk.json", data=b"{}", method=method)
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=5)
        assert e.value.code == code, method
    assert page.state()["version"] == 0


@pytest.mark.parametrize("text", ["170-10", "50-70:100:60", "100-130", "20-30"])
def test_the_shown_colour_is_the_tracked_one(text):
    """The disc the page shows is detected by the spec it was made for, and by no other of
    these (a camera's colour shifts are another matter: the margins are the spec's)."""
    spec = MarkerSpec.parse(text)
    img = np.zeros((60, 80, 3), np.uint8)
    cv2.circle(img, (40, 30), 12, spec.display_bgr(), -1)
    uv = detect_marker(img, spec)
    assert uv is not None and np.allclose(uv, (40, 30), atol=0.05)
    for other in {"170-10", "50-70:100:60", "100-130", "20-30"} - {text}:
        assert detect_marker(img, MarkerSpec.parse(other)) is None, other
