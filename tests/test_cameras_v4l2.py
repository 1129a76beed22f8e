"""The V4L2 driver against a fake capture object at the cv2 boundary (no camera here)."""

from __future__ import annotations

import logging
import os
import time

import cv2
import numpy as np
import pytest
from cameras_helpers import FakeDevice

from drivers.camera import decode_image
from drivers.errors import DeviceNotFound, DeviceTimeout, UsageError
from drivers.registry import open_device, parse_url
from drivers.v4l2 import V4L2Camera, V4L2Settings, fourcc_str, open_url

SETTINGS = V4L2Settings(fourcc="MJPG", width=64, height=48, fps=100, exposure_us=5000,
                        gain=12, focus=30, wb_k=5000)


def _cam(dev: FakeDevice, settings: V4L2Settings = SETTINGS, **kw) -> V4L2Camera:
    return V4L2Camera("cam0", "v4l2:///dev/fake", "/dev/fake", settings,
                      capture_factory=dev.factory, reconnect_interval_s=0.02, **kw)


def test_settings_order_fourcc_size_fps_then_manual_controls():
    dev = FakeDevice()
    with _cam(dev) as cam:
        props = [p for p, _ in dev.set_log]
        order = [cv2.CAP_PROP_FOURCC, cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT,
                 cv2.CAP_PROP_FPS, cv2.CAP_PROP_AUTO_EXPOSURE, cv2.CAP_PROP_EXPOSURE,
                 cv2.CAP_PROP_GAIN, cv2.CAP_PROP_AUTOFOCUS, cv2.CAP_PROP_FOCUS,
                 cv2.CAP_PROP_AUTO_WB, cv2.CAP_PROP_WB_TEMPERATURE, cv2.CAP_PROP_CONVERT_RGB]
        assert props == order
        values = dict(dev.set_log)
        assert fourcc_str(values[cv2.CAP_PROP_FOURCC]) == "MJPG"
        assert values[cv2.CAP_PROP_AUTO_EXPOSURE] == 1      # V4L2: 1 = manual
        assert values[cv2.CAP_PROP_EXPOSURE] == 50          # 5000 µs in 100 µs units
        assert values[cv2.CAP_PROP_AUTOFOCUS] == 0 and values[cv2.CAP_PROP_AUTO_WB] == 0
        assert values[cv2.CAP_PROP_CONVERT_RGB] == 0        # MJPG: raw JPEG bytes
        s = cam.settings()
        assert s["fourcc"] == "MJPG" and (s["width"], s["height"]) == (64, 48)
        assert s["exposure_us"] == 5000 and s["gain"] == 12 and s["wb_k"] == 5000
        assert s["mismatches"] == {}
        assert (cam.width, cam.height) == (64, 48)


def test_read_back_mismatch_warns_naming_the_setting(caplog):
    dev = FakeDevice(clamp={cv2.CAP_PROP_FPS: lambda v: min(v, 30.0),
                            cv2.CAP_PROP_FRAME_WIDTH: lambda v: 640.0,
                            cv2.CAP_PROP_EXPOSURE: lambda v: round(v / 3) * 3})
    with caplog.at_level(logging.WARNING, logger="drivers.v4l2"), _cam(dev) as cam:
        mism = cam.settings()["mismatches"]
    assert set(mism) == {"fps", "width", "exposure_us"}
    assert mism["fps"] == {"asked": 100, "got": 30.0}
    text = caplog.text
    assert "fps: asked 100, the device gave 30.0" in text
    assert "width: asked 64, the device gave 640" in text
    assert "exposure_us: asked 5000, the device gave 5100.0" in text


def test_mjpg_bytes_handed_over_as_they_came_with_driver_stamps():
    dev = FakeDevice(jpeg=True)
    with _cam(dev) as cam:
        frames = [cam.grab(timeout_s=2.0) for _ in range(3)]
    for f in frames:
        assert f.encoding == "jpeg" and f.encoded[:3] == b"\xff\xd8\xff"
        assert f.size == (64, 48)
        assert f.image.shape == (48, 64, 3)        # decoded lazily, on access
        np.testing.assert_array_equal(f.image, decode_image(f.encoded))
    stamps = [f.stamp_ns for f in frames]
    assert stamps == sorted(stamps) and len(set(stamps)) == 3
    assert abs(stamps[-1] - time.monotonic_ns()) < 2e9     # driver stamps on the host clock


def test_host_monotonic_stamps_when_driver_gives_none():
    dev = FakeDevice(driver_stamps=False)
    with _cam(dev, V4L2Settings(fourcc="YUYV", width=64, height=48)) as cam:
        before = time.monotonic_ns()
        f = cam.grab()
        after = time.monotonic_ns()
    assert f.encoded is None and f.image.shape == (48, 64, 3)
    assert before - 100_000_000 <= f.stamp_ns <= after


def test_slow_consumer_sees_dropped_frames_as_index_gaps():
    dev = FakeDevice(fps=200)
    with _cam(dev) as cam:
        first = cam.grab()
        time.sleep(0.1)                       # ~20 frames arrive; only the newest is kept
        second = cam.grab()
    assert second.index - first.index > 5
    assert cam.frames_dropped == second.index - first.index - 1


def test_driver_timestamp_gap_counts_as_drops():
    dev = FakeDevice(fps=50)
    with _cam(dev) as cam:
        a = cam.grab()
        dev.skip_next = 4                     # the driver lost 4 frames: the stamp jumps
        frames = [cam.grab() for _ in range(3)]
    gaps = np.diff([a.index] + [f.index for f in frames])
    assert gaps.sum() - len(gaps) >= 4        # the 4 lost frames show up as missing indices
    assert cam.frames_dropped >= 4


def test_reconnect_after_unplug_and_replug(caplog):
    dev = FakeDevice(fps=200)
    with caplog.at_level(logging.WARNING, logger="drivers.v4l2"), _cam(dev) as cam:
        cam.grab()
        dev.plugged = False
        time.sleep(0.15)
        assert not cam.connected
        with pytest.raises(DeviceTimeout, match="disconnected"):
            cam.grab(timeout_s=0.1)
        set_calls = len(dev.set_log)
        dev.plugged = True
        f = cam.grab(timeout_s=3.0)
        assert cam.connected and cam.reconnects == 1
        assert len(dev.set_log) > set_calls   # settings applied again after reconnect
        assert f.image.shape == (48, 64, 3)
    assert "unplugged" in caplog.text and "reconnected" in caplog.text


def test_backend_exception_is_a_failed_read_then_reconnect(caplog):
    dev = FakeDevice(fps=200)
    with caplog.at_level(logging.WARNING, logger="drivers.v4l2"), _cam(dev) as cam:
        cam.grab()
        dev.raise_on_grab = True
        time.sleep(0.1)
        dev.raise_on_grab = False
        f = cam.grab(timeout_s=3.0)
        assert cam.reconnects >= 1 and cam._thread.is_alive()   # the grab thread survived
    assert "unplugged" in caplog.text and f.image.shape == (48, 64, 3)


def test_raw_asked_on_a_yuyv_device_decodes_with_a_warning(caplog):
    dev = FakeDevice(jpeg=True)
    with caplog.at_level(logging.WARNING, logger="drivers.v4l2"), \
            _cam(dev, V4L2Settings(fourcc="YUYV", raw=True)) as cam:
        f = cam.grab()
    assert dict(dev.set_log)[cv2.CAP_PROP_CONVERT_RGB] == 1
    assert f.encoded is None and f.image.shape == (48, 64, 3)
    assert "only MJPG frames can be handed over as bytes" in caplog.text


def test_mjpg_asked_but_device_gives_yuyv(caplog):
    dev = FakeDevice(jpeg=True, clamp={cv2.CAP_PROP_FOURCC:
                                       lambda v: float(cv2.VideoWriter_fourcc(*"YUYV"))})
    with caplog.at_level(logging.WARNING, logger="drivers.v4l2"), _cam(dev) as cam:
        f = cam.grab()
        assert cam.settings()["raw_jpeg"] is False
    assert f.encoded is None and f.image.shape == (48, 64, 3)
    assert "fourcc: asked MJPG, the device gave YUYV" in caplog.text


def test_unopenable_device_is_device_not_found():
    dev = FakeDevice()
    dev.plugged = False
    with pytest.raises(DeviceNotFound, match="cannot open"):
        _cam(dev)


def test_url_parameters_and_typos():
    with pytest.raises(UsageError, match="unknown parameter"):
        open_url(parse_url("v4l2:///dev/video0?exposure=5"))
    with pytest.raises(UsageError, match="fourcc must have 4"):
        open_url(parse_url("v4l2:///dev/video0?fourcc=MJPEG"))
    with pytest.raises(UsageError, match="width"):
        open_url(parse_url("v4l2:///dev/video0?width=wide"))
    with pytest.raises(DeviceNotFound):
        open_device("cameras", "v4l2:///dev/does-not-exist-video99?width=640")


@pytest.mark.hardware_camera
def test_real_camera():
    url = os.environ.get("RIG_TEST_CAMERA")
    if not url:
        pytest.skip("set RIG_TEST_CAMERA to a v4l2:// URL to run against a real camera")
    with open_device("cameras", url) as cam:
        frames = [cam.grab(timeout_s=5.0) for _ in range(5)]
        s = cam.settings()
    assert all(f.image.shape[:2] == (s["height"], s["width"]) for f in frames)
    stamps = [f.stamp_ns for f in frames]
    assert stamps == sorted(stamps)
    assert [f.index for f in frames] == sorted({f.index for f in frames})
    if s["fourcc"] == "MJPG" and s["raw_jpeg"]:   # the JPEG bytes as the camera sent them
        assert all(f.encoding == "jpeg" and f.size == (s["width"], s["height"])
                   for f in frames)
