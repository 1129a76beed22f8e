"""``replay://REC#cam0``: a camera that plays back one camera of a recording folder.

URL parameters (before the fragment or after it: ``replay://REC#cam0?realtime=1`` works):
``realtime=1`` paces frames at their recorded timestamps (default: as fast as
they are consumed); ``loop=1`` starts again at the end instead of raising
:class:`~drivers.camera.EndOfStream` (indices and timestamps keep increasing across loops, so
the stream looks like one long recording). The fragment names the camera; it may be left out
when the recording holds exactly one.

Frames keep their recorded index and timestamp, and the stored bytes are handed over as
``Frame.encoded`` (so re-recording a replay copies them bit for bit). A frame whose file is
missing or does not decode is skipped with a warning naming the file; it then shows as a
dropped frame (an index gap). A broken manifest or CSV fails on open with a one-line
:class:`~drivers.errors.FormatError`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from urllib.parse import parse_qsl

import numpy as np

from drivers.camera import Camera, EndOfStream, decode_image
from drivers.errors import RigError, UsageError
from drivers.recording import Recording
from drivers.registry import DeviceUrl

__all__ = ["ReplayCamera", "open_url"]

log = logging.getLogger(__name__)


def _flag(s: str) -> bool:
    if s.lower() in ("1", "true", "yes", "on"):
        return True
    if s.lower() in ("0", "false", "no", "off", ""):
        return False
    raise ValueError(s)


_flag.__name__ = "flag (0/1)"


def open_url(url: DeviceUrl) -> ReplayCamera:
    """Open ``replay://PATH#camera[?realtime=1&loop=1]`` (the query may also come first)."""
    if "?" in url.fragment:   # "#cam0?realtime=1": parameters written after the fragment
        frag, _, q = url.fragment.partition("?")
        url = dataclasses.replace(url, fragment=frag,
                                  query={**url.query, **dict(parse_qsl(q, keep_blank_values=True))})
    url.check_keys({"realtime", "loop"})
    if not url.path:
        raise UsageError("expected replay://PATH_TO_RECORDING#camera", where=url.raw)
    rec = Recording(url.path)
    name = url.fragment
    if not name:
        if len(rec.cameras) != 1:
            raise UsageError(f"name the camera after '#' (cameras: {', '.join(rec.cameras)})",
                             where=url.raw)
        name = next(iter(rec.cameras))
    return ReplayCamera(rec, name, url=url.raw, realtime=url.get("realtime", False, _flag),
                        loop=url.get("loop", False, _flag))


class ReplayCamera(Camera):
    """Plays the frames of camera ``name`` of ``recording`` in file order."""

    def __init__(self, recording: Recording, name: str, *, url: str | None = None,
                 realtime: bool = False, loop: bool = False) -> None:
        super().__init__(name, url or f"replay://{recording.path}#{name}")
        self.recording = recording
        self.info = recording.camera(name)
        self.records = recording.frames(name)
        self.realtime = realtime
        self.loop = loop
        self._pos = 0
        self._t0: tuple[int, int] | None = None   # (first recorded stamp, host monotonic)
        self.frames_skipped = 0
        self._loops = 0
        self._good_this_pass = False
        self._index_offset = 0
        self._stamp_offset = 0

    def _grab(self, timeout_s: float) -> tuple[np.ndarray | None, int | None, bytes | None]:
        while True:
            if self._pos >= len(self.records):
                if not self.loop or not self._good_this_pass:   # (a pass of only bad frames)
                    raise EndOfStream(f"{self.url}: end of the recording "
                                      f"({len(self.records)} frames)")
                # continue the stream: indices and stamps keep increasing over the loops
                self._pos, self._loops, self._good_this_pass = 0, self._loops + 1, False
                first, last = self.records[0], self.records[-1]
                period = (last.timestamp_ns - first.timestamp_ns) // max(1, len(self.records) - 1)
                self._index_offset += last.index - first.index + 1
                self._stamp_offset += last.timestamp_ns - first.timestamp_ns + max(period, 1)
            rec = self.records[self._pos]
            self._pos += 1
            try:
                data = self.recording.read_bytes(rec)
                image = decode_image(data)
            except RigError:
                self.frames_skipped += 1
                why = "missing" if not rec.path.exists() else "corrupt (cannot decode)"
                log.warning("%s: skipping frame %d: %s is %s", self.name, rec.index, rec.path,
                            why)
                continue
            if image.shape[:2] != (self.info.height, self.info.width):
                self.frames_skipped += 1
                log.warning("%s: skipping frame %d: %s is %dx%d, recording.json says %dx%d",
                            self.name, rec.index, rec.path, image.shape[1], image.shape[0],
                            self.info.width, self.info.height)
                continue
            self._good_this_pass = True
            stamp_ns = rec.timestamp_ns + self._stamp_offset
            if self.realtime:
                self._pace(stamp_ns)
            self._next_index = rec.index + self._index_offset
            return image, stamp_ns, data

    def _pace(self, stamp_ns: int) -> None:
        now = time.monotonic_ns()
        if self._t0 is None:
            self._t0 = (stamp_ns, now)
            return
        due = self._t0[1] + (stamp_ns - self._t0[0])
        if due > now:
            time.sleep((due - now) / 1e9)

    def _size(self) -> tuple[int, int]:
        return self.info.width, self.info.height

    def _settings(self) -> dict:
        return {"width": self.info.width, "height": self.info.height,
                "frames": len(self.records), "realtime": self.realtime, "loop": self.loop}

    def __len__(self) -> int:
        return len(self.records)
