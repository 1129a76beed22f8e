"""The Camera base class and Frame: counters, drops, timestamps, lazy decoding."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from drivers.camera import Camera, EndOfStream, Frame, decode_image, image_size_of
from drivers.errors import DeviceCommError, DeviceError


class _Script(Camera):
    """Returns the scripted (image, stamp, encoded, index) tuples, then EndOfStream."""

    def __init__(self, items) -> None:
        super().__init__("s", "test://s")
        self.items = list(items)

    def _grab(self, timeout_s):
        if not self.items:
            raise EndOfStream("done")
        image, stamp, encoded, index = self.items.pop(0)
        if index is not None:
            self._next_index = index
        return image, stamp, encoded


def _png(img: np.ndarray) -> bytes:
    return cv2.imencode(".png", img)[1].tobytes()


def _jpg(img: np.ndarray) -> bytes:
    return cv2.imencode(".jpg", img)[1].tobytes()


def test_counters_drops_and_host_stamps():
    img = np.zeros((3, 4), np.uint8)
    cam = _Script([(img, 5, None, None), (img, None, None, None), (img, 9, None, 5),
                   (img, 10, None, 6)])
    before = time.monotonic_ns()
    frames = list(cam)
    assert [f.index for f in frames] == [0, 1, 5, 6]
    assert frames[0].stamp_ns == 5 and frames[1].stamp_ns >= before   # host time fallback
    assert cam.frames_dropped == 3 and cam.frames_grabbed == 4
    assert (cam.width, cam.height) == (4, 3)
    assert all(f.camera == "s" for f in frames)


def test_encoded_frames_decode_lazily_and_report_their_size():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    jpeg = _jpg(img)
    cam = _Script([(None, 1, _png(img), None), (None, 2, jpeg, None)])
    png, jpg = cam.grab(), cam.grab()
    assert png.encoding == "png" and jpg.encoding == "jpeg"
    assert "_image" not in png.__dict__ or png.__dict__["_image"] is None   # not decoded yet
    assert png.size == jpg.size == (40, 30)
    np.testing.assert_array_equal(png.image, img)
    np.testing.assert_array_equal(jpg.image, cv2.imdecode(np.frombuffer(jpeg, np.uint8),
                                                          cv2.IMREAD_UNCHANGED))


def test_garbage_bytes_are_a_device_comm_error():
    cam = _Script([(None, 1, b"\x00garbage", None), (None, None, None, None)])
    with pytest.raises(DeviceCommError, match="corrupt image data"):
        cam.grab()
    with pytest.raises(DeviceCommError, match="neither image nor bytes"):
        cam.grab()


def test_bad_image_shapes_are_refused_and_closed_camera():
    cam = _Script([(np.zeros((3, 4, 2), np.uint8), 1, None, None),
                   (np.zeros((3, 4, 4), np.uint8), 2, None, None)])
    with pytest.raises(DeviceCommError, match="neither grey nor BGR"):
        cam.grab()
    assert cam.grab().image.shape == (3, 4, 3)       # BGRA -> BGR
    cam.close()
    with pytest.raises(DeviceError, match="closed"):
        cam.grab()


@pytest.mark.parametrize("shape", [(17, 23), (17, 23, 3)])
def test_image_size_of_matches_opencv(shape):
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    for data in (_png(img), _jpg(img), cv2.imencode(".jpg", img,
                                                    [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1]
                 .tobytes()):
        assert image_size_of(data) == (23, 17)
    assert image_size_of(b"\xff\xd8\xff\xe0" + bytes(20)) is None
    assert image_size_of(b"hello") is None


def test_sixteen_bit_png_becomes_eight_bit():
    img16 = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000)
    out = decode_image(_png(img16))
    np.testing.assert_array_equal(out, (img16 >> 8).astype(np.uint8))


def test_frame_without_image_or_bytes():
    f = Frame(None, 0, 0, "c")
    with pytest.raises(ValueError, match="neither image nor encoded"):
        f.image  # noqa: B018
