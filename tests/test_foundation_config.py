"""The rig configuration file: examples load, every error names file, line and field."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from drivers.errors import ConfigError
from rig.config import load_config, locate_line

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

GOOD = """
[rig]
name = "t"

[room]
min = [0, 0, 0]
max = [4, 3, 2.5]

[heads.h0]
bus = "dxlsim://?ids=1,2"
pan_id = 1
tilt_id = 2
pan = { min_deg = -90, max_deg = 90 }

[cameras.cam0]
url = "sim://default#cam0"
head = "h0"
"""


def _write(tmp_path, text):
    p = tmp_path / "rig.toml"
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_examples_load(path):
    cfg = load_config(path)
    assert cfg.cameras
    for cam in cfg.cameras.values():
        assert cam.head is None or cam.head in cfg.heads


def test_real_rig_template_fields():
    cfg = load_config(EXAMPLES / "real-rig.toml")
    assert cfg.heads["h0"].tilt.direction == -1
    assert cfg.heads["h0"].pan.min_deg == -90.0
    assert cfg.room.obstacles and cfg.coverage.weights
    assert cfg.state_dir == EXAMPLES / "state/lab"


def test_good(tmp_path):
    cfg = load_config(_write(tmp_path, GOOD))
    h = cfg.heads["h0"]
    assert (h.pan_id, h.tilt_id, h.pan.max_deg, h.tilt.min_deg) == (1, 2, 90, None)
    assert cfg.cameras["cam0"].head == "h0"


@pytest.mark.parametrize(("edit", "where", "what"), [
    (("pan_id = 1", 'pan_id = "one"'), ":11: heads.h0.pan_id", "expected an integer, got 'one'"),
    (("max = [4, 3, 2.5]", "max = [4, 3]"), ":7: room.max", "expected a list of 3 numbers"),
    (("max = [4, 3, 2.5]", "max = [4, 3, -1]"), ":7: room.max", "expected max > min"),
    (('head = "h0"', 'head = "h9"'), ":17: cameras.cam0.head", "expected one of 'h0'"),
    (("pan_id = 1", "pan_id = 1\nspeed = 3"), ":12: heads.h0.speed", "unknown field"),
    (('url = "sim://default#cam0"', 'url = "/dev/video0"'), ":16: cameras.cam0.url",
     "expected a device URL"),
    (("tilt_id = 2", "tilt_id = 1"), ":12: heads.h0.tilt_id", "other than pan_id"),
    (("max_deg = 90", "max_deg = -95"), ":13: heads.h0.pan.max_deg", "expected max_deg > min_deg"),
    (('head = "h0"', 'head = "h0"\n\n[tracking]\nstop_when_done = "yes"'),
     ":20: tracking.stop_when_done", "expected true or false"),
    (('head = "h0"', 'head = "h0"\n\n[tracking]\ndone_radius_m = 0'),
     ":20: tracking.done_radius_m", "expected a positive number"),
    (('head = "h0"', 'head = "h0"\n\n[tracking]\nwalk_page = "phone"'),
     ":20: tracking.walk_page", "expected one of 'off', 'local', 'lan'"),
    (('head = "h0"', 'head = "h0"\n\n[tracking]\nwalk_page_port = 70000'),
     ":20: tracking.walk_page_port", "expected an integer <= 65535"),
    (('head = "h0"', 'head = "h0"\n\n[tracking]\nwalk_page_wait_s = -1'),
     ":20: tracking.walk_page_wait_s", "expected a number >= 0"),
])
def test_errors_name_line_and_field(tmp_path, edit, where, what):
    p = _write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert msg.startswith(str(p) + where), msg
    assert what in msg, msg


def test_syntax_error_has_line(tmp_path):
    p = _write(tmp_path, GOOD.replace("pan_id = 1", "pan_id = = 1"))
    with pytest.raises(ConfigError, match=r"rig.toml:11: invalid TOML"):
        load_config(p)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "nope.toml")


def test_no_cameras(tmp_path):
    p = _write(tmp_path, "[room]\nmin=[0,0,0]\nmax=[1,1,1]\n")
    with pytest.raises(ConfigError, match="at least one camera"):
        load_config(p)


def test_two_cameras_on_one_head(tmp_path):
    p = _write(tmp_path, GOOD + '\n[cameras.cam1]\nurl = "sim://default#cam1"\nhead = "h0"\n')
    with pytest.raises(ConfigError, match="head 'h0' carries more than one camera"):
        load_config(p)


def test_locate_line_forms():
    text = '[a]\nx = 1\n[a.b]\ny = { z = 2 }\n[[c]]\nw = 3\n'
    assert locate_line(text, "a.x") == 2
    assert locate_line(text, "a.b.y.z") == 4
    assert locate_line(text, "a.b") == 3
    assert locate_line(text, "q") is None
