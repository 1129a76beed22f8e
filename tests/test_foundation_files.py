"""Atomic output files: a failed or interrupted write never leaves half a file."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from drivers.errors import FormatError, RigError
from drivers.files import atomic_write, read_json, write_bytes, write_json


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_write_json_numpy_and_rename(tmp_path):
    out = tmp_path / "sub" / "a.json"
    write_json(out, {"K": np.eye(3), "n": np.int64(3), "ok": np.bool_(True), "x": np.float32(1.5)})
    assert read_json(out) == {"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "n": 3, "ok": True,
                              "x": 1.5}
    assert _leftovers(out.parent) == []


def test_exception_inside_write_keeps_old_file(tmp_path):
    out = tmp_path / "a.txt"
    out.write_text("old")
    with pytest.raises(ZeroDivisionError), atomic_write(out) as f:
        f.write("new, half")
        1 / 0  # noqa: B018
    assert out.read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_unserialisable_value_fails_before_touching_file(tmp_path):
    out = tmp_path / "a.json"
    out.write_text("old")
    with pytest.raises(ValueError):
        write_json(out, {"x": math.nan})
    assert out.read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_sigkill_mid_write_keeps_old_file(tmp_path):
    out = tmp_path / "big.bin"
    out.write_bytes(b"old")
    script = textwrap.dedent(f"""
        import sys, time
        from drivers.files import atomic_write
        with atomic_write({str(out)!r}, "wb") as f:
            f.write(b"x" * 100000); f.flush()
            print("writing", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert out.read_bytes() == b"old"
    # The killed writer's temp file is hidden beside the target and never named like it.
    assert all(name.startswith(".big.bin.") for name in _leftovers(tmp_path))


def test_disk_full_keeps_old_file(tmp_path):
    # RLIMIT_FSIZE makes the kernel refuse writes past 4 kB (EFBIG), as a full disk would.
    out = tmp_path / "out.bin"
    out.write_bytes(b"old")
    script = textwrap.dedent(f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        from drivers.errors import RigError
        from drivers.files import write_bytes
        try:
            write_bytes({str(out)!r}, b"y" * 100000)
        except RigError as e:
            print("RigError:", e)
            sys.exit(3)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 3, proc.stderr
    assert "cannot write" in proc.stdout and "out.bin" in proc.stdout
    assert out.read_bytes() == b"old"
    assert _leftovers(tmp_path) == []


def test_write_error_is_rig_error(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "x").write_text("")
    with pytest.raises(RigError, match="cannot write"):
        write_bytes(ro / "x" / "y.bin", b"1")  # parent is a file


def test_bad_mode_refused(tmp_path):
    with pytest.raises(ValueError), atomic_write(tmp_path / "a", "a"):
        pass


@pytest.mark.parametrize(("content", "needle"), [
    (None, "no such"),
    (b"{\n  \"a\": 1,\n  oops\n}", ":3: invalid JSON"),
    (b"\xff\xfe\x00", "not UTF-8"),
])
def test_read_json_errors(tmp_path, content, needle):
    p = tmp_path / "f.json"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(FormatError) as e:
        read_json(p)
    assert needle in str(e.value) and "f.json" in str(e.value)


def test_read_json_folder(tmp_path):
    with pytest.raises(FormatError, match="got a folder"):
        read_json(tmp_path)


def test_concurrent_writers_never_mix(tmp_path):
    # Readers see either the old or a new complete file, never a mixture.
    out = tmp_path / "a.json"
    write_json(out, {"v": 0})
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        from drivers.files import write_json
        for i in range(50):
            write_json({str(out)!r}, {{"v": {k}, "pad": "x" * 20000}})
    """)]) for k in (1, 2)]
    deadline = time.time() + 30
    while any(p.poll() is None for p in procs) and time.time() < deadline:
        assert read_json(out)["v"] in (0, 1, 2)
    for p in procs:
        assert p.wait(timeout=30) == 0
