"""Group frames of several cameras by timestamp (unsynchronised USB cameras).

Offline (:func:`group_frames`): all frames sorted by time are swept once; a group opens at
its earliest frame and takes, per camera, the first frame within ``tolerance_ns`` of that
opening stamp. Groups with fewer than ``min_cameras`` cameras are left out. Each frame is in
at most one group; a camera's frames stay in order.

Live (:func:`grab_synced`): grab one frame from each camera; while the spread of their stamps
exceeds the tolerance, re-grab the camera whose frame is oldest (a live camera's newest
frame), until the set fits or the timeout passes.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Protocol

from drivers.camera import Frame
from drivers.errors import DeviceTimeout

__all__ = ["grab_synced", "group_frames"]


class _Grabber(Protocol):
    name: str

    def grab(self, timeout_s: float = ...) -> Frame: ...


def group_frames(streams: Mapping[str, Iterable[Frame]], tolerance_ns: int, *,
                 min_cameras: int | None = None) -> list[dict[str, Frame]]:
    """Frames of several cameras grouped by timestamp.

    Parameters
    ----------
    streams : camera name -> its frames (any order).
    tolerance_ns : the largest spread of stamps inside one group.
    min_cameras : keep groups with at least this many cameras (default: all of them).

    Returns
    -------
    list of {camera: Frame}, in time order.
    """
    if tolerance_ns < 0:
        raise ValueError("tolerance_ns must be >= 0")
    need = len(streams) if min_cameras is None else min_cameras
    events = sorted(((f.stamp_ns, name, f) for name, fs in streams.items() for f in fs),
                    key=lambda e: (e[0], e[1]))
    groups: list[dict[str, Frame]] = []
    used = [False] * len(events)
    for i, (t0, name, frame) in enumerate(events):
        if used[i]:
            continue
        group = {name: frame}
        used[i] = True
        j = i + 1
        while j < len(events) and events[j][0] - t0 <= tolerance_ns:
            if not used[j] and events[j][1] not in group:
                group[events[j][1]] = events[j][2]
                used[j] = True
            j += 1
        if len(group) >= need:
            groups.append(group)
    return groups


def grab_synced(cameras: Sequence[_Grabber], tolerance_ns: int, *,
                timeout_s: float = 2.0) -> dict[str, Frame]:
    """One frame per camera, all within ``tolerance_ns`` of each other.

    Raises
    ------
    DeviceTimeout : no such set within ``timeout_s`` (names the spread last seen).
    """
    deadline = time.monotonic() + timeout_s
    frames = {c.name: c.grab(timeout_s=timeout_s) for c in cameras}
    by_name = {c.name: c for c in cameras}
    while True:
        stamps = {n: f.stamp_ns for n, f in frames.items()}
        oldest = min(stamps, key=stamps.get)
        spread = max(stamps.values()) - stamps[oldest]
        if spread <= tolerance_ns:
            return frames
        left = deadline - time.monotonic()
        if left <= 0:
            raise DeviceTimeout(f"no frame set within {tolerance_ns / 1e6:g} ms of each other "
                                f"in {timeout_s:g} s (last spread {spread / 1e6:.1f} ms, "
                                f"oldest {oldest})", device=", ".join(frames))
        frames[oldest] = by_name[oldest].grab(timeout_s=left)
