"""The pattern display server without a browser: token, state, images, status validation
(the token and binding also for the walker's page, which shares the server)."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from calibrate.pattern import generate_pattern
from rig.display import DisplayServer, WalkPage, scale_for_view
from track.marker import MarkerSpec


@pytest.fixture(scope="module")
def server():
    with DisplayServer(generate_pattern(200, 120, 0.2, seed=2)) as srv:
        yield srv


def _get(url):
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.status, r.read(), r.headers


def _post(url, body: bytes, ctype="application/json"):
    req = urllib.request.Request(url, data=body, method="POST", headers={"Content-Type": ctype})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


@pytest.mark.parametrize("page", ["pattern", "walk"])
def test_loopback_by_default_and_token_required(page):
    """Both of the rig's pages (TokenServer): loopback unless asked, nothing without the
    token, a fresh token per server, a strict content security policy."""
    if page == "pattern":
        make = lambda: DisplayServer(generate_pattern(64, 64, 0.2))       # noqa: E731
        asset, state = "page.js", "state.json"
    else:
        make = lambda: WalkPage(MarkerSpec.parse("170-10"), steps=40)     # noqa: E731
        asset, state = "walk.js", "walk.json"
    with make() as server:
        assert server.httpd.server_address[0] == "127.0.0.1"
        assert server.url().startswith("http://127.0.0.1:")
        base = f"http://127.0.0.1:{server.port}"
        for path in ("/", f"/{asset}", f"/{state}", f"/t/wrong-token/{state}",
                     f"/t/{server.token}x/"):
            with pytest.raises(urllib.error.HTTPError) as e:
                _get(base + path)
            assert e.value.code == 404
        code, body, headers = _get(server.url())
        assert code == 200 and asset.encode() in body
        assert "default-src 'self'" in headers["Content-Security-Policy"]
        assert _get(server.url() + state)[0] == 200
        other = make()
        assert other.token != server.token and len(server.token) >= 20
        other.httpd.server_close()


def test_lan_binds_all_interfaces_with_a_token():
    srv = DisplayServer(generate_pattern(64, 64, 0.2), lan=True)
    try:
        assert srv.httpd.server_address[0] == "0.0.0.0"
        assert f"/t/{srv.token}/" in srv.url()
    finally:
        srv.httpd.server_close()


def test_state_and_images_follow_the_calibration(server):
    v = server.show_pattern(3)
    _, body, _ = _get(server.url() + "state.json")
    st = json.loads(body)
    assert st["mode"] == "pattern" and st["scale"] == 3 and st["version"] == v
    assert (st["width_px"], st["height_px"]) == (200, 120)
    _, png, _ = _get(server.url() + "pattern/3.png")
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (120, 200)
    assert np.array_equal(img[::3, ::3], server.pattern.image[:40, :67])
    assert np.array_equal(img[1::3, 2::3], server.pattern.image[:40, :66])
    v2 = server.show_sequence_frame(5)
    assert v2 > v
    _, png, _ = _get(server.url() + "sequence/5.png")
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(img, server.sequence.frames[5])
    for bad in ("sequence/9999.png", "pattern/0.png", "pattern/99.png", "other/1.png",
                "pattern/x.png", "../pattern.json"):
        with pytest.raises(urllib.error.HTTPError):
            _get(server.url() + bad)
    with pytest.raises(ValueError):
        server.show_pattern(0)
    with pytest.raises(ValueError):
        server.show_sequence_frame(len(server.sequence.frames))


def test_only_the_page_status_is_accepted(server):
    url = server.url() + "status"
    ok = json.dumps({"version": 3, "shown": "pattern", "scale": 2, "dpr": 1.5,
                     "fullscreen": True, "t_ms": 12.5, "screen_w": 200, "screen_h": 120})
    assert _post(url, ok.encode())[0] == 204
    assert server.status["scale"] == 2 and server.status["fullscreen"] is True
    n = len(server.status_log)
    for body, code in [
        (b"{not json", 400),
        (b"[1, 2]", 400),
        (json.dumps({"command": "rm -rf /"}).encode(), 400),
        (json.dumps({"scale": "2"}).encode(), 400),
        (json.dumps({"scale": True}).encode(), 400),
        (json.dumps({"error": "x" * 500}).encode(), 400),
        (b'{"shown": "' + b"a" * 3000 + b'"}', 413),
        (b"\xff\xfe", 400),
    ]:
        assert _post(url, body)[0] == code, body[:40]
    assert len(server.status_log) == n and server.status["scale"] == 2
    assert _post(server.url() + "state.json", b"{}")[0] == 404
    req = urllib.request.Request(server.url(), method="PUT", data=b"x")
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=5)
    assert e.value.code == 405


def test_wait_shown_times_out_without_a_page(server):
    v = server.show_pattern(1)
    assert not server.wait_shown(v + 10, timeout_s=0.1)


def test_scale_follows_the_distance():
    assert scale_for_view(0.5) == 1
    assert scale_for_view(0.12) == 4
    assert scale_for_view(0.001) == 8
    assert scale_for_view(3.0) == 1


def test_display_command(tmp_path, capsys):
    from rig.cli import main

    assert main(["pattern", "--out", str(tmp_path), "--width-px", "128", "--height-px", "96",
                 "--pixel-pitch-mm", "0.25", "-q"]) == 0
    capsys.readouterr()
    assert main(["display", "--pattern", str(tmp_path), "--port", "0", "--duration", "0.3",
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["url"].startswith("http://127.0.0.1:") and doc["lan"] is False
    assert main(["display", "--pattern", str(tmp_path), "--port", "0", "--duration", "0.2",
                 "--lan", "--json"]) == 0
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert doc["lan"] is True and "/t/" in doc["url"] and "127.0.0.1" not in doc["url"]
    assert out.err.count("\n") > 10 and "\u2588" in out.err  # the QR code
    assert main(["display", "--pattern", str(tmp_path / "none")]) == 2
    assert "no such pattern file" in capsys.readouterr().err
    assert main(["display", "--pattern", str(tmp_path), "--port", "70000"]) == 2
