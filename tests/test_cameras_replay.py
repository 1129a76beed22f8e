"""replay:// cameras: identical frames and timestamps, pacing, faults named by file."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest
from cameras_helpers import make_recording, synthetic_frames

from drivers.camera import Camera, EndOfStream, Frame
from drivers.errors import FormatError, UsageError
from drivers.frame_sync import grab_synced, group_frames
from drivers.recording import RecordingWriter
from drivers.registry import open_device


def test_recording_then_replay_gives_identical_frames_and_timestamps(tmp_path):
    rec = tmp_path / "rec"
    written = make_recording(rec, n=6)
    for name, frames in written.items():
        with open_device("cameras", f"replay://{rec}#{name}") as cam:
            assert isinstance(cam, Camera)
            assert (cam.width, cam.height) == frames[0].size
            got = list(cam)
            with pytest.raises(EndOfStream):
                cam.grab()
        assert len(got) == len(frames)
        for a, b in zip(frames, got):
            np.testing.assert_array_equal(a.image, b.image)
            assert (a.stamp_ns, a.index, b.camera) == (b.stamp_ns, b.index, name)
            assert b.encoding == "png"
        assert cam.frames_dropped == 0


def test_jpeg_bytes_survive_record_replay_record(tmp_path):
    make_recording(tmp_path / "a", cameras=("cam0",), image_format="jpeg")
    with open_device("cameras", f"replay://{tmp_path / 'a'}") as cam, \
            RecordingWriter(tmp_path / "b") as w:
        for f in cam:
            w.write(f)
    for i in range(5):
        name = f"cam0/{i:06d}.jpg"
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_realtime_paces_at_recorded_timestamps(tmp_path):
    rec = tmp_path / "rec"
    with RecordingWriter(rec) as w:
        for f in synthetic_frames(4, period_ns=50_000_000):
            w.write(f)
    with open_device("cameras", f"replay://{rec}#cam0?realtime=1") as cam:
        t0 = time.monotonic()
        n = len(list(cam))
        elapsed = time.monotonic() - t0
    assert n == 4
    assert 0.14 <= elapsed < 0.6        # 3 periods of 50 ms, plus scheduling slack


def test_loop_restarts(tmp_path):
    make_recording(tmp_path / "rec", cameras=("cam0",), n=3)
    with open_device("cameras", f"replay://{tmp_path / 'rec'}#cam0?loop=1") as cam:
        frames = [cam.grab() for _ in range(7)]
    assert [f.index for f in frames] == list(range(7))   # one continuous stream over the loops
    assert set(np.diff([f.stamp_ns for f in frames])) == {33_333_333}
    assert cam.frames_dropped == 0
    np.testing.assert_array_equal(frames[3].image, frames[0].image)


def test_loop_over_a_recording_of_only_bad_frames_ends(tmp_path):
    make_recording(tmp_path / "rec", cameras=("cam0",), n=2)
    for p in (tmp_path / "rec" / "cam0").glob("*.png"):
        p.write_bytes(b"bad")
    with open_device("cameras", f"replay://{tmp_path / 'rec'}#cam0?loop=1") as cam:
        assert list(cam) == []


def test_corrupt_and_missing_frames_are_skipped_with_a_warning_naming_the_file(
        tmp_path, caplog):
    rec = tmp_path / "rec"
    make_recording(rec, cameras=("cam0",), n=5)
    (rec / "cam0" / "000001.png").write_bytes(b"\x89PNG garbage" + bytes(range(200)))
    (rec / "cam0" / "000003.png").unlink()
    with caplog.at_level(logging.WARNING), open_device("cameras", f"replay://{rec}#cam0") as cam:
        got = [f.index for f in cam]
    assert got == [0, 2, 4]
    assert cam.frames_dropped == 2 and cam.frames_skipped == 2
    assert "000001.png is corrupt" in caplog.text
    assert "000003.png is missing" in caplog.text


def test_unknown_camera_name_lists_the_known_ones(tmp_path):
    make_recording(tmp_path / "rec")
    with pytest.raises(UsageError, match=r"no camera 'cam7'.*cameras: cam0, cam1"):
        open_device("cameras", f"replay://{tmp_path / 'rec'}#cam7")
    with pytest.raises(UsageError, match="name the camera"):
        open_device("cameras", f"replay://{tmp_path / 'rec'}")
    with pytest.raises(UsageError, match="unknown parameter"):
        open_device("cameras", f"replay://{tmp_path / 'rec'}#cam0?speed=2")


def test_broken_manifest_is_a_format_error_naming_the_file(tmp_path):
    rec = tmp_path / "rec"
    make_recording(rec)
    text = (rec / "recording.json").read_text()
    (rec / "recording.json").write_text(text[: len(text) // 2])
    with pytest.raises(FormatError, match=r"recording.json:\d+: invalid JSON"):
        open_device("cameras", f"replay://{rec}#cam0")
    with pytest.raises(FormatError, match="no such recording folder"):
        open_device("cameras", f"replay://{tmp_path / 'nope'}#cam0")


def _f(cam: str, t_ms: float) -> Frame:
    return Frame(np.zeros((2, 2), np.uint8), round(t_ms * 1e6), 0, cam)


def test_group_frames_by_timestamp_within_tolerance():
    streams = {
        "a": [_f("a", t) for t in (0, 33, 66, 100)],
        "b": [_f("b", t) for t in (2, 36, 90, 101)],
        "c": [_f("c", t) for t in (4, 31, 67)],
    }
    groups = group_frames(streams, tolerance_ns=5_000_000)
    assert [sorted(g) for g in groups] == [["a", "b", "c"]] * 2
    assert [g["a"].stamp_ns for g in groups] == [0, 31_000_000 + 2_000_000]
    pairs = group_frames(streams, tolerance_ns=5_000_000, min_cameras=2)
    assert [round(min(f.stamp_ns for f in g.values()) / 1e6) for g in pairs] == [0, 31, 66, 100]
    for g in pairs:
        stamps = [f.stamp_ns for f in g.values()]
        assert max(stamps) - min(stamps) <= 5_000_000


class _Scripted(Camera):
    def __init__(self, name: str, stamps_ms: list[float]) -> None:
        super().__init__(name, f"test://{name}")
        self.stamps = list(stamps_ms)

    def _grab(self, timeout_s):
        if not self.stamps:
            raise EndOfStream("done")
        return np.zeros((2, 2), np.uint8), round(self.stamps.pop(0) * 1e6), None


def test_grab_synced_regrabs_the_oldest_camera():
    a = _Scripted("a", [0, 33, 66])
    b = _Scripted("b", [40, 73])
    got = grab_synced([a, b], tolerance_ns=10_000_000)
    assert (got["a"].stamp_ns, got["b"].stamp_ns) == (33_000_000, 40_000_000)
