"""The recording folder (design section 4): reader errors, writer streaming and crash safety."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from cameras_helpers import ROOT, make_recording, synthetic_frames

from drivers.camera import Frame
from drivers.errors import FormatError, RigError, UsageError
from drivers.recording import Recording, RecordingWriter


def test_layout_is_exactly_the_contract(tmp_path):
    rec = tmp_path / "rec"
    make_recording(rec, n=3, heads=True)
    doc = json.loads((rec / "recording.json").read_text())
    assert doc == {"format": "rig-recording", "version": 1,
                   "cameras": {"cam0": {"width": 64, "height": 48},
                               "cam1": {"width": 56, "height": 40}},
                   "meta": {"source": "test"}}
    lines = (rec / "cam0" / "frames.csv").read_text().splitlines()
    assert lines[0] == "index,timestamp_ns,file"
    assert lines[1:] == ["0,1000000000,000000.png", "1,1033333333,000001.png",
                         "2,1066666666,000002.png"]
    heads = (rec / "heads.csv").read_text().splitlines()
    assert heads[0] == "timestamp_ns,head,pan_deg,tilt_deg"
    assert heads[2] == "1010000000,head0,1.5,-0.25"
    r = Recording(rec)
    assert [h.pan_deg for h in r.heads()] == [0.0, 1.5, 3.0]
    grey = r.read_image(r.frames("cam1")[0])
    assert grey.shape == (40, 56) and grey.dtype == np.uint8
    s = r.summary()
    assert s["cameras"]["cam0"]["frames"] == 3 and s["head_samples"] == 3
    assert abs(s["cameras"]["cam0"]["fps"] - 30.0) < 1e-6


@pytest.mark.parametrize("doc, needle", [
    ({"format": "other", "version": 1, "cameras": {}}, "format: expected 'rig-recording'"),
    ({"format": "rig-recording", "version": 2, "cameras": {}}, "version: unsupported version 2"),
    ({"format": "rig-recording", "version": 1}, "cameras: missing required field"),
    ({"format": "rig-recording", "version": 1, "cameras": {"cam0": {"width": 64}}},
     "cameras.cam0.height: missing required field"),
    ({"format": "rig-recording", "version": 1, "cameras": {"cam0": {"width": "64",
                                                                  "height": 48}}},
     "cameras.cam0.width: expected an integer"),
    ({"format": "rig-recording", "version": 1, "cameras": {"../x": {"width": 1, "height": 1}}},
     "cameras.../x: camera names"),
    ([1, 2], "recording.json: expected"),
])
def test_broken_manifest_names_file_and_field(tmp_path, doc, needle):
    (tmp_path / "recording.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError) as e:
        Recording(tmp_path)
    assert needle in str(e.value)
    assert "recording.json" in str(e.value) and "\n" not in str(e.value)


def test_truncated_manifest_names_the_line(tmp_path):
    make_recording(tmp_path / "rec")
    p = tmp_path / "rec" / "recording.json"
    p.write_text(p.read_text()[:40])
    with pytest.raises(FormatError, match=r"recording.json:\d+: invalid JSON"):
        Recording(tmp_path / "rec")


@pytest.mark.parametrize("csv, needle", [
    ("", "empty file"),
    ("idx,t,f\n", "frames.csv:1: header: expected the header"),
    ("index,timestamp_ns,file\n0,12x,a.png\n", "frames.csv:2: timestamp_ns: expected an integer"),
    ("index,timestamp_ns,file\n0,12\n", "frames.csv:2: expected 3 columns"),
    ("index,timestamp_ns,file\n0,12,../../etc/passwd\n", "frames.csv:2: file: expected a file"),
])
def test_broken_frames_csv_names_file_line_and_field(tmp_path, csv, needle):
    make_recording(tmp_path / "rec", cameras=("cam0",))
    (tmp_path / "rec" / "cam0" / "frames.csv").write_text(csv)
    with pytest.raises(FormatError) as e:
        Recording(tmp_path / "rec").frames("cam0")
    assert needle in str(e.value)


def test_missing_frames_csv(tmp_path):
    make_recording(tmp_path / "rec", cameras=("cam0",))
    (tmp_path / "rec" / "cam0" / "frames.csv").unlink()
    with pytest.raises(FormatError, match=r"frames\.csv: missing file"):
        Recording(tmp_path / "rec").frames("cam0")


def test_cut_off_last_csv_line_is_ignored_with_a_warning(tmp_path, caplog):
    make_recording(tmp_path / "rec", cameras=("cam0",), n=4)
    p = tmp_path / "rec" / "cam0" / "frames.csv"
    p.write_text(p.read_text() + "4,11333")       # a crash in the middle of a row
    with caplog.at_level(logging.WARNING):
        rows = Recording(tmp_path / "rec").frames("cam0")
    assert [r.index for r in rows] == [0, 1, 2, 3]
    assert "incomplete last line" in caplog.text


def test_read_image_of_garbage_names_the_file(tmp_path):
    make_recording(tmp_path / "rec", cameras=("cam0",))
    r = Recording(tmp_path / "rec")
    rec = r.frames("cam0")[2]
    rec.path.write_bytes(os.urandom(500))
    with pytest.raises(FormatError, match=r"000002.png: frame 2 is not a readable image"):
        r.read_image(rec)
    rec.path.unlink()
    with pytest.raises(FormatError, match=r"000002.png: cannot read frame 2"):
        r.read_image(rec)


def test_writer_refuses_non_empty_folder_and_size_change(tmp_path):
    make_recording(tmp_path / "rec")
    with pytest.raises(UsageError, match="not empty"):
        RecordingWriter(tmp_path / "rec")
    w = RecordingWriter(tmp_path / "new")
    w.write(Frame(np.zeros((4, 4), np.uint8), 0, 0, "cam0"))
    with pytest.raises(RigError, match="the camera recorded 4x4"):
        w.write(Frame(np.zeros((5, 4), np.uint8), 1, 1, "cam0"))
    with pytest.raises(UsageError, match="camera name"):
        w.write(Frame(np.zeros((4, 4), np.uint8), 1, 1, "../evil"))
    w.close()
    assert [r.index for r in Recording(tmp_path / "new").frames("cam0")] == [0]


def test_writer_streams_rows_to_disk_as_frames_come(tmp_path):
    w = RecordingWriter(tmp_path / "rec", max_pending=2)
    for f in synthetic_frames(10):
        w.write(f)
    # before close: the rows already written are on disk and readable
    time.sleep(0.2)
    w.write(synthetic_frames(11)[10])
    seen = Recording(tmp_path / "rec").frames("cam0")
    assert len(seen) >= 8
    w.close()
    assert len(Recording(tmp_path / "rec").frames("cam0")) == 11


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    sys.path[:0] = [{root!r}, {tests!r}]
    from cameras_helpers import synthetic_frames
    from drivers.recording import RecordingWriter
    w = RecordingWriter(sys.argv[1])
    ready = False
    for f in synthetic_frames(1000):
        w.write(f)
        if not ready and w.counts().get("cam0", 0) >= 10:   # 10 rows flushed to frames.csv
            print("ready", flush=True)
            ready = True
        time.sleep(0.002)
""")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_recording_survives_ctrl_c_and_kill(tmp_path, sig):
    code = _KILLED_WRITER.format(root=str(ROOT), tests=str(ROOT / "tests"))
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "rec")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    proc.send_signal(sig)
    proc.wait(timeout=20)
    r = Recording(tmp_path / "rec")
    rows = r.frames("cam0")
    assert len(rows) >= 10     # frames still in the encoder pool may be lost, no more
    assert [x.index for x in rows] == list(range(len(rows)))
    expect = synthetic_frames(len(rows))
    for x in rows[-3:]:       # the last rows written point at complete images
        np.testing.assert_array_equal(r.read_image(x), expect[x.index].image)
