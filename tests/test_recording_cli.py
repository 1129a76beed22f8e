"""The recording commands as a user runs them (subprocess): exit codes, one-line errors."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cameras_helpers import ROOT, make_recording
from conftest import assert_one_line_error, run_rig

from drivers.recording import Recording

CHESS = "/work/shared/data/opencv-stereo-chessboard"


class _Proc:
    def __init__(self, returncode: int, stdout: str, stderr: str) -> None:
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def run_inproc(capsys, *args) -> _Proc:
    """``rig ARGS`` in this process (same main(), no interpreter start-up): for the second and
    later cases of a test; every test keeps at least one real subprocess for the exit code."""
    from rig.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return _Proc(code, out.out, out.err)


def _config(tmp_path: Path, cams: dict[str, str]) -> Path:
    body = "[room]\nmin = [0, 0, 0]\nmax = [4, 4, 3]\n"
    for name, url in cams.items():
        body += f'\n[cameras.{name}]\nurl = "{url}"\n'
    p = tmp_path / "rig.toml"
    p.write_text(body)
    return p


def test_import_images_chessboard_gives_a_valid_recording(tmp_path, shared_data):
    out = tmp_path / "rec"
    proc = run_rig("import-images", f"{CHESS}/left*.jpg", "--camera", "left", "--out", out,
                   "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["frames"] == 13
    rec = Recording(out)
    assert rec.cameras["left"].width == 640 and rec.cameras["left"].height == 480
    rows = rec.frames("left")
    sources = sorted(Path(CHESS).glob("left*.jpg"))
    assert [r.file for r in rows] == [s.name for s in sources]
    assert [r.index for r in rows] == list(range(13))
    assert all(r.path.read_bytes() == s.read_bytes() for r, s in zip(rows, sources))
    assert rec.read_image(rows[0]).shape[:2] == (480, 640)
    info = run_rig("recording", "info", out, "--json")
    assert json.loads(info.stdout)["cameras"]["left"]["frames"] == 13


def test_import_images_bad_input(tmp_path, capsys):
    assert_one_line_error(run_rig("import-images", str(tmp_path / "none*.png"), "--camera",
                                  "c", "--out", tmp_path / "r1"), 2, "no files match")
    (tmp_path / "a.jpg").write_bytes(b"\xff\xd8\xff" + bytes(300))
    assert_one_line_error(run_inproc(capsys, "import-images", str(tmp_path / "*.jpg"),
                                     "--camera", "c", "--out", tmp_path / "r2"), 2, "a.jpg")
    assert_one_line_error(run_inproc(capsys, "import-images", f"{CHESS}/left*.jpg", "--camera",
                                     "9x", "--out", tmp_path / "r3"), 2, "camera name")


def test_convert_both_ways_and_info(tmp_path, capsys):
    make_recording(tmp_path / "a", n=3, heads=True)
    p = run_rig("recording", "convert", tmp_path / "a", tmp_path / "a.mcap")
    assert p.returncode == 0, p.stderr
    p = run_rig("recording", "convert", tmp_path / "a.mcap", tmp_path / "b")
    assert p.returncode == 0, p.stderr
    assert "6 frames from 2 camera(s), 3 head samples" in p.stdout
    for name in ("recording.json", "heads.csv", "cam0/frames.csv", "cam1/000002.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert_one_line_error(run_inproc(capsys, "recording", "convert", tmp_path / "a",
                                     tmp_path / "b"), 2, "output exists")
    assert_one_line_error(run_inproc(capsys, "recording", "convert", tmp_path / "zz",
                                     tmp_path / "c"), 2, "no such recording")


def test_truncated_manifest_is_a_one_line_error(tmp_path, capsys):
    make_recording(tmp_path / "a")
    m = tmp_path / "a" / "recording.json"
    m.write_text(m.read_text()[:30])
    assert_one_line_error(run_rig("recording", "info", tmp_path / "a"), 2,
                          "recording.json", "invalid JSON")
    cfg = _config(tmp_path, {"c0": f"replay://{tmp_path / 'a'}#cam0"})
    assert_one_line_error(run_inproc(capsys, "record", cfg, "--out", tmp_path / "out"), 2,
                          "recording.json", "invalid JSON")


def test_record_from_replay_cameras_copies_frames_and_stamps(tmp_path):
    src = tmp_path / "src"
    make_recording(src, n=6)
    cfg = _config(tmp_path, {"left": f"replay://{src}#cam0", "right": f"replay://{src}#cam1"})
    p = run_rig("record", cfg, "--out", tmp_path / "out", "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["cameras"]["left"]["frames"] == 6 and res["stopped_by"] == "end of stream"
    assert "left: 6 fr" in p.stderr                       # the progress line
    a, b = Recording(src), Recording(tmp_path / "out")
    for old, new in (("cam0", "left"), ("cam1", "right")):
        ra, rb = a.frames(old), b.frames(new)
        assert [(r.index, r.timestamp_ns) for r in ra] == [(r.index, r.timestamp_ns) for r in rb]
        assert all(x.path.read_bytes() == y.path.read_bytes() for x, y in zip(ra, rb))
    assert b.meta["head_angles"] == "none configured"
    p = run_rig("record", cfg, "--out", tmp_path / "o.mcap", "--frames", "2", "--camera", "left")
    assert p.returncode == 0, p.stderr
    p = run_rig("recording", "convert", tmp_path / "o.mcap", tmp_path / "o")
    assert p.returncode == 0, p.stderr
    assert [r.index for r in Recording(tmp_path / "o").frames("left")] == [0, 1]


def test_record_skips_garbage_and_missing_frames_with_warnings(tmp_path):
    src = tmp_path / "src"
    make_recording(src, cameras=("cam0",), n=5)
    (src / "cam0" / "000001.png").write_bytes(b"garbage bytes, not a PNG")
    (src / "cam0" / "000003.png").unlink()
    p = run_rig("record", _config(tmp_path, {"c": f"replay://{src}#cam0"}), "--out",
                tmp_path / "out")
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    assert "000001.png is corrupt" in p.stderr and "000003.png is missing" in p.stderr
    assert "2 dropped" in p.stdout
    assert [r.index for r in Recording(tmp_path / "out").frames("c")] == [0, 2, 4]


def test_record_bad_input_is_one_line(tmp_path, capsys):
    src = tmp_path / "src"
    make_recording(src, n=2)
    cfg = _config(tmp_path, {"c": f"replay://{src}#cam9"})
    assert_one_line_error(run_rig("record", cfg, "--out", tmp_path / "o"), 2,
                          "no camera 'cam9'", "cam0, cam1")
    cfg = _config(tmp_path, {"c": f"replay://{src}#cam0"})
    assert_one_line_error(run_inproc(capsys, "record", cfg, "--out", tmp_path / "o",
                                     "--camera", "x"), 2, "no camera 'x'")
    assert_one_line_error(run_inproc(capsys, "record", tmp_path / "missing.toml", "--out",
                                     tmp_path / "o"), 2, "no such config")
    assert_one_line_error(run_inproc(capsys, "record", cfg, "--out", src), 2, "output exists")


@pytest.mark.parametrize("fmt", ["folder", "mcap"])
def test_record_ctrl_c_leaves_a_valid_recording(tmp_path, fmt):
    src = tmp_path / "src"
    make_recording(src, cameras=("cam0",), n=4)
    cfg = _config(tmp_path, {"c": f"replay://{src}#cam0?realtime=1&loop=1"})
    out = tmp_path / ("out" if fmt == "folder" else "out.mcap")
    proc = subprocess.Popen([str(Path(sys.executable).parent / "rig"), "record", str(cfg),
                             "--out", str(out), "--format", fmt], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:     # wait until recording is under way
        time.sleep(0.2)
        if fmt == "folder" and (out / "c" / "frames.csv").exists() and \
                len((out / "c" / "frames.csv").read_text().splitlines()) > 6:
            break
        if fmt == "mcap" and out.exists():   # the writer exists: cameras are open
            time.sleep(1.0)
            break
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=20)
    assert proc.returncode == 0, stderr
    assert "stopped by Ctrl-C" in stdout and "Traceback" not in stderr
    if fmt == "mcap":
        assert run_rig("recording", "convert", out, tmp_path / "conv").returncode == 0
        out = tmp_path / "conv"
    rows = Recording(out).frames("c")
    assert len(rows) >= 4
    stamps = [r.timestamp_ns for r in rows]
    assert stamps == sorted(stamps) or len(rows) > 4       # looping replays restart stamps


def test_record_writes_head_angles_from_the_simulated_bus(tmp_path):
    src = tmp_path / "src"
    make_recording(src, cameras=("cam0",), n=4)
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f"""
[room]
min = [0, 0, 0]
max = [4, 4, 3]
[heads.h0]
bus = "dxlsim://?ids=1,2&name=rec-h0"
pan_id = 1
tilt_id = 2
[heads.h1]
bus = "dxlsim://?ids=3,4&name=rec-h1"
pan_id = 3
tilt_id = 4
tilt = {{ offset_deg = 10.0 }}
[cameras.c]
url = "replay://{src}#cam0?realtime=1&loop=1"
head = "h0"
""")
    p = run_rig("record", cfg, "--out", tmp_path / "out", "--duration", "1", "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["head_angles"] == "recorded" and res["head_samples"] >= 4
    heads = Recording(tmp_path / "out").heads()
    assert {h.head for h in heads} == {"h0", "h1"}
    for h in heads:      # servos at rest at tick 2048 = 0 rad, plus the configured offset
        assert h.pan_deg == pytest.approx(0.0, abs=0.1)
        assert h.tilt_deg == pytest.approx(10.0 if h.head == "h1" else 0.0, abs=0.1)
    stamps = [h.timestamp_ns for h in heads]
    assert stamps == sorted(stamps)
    p = run_rig("record", cfg, "--out", tmp_path / "o", "--frames", "2", "--no-heads")
    assert p.returncode == 0, p.stderr
    assert Recording(tmp_path / "o").heads() == []


def test_info_check_names_unreadable_frames(tmp_path, capsys):
    make_recording(tmp_path / "a", cameras=("cam0",), n=4)
    p = run_inproc(capsys, "recording", "info", tmp_path / "a", "--check")
    assert p.returncode == 0 and "checked 4 frames: 0 unreadable" in p.stdout, p.stderr
    (tmp_path / "a" / "cam0" / "000002.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(50))
    assert_one_line_error(run_rig("recording", "info", tmp_path / "a", "--check"), 1,
                          "1 frame(s) unreadable", "000002.png")
