"""Device URLs and the backend registry."""

from __future__ import annotations

import pytest

from drivers.errors import UsageError
from drivers.registry import open_device, parse_url, register, schemes


def test_parse_forms():
    u = parse_url("v4l2:///dev/v4l/by-id/usb-cam?fourcc=MJPG&width=1280&height=720&fps=30")
    assert (u.scheme, u.path) == ("v4l2", "/dev/v4l/by-id/usb-cam")
    assert u.get("width", cast=int) == 1280 and u.get("fps", cast=float) == 30.0
    assert parse_url("replay://rec/a#cam0").path == "rec/a"
    assert parse_url("replay:///abs/rec#cam0").fragment == "cam0"
    assert parse_url("dxlsim://?ids=1,2,3,4").query == {"ids": "1,2,3,4"}
    assert parse_url("dxl:///dev/ttyUSB0?baud=1000000").get("baud", cast=int) == 1000000


def test_bad_urls():
    with pytest.raises(UsageError, match="scheme://"):
        parse_url("/dev/video0")
    u = parse_url("v4l2:///dev/video0?width=wide")
    with pytest.raises(UsageError, match="width='wide'"):
        u.get("width", cast=int)
    with pytest.raises(UsageError, match=r"unknown parameter.*fsp"):
        parse_url("v4l2:///dev/video0?fsp=30").check_keys({"fps", "width"})


def test_unknown_scheme_lists_known():
    with pytest.raises(UsageError) as e:
        open_device("cameras", "gopro://x")
    assert "unknown scheme 'gopro'" in str(e.value) and "v4l2://" in str(e.value)


def test_entry_points_declared():
    assert {"v4l2", "replay", "sim"} <= set(schemes("cameras"))
    assert {"dxl", "dxlsim"} <= set(schemes("buses"))


def test_runtime_registration():
    seen = []
    register("cameras", "testcam", lambda url: seen.append(url) or "device")
    assert open_device("cameras", "testcam://x?a=1#c") == "device"
    assert seen[0].query == {"a": "1"} and seen[0].fragment == "c"
    with pytest.raises(ValueError):
        open_device("printers", "x://y")
