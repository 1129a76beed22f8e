"""The camera interface every backend implements (V4L2, replay, simulated world).

A backend subclasses :class:`Camera` and implements one small hook::

    def _grab(self, timeout_s: float) -> tuple[np.ndarray | None, int | None, bytes | None]

It returns ``(image, stamp_ns, encoded)``:

- ``image``: the decoded frame, ``(H, W)`` uint8 grey or ``(H, W, 3)`` uint8 BGR, or ``None``
  when only ``encoded`` bytes are available: the frame then decodes them on first access of
  ``Frame.image`` (bytes whose JPEG/PNG header does not parse are decoded at once and raise
  :class:`~drivers.errors.DeviceCommError` when they are not an image);
- ``stamp_ns``: the capture time the device/driver reports (ns), or ``None`` (the base class
  then uses host monotonic time at the moment the frame arrived);
- ``encoded``: the compressed bytes as the device sent them (MJPG) or as they were stored
  (replay), or ``None``.

The hook raises :class:`EndOfStream` when a finite source has no more frames, and
:class:`~drivers.errors.DeviceTimeout` / :class:`~drivers.errors.DeviceNotFound` /
:class:`~drivers.errors.DeviceCommError` on device failures. It may also return a frame index
by setting ``self._next_index`` before returning (replay: the recorded index; V4L2: the grab
thread's counter, so frames the grab thread overwrote show up as gaps).

The public :meth:`Camera.grab` does the generic work: checks the frame, fills in the
timestamp, numbers frames, counts dropped frames (gaps in the index) and logs them.
Optional hooks: ``_settings()``, ``_close()``, and ``_size()`` (width, height before the
first frame).
"""

from __future__ import annotations

import abc
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.errors import DeviceCommError, DeviceError

__all__ = ["Camera", "EndOfStream", "Frame", "decode_image", "encoding_of", "image_size_of"]

log = logging.getLogger(__name__)


@dataclass(eq=False)
class Frame:
    """One image from one camera.

    Attributes
    ----------
    image : (H, W) uint8 grey or (H, W, 3) uint8 BGR. When a frame is built with
        ``image=None`` and ``encoded`` bytes, the bytes are decoded on first access (a
        recorder storing MJPG as it comes never pays for decoding).
    stamp_ns : capture time in ns (driver timestamp, or host monotonic time).
    index : the camera's frame counter; gaps are dropped frames.
    camera : the camera's name.
    encoded : the compressed bytes as they came (MJPG, stored file), if any.
    encoding : ``"jpeg"`` or ``"png"`` when ``encoded`` is set.
    """

    image: np.ndarray
    stamp_ns: int
    index: int
    camera: str
    encoded: bytes | None = None
    encoding: str | None = None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), from the image or, before decoding, the encoded header."""
        img = self.__dict__.get("_image")
        if img is None and self.encoded is not None:
            wh = image_size_of(self.encoded)
            if wh is not None:
                return wh
        h, w = self.image.shape[:2]
        return int(w), int(h)


def _get_image(self: Frame) -> np.ndarray:
    img = self.__dict__.get("_image")
    if img is None:
        if self.encoded is None:
            raise ValueError("frame has neither image nor encoded bytes")
        img = decode_image(self.encoded, where=self.camera)
        self.__dict__["_image"] = img
    return img


def _set_image(self: Frame, value: np.ndarray | None) -> None:
    self.__dict__["_image"] = value


# installed after @dataclass so that __init__'s ``self.image = image`` goes through the setter
Frame.image = property(_get_image, _set_image, doc="the decoded image (lazy for encoded frames)")


class EndOfStream(Exception):
    """A finite source (a replay) has no more frames (not an error: iteration stops)."""


def encoding_of(data: bytes) -> str | None:
    """``"jpeg"`` or ``"png"`` from the magic bytes of ``data``; ``None`` if neither."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    return None


def image_size_of(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG IHDR or JPEG SOF header without decoding; None if unknown."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] != b"\xff\xd8":
        return None
    i, n = 2, len(data)
    while i + 9 < n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        seg = int.from_bytes(data[i + 2:i + 4], "big")
        # SOF0..SOF15 except DHT (C4), JPG (C8), DAC (CC)
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h = int.from_bytes(data[i + 5:i + 7], "big")
            w = int.from_bytes(data[i + 7:i + 9], "big")
            return (w, h) if w and h else None
        i += 2 + seg
    return None


def decode_image(data: bytes, *, where: str = "") -> np.ndarray:
    """Decode JPEG/PNG bytes to uint8 grey or BGR (grey stays grey; 16 bits become 8).

    Raises
    ------
    DeviceCommError : the bytes are not a readable image.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    image = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if image is None:
        raise DeviceCommError("corrupt image data (cannot decode)", device=where or None)
    return _as_uint8_grey_or_bgr(image, where)


def _as_uint8_grey_or_bgr(image: np.ndarray, where: str) -> np.ndarray:
    if image.dtype == np.uint16:   # 16-bit PNG: keep the top 8 bits, as cv2.imread does
        image = (image >> 8).astype(np.uint8)
    if image.dtype != np.uint8:
        raise DeviceCommError(f"image is {image.dtype}, expected uint8", device=where or None)
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise DeviceCommError(f"image of shape {image.shape} is neither grey nor BGR",
                              device=where or None)
    return image


class Camera(abc.ABC):
    """A source of :class:`Frame` s. Subclasses implement :meth:`_grab`.

    Parameters
    ----------
    name : camera name (the key in recordings and configs, e.g. ``"cam0"``).
    url : the URL the camera was opened from (used in error messages).
    """

    def __init__(self, name: str, url: str) -> None:
        self.name = name
        self.url = url
        self.frames_grabbed = 0
        self.frames_dropped = 0
        self._last_index: int | None = None
        self._next_index: int | None = None
        self._last_shape: tuple[int, ...] | None = None
        self._last_drop_log = -1e9
        self._closed = False

    # -- public API --------------------------------------------------------------------------
    def grab(self, timeout_s: float = 2.0) -> Frame:
        """The next frame, waiting at most ``timeout_s``.

        Raises
        ------
        EndOfStream : a finite source is exhausted.
        DeviceTimeout, DeviceNotFound, DeviceCommError : the device failed.
        """
        if self._closed:
            raise DeviceError("camera is closed", device=self.url)
        self._next_index = None
        image, stamp_ns, encoded = self._grab(timeout_s)
        arrived_ns = time.monotonic_ns()
        if image is None:
            if encoded is None:
                raise DeviceCommError("backend returned neither image nor bytes", device=self.url)
            if image_size_of(encoded) is None:
                image = decode_image(encoded, where=self.url)  # raises on garbage
            # else: decoded lazily on first access of Frame.image
        else:
            image = _as_uint8_grey_or_bgr(np.asarray(image), self.url)
        index = self._next_index
        if index is None:
            index = 0 if self._last_index is None else self._last_index + 1
        if self._last_index is not None and index > self._last_index + 1:
            gap = index - self._last_index - 1
            self.frames_dropped += gap
            now = time.monotonic()
            if now - self._last_drop_log >= 5.0:  # rate-limited: a slow consumer drops a lot
                self._last_drop_log = now
                log.warning("%s: %d frame(s) dropped before frame %d (%d dropped so far)",
                            self.name, gap, index, self.frames_dropped)
        self._last_index = index
        self.frames_grabbed += 1
        frame = Frame(
            image=image,
            stamp_ns=int(stamp_ns) if stamp_ns is not None else arrived_ns,
            index=int(index),
            camera=self.name,
            encoded=encoded,
            encoding=encoding_of(encoded) if encoded is not None else None,
        )
        w, h = frame.size
        self._last_shape = (h, w)
        return frame

    @property
    def width(self) -> int:
        """Image width in pixels (from the device settings, else the last frame)."""
        return self._dims()[0]

    @property
    def height(self) -> int:
        """Image height in pixels."""
        return self._dims()[1]

    def settings(self) -> dict:
        """What the device actually runs at (read back), e.g. width, height, fps, exposure."""
        out = {"name": self.name, "url": self.url}
        out.update(self._settings())
        return out

    def ground_truth(self) -> dict | None:
        """Simulated cameras return their true pose/intrinsics; real cameras ``None``."""
        return None

    def close(self) -> None:
        """Release the device (idempotent)."""
        if not self._closed:
            self._closed = True
            self._close()

    def __enter__(self) -> Camera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        """Frames until :class:`EndOfStream` (forever for a live camera)."""
        while True:
            try:
                yield self.grab()
            except EndOfStream:
                return

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self.url!r})"

    # -- backend hooks -----------------------------------------------------------------------
    @abc.abstractmethod
    def _grab(self, timeout_s: float) -> tuple[np.ndarray | None, int | None, bytes | None]:
        """Return ``(image, driver stamp_ns or None, encoded bytes or None)``; see module doc."""

    def _settings(self) -> dict:
        return {}

    def _size(self) -> tuple[int, int] | None:
        """(width, height) known before the first frame, if the backend knows it."""
        return None

    def _close(self) -> None:
        return None

    def _dims(self) -> tuple[int, int]:
        size = self._size()
        if size is not None:
            return int(size[0]), int(size[1])
        if self._last_shape is not None:
            return int(self._last_shape[1]), int(self._last_shape[0])
        raise DeviceError("image size unknown before the first frame", device=self.url)
