"""MCAP export/import: lossless folder -> MCAP -> folder, Foxglove schemas, damaged files."""

from __future__ import annotations

import base64
import filecmp
import json
import logging

import numpy as np
import pytest
from cameras_helpers import make_recording, synthetic_frames

from drivers.camera import Frame
from drivers.errors import FormatError
from drivers.mcap_io import SCHEMAS, McapRecordingWriter, folder_to_mcap, mcap_to_folder
from drivers.recording import Recording


def _same_tree(a, b) -> None:
    cmp = filecmp.dircmp(a, b)
    assert not cmp.left_only and not cmp.right_only and not cmp.diff_files, cmp.report()
    _, mismatch, errors = filecmp.cmpfiles(a, b, cmp.common_files, shallow=False)
    assert not mismatch and not errors
    for d in cmp.common_dirs:
        _same_tree(a / d, b / d)


@pytest.mark.parametrize("image_format", ["png", "jpeg"])
def test_folder_mcap_folder_is_lossless(tmp_path, image_format):
    make_recording(tmp_path / "a", n=4, heads=True, image_format=image_format)
    res = folder_to_mcap(tmp_path / "a", tmp_path / "a.mcap")
    assert res == {"frames": {"cam0": 4, "cam1": 4}, "head_samples": 4}
    back = mcap_to_folder(tmp_path / "a.mcap", tmp_path / "b")
    assert back == res
    _same_tree(tmp_path / "a", tmp_path / "b")     # every byte, file name, row and angle


def test_mcap_uses_foxglove_schemas_and_topics(tmp_path):
    from mcap.reader import make_reader

    make_recording(tmp_path / "a", n=2, heads=True, image_format="jpeg")
    folder_to_mcap(tmp_path / "a", tmp_path / "a.mcap")
    with open(tmp_path / "a.mcap", "rb") as f:
        r = make_reader(f)
        msgs = list(r.iter_messages())
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    topics = {(c.topic, s.name, c.message_encoding, s.encoding) for s, c, _ in msgs}
    assert topics == {("/cam0/image", "foxglove.CompressedImage", "json", "jsonschema"),
                      ("/cam1/image", "foxglove.CompressedImage", "json", "jsonschema"),
                      ("/heads/head0", "rig.HeadJointState", "json", "jsonschema")}
    s, _c, m = next(x for x in msgs if x[1].topic == "/cam0/image")
    body = json.loads(m.data)
    assert body["format"] == "jpeg" and body["frame_id"] == "cam0"
    assert body["timestamp"] == {"sec": 1, "nsec": 0} and m.log_time == 1_000_000_000
    stored = (tmp_path / "a" / "cam0" / "000000.jpg").read_bytes()
    assert base64.b64decode(body["data"]) == stored
    assert json.loads(s.data)["title"] == "foxglove.CompressedImage"
    h = json.loads(next(x for x in msgs if x[1].topic == "/heads/head0")[2].data)
    assert h["name"] == ["pan", "tilt"] and h["position"] == [0.0, -0.0]
    assert json.loads(meta["rig-recording"]["recording.json"])["format"] == "rig-recording"


def test_import_foreign_raw_images(tmp_path):
    from mcap.writer import Writer

    rng = np.random.default_rng(3)
    bgr = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    with open(tmp_path / "f.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foxglove.RawImage", "jsonschema",
                                json.dumps(SCHEMAS["foxglove.RawImage"]).encode())
        ch = w.register_channel("/front/image_raw", "json", sid)
        for k, (enc, img) in enumerate([("rgb8", bgr[:, :, ::-1]), ("bgr8", bgr)]):
            msg = {"timestamp": {"sec": 0, "nsec": k}, "frame_id": "front", "width": 5,
                   "height": 6, "encoding": enc, "step": 15,
                   "data": base64.b64encode(np.ascontiguousarray(img).tobytes()).decode()}
            w.add_message(ch, log_time=k, publish_time=k, data=json.dumps(msg).encode())
        w.finish()
    mcap_to_folder(tmp_path / "f.mcap", tmp_path / "rec")
    rec = Recording(tmp_path / "rec")
    rows = rec.frames("front")
    assert [r.timestamp_ns for r in rows] == [0, 1]
    for r in rows:     # stored as PNG: exact
        np.testing.assert_array_equal(rec.read_image(r), bgr)


def test_streaming_mcap_writer_matches_the_frames(tmp_path):
    frames = synthetic_frames(5)
    with McapRecordingWriter(tmp_path / "r.mcap", meta={"k": 1}) as w:
        for f in frames:
            w.write(f)
        w.write_head(5, "h0", 10.0, -5.0)
    mcap_to_folder(tmp_path / "r.mcap", tmp_path / "rec")
    rec = Recording(tmp_path / "rec")
    assert rec.meta == {"k": 1}
    got = rec.frames("cam0")
    assert [(r.index, r.timestamp_ns) for r in got] == [(f.index, f.stamp_ns) for f in frames]
    for r, f in zip(got, frames):
        np.testing.assert_array_equal(rec.read_image(r), f.image)
    assert [(h.head, h.pan_deg, h.tilt_deg) for h in rec.heads()] == [("h0", 10.0, -5.0)]


def test_cut_off_mcap_imports_the_complete_part_with_a_warning(tmp_path, caplog):
    w = McapRecordingWriter(tmp_path / "r.mcap")
    for f in synthetic_frames(60, shape=(120, 160, 3)):   # ~58 kB each: several chunks
        w.write(Frame(f.image, f.stamp_ns, f.index, f.camera))
    w.close()
    data = (tmp_path / "r.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    with caplog.at_level(logging.WARNING):
        res = mcap_to_folder(tmp_path / "cut.mcap", tmp_path / "rec")
    assert 5 <= res["frames"]["cam0"] < 60
    assert "cut short" in caplog.text
    assert len(Recording(tmp_path / "rec").frames("cam0")) == res["frames"]["cam0"]


def test_garbage_mcap_is_a_one_line_format_error(tmp_path):
    (tmp_path / "g.mcap").write_bytes(b"not an mcap at all" * 10)
    with pytest.raises(FormatError, match=r"g\.mcap: not an MCAP file"):
        mcap_to_folder(tmp_path / "g.mcap", tmp_path / "rec")
    with pytest.raises(FormatError, match="cannot read"):
        mcap_to_folder(tmp_path / "missing.mcap", tmp_path / "rec2")
