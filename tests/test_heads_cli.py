"""``rig heads`` and ``rig sim-bus`` as a user runs them: subprocesses on a real pty."""

from __future__ import annotations

import json

import pytest
from conftest import assert_one_line_error, run_rig
from heads_helpers import cli_sim_bus, read_raw

from rig.cli import main

GOAL, TORQUE, PROFILE_VELOCITY = 116, 64, 112


def test_scan_lists_servos_as_json():
    with cli_sim_bus("--ids", "1,2,5", "--model", "xm430") as path:
        proc = run_rig("heads", "scan", "--port", path, "--json", timeout=60)
        assert proc.returncode == 0, proc.stderr
        found = json.loads(proc.stdout)
        assert [{k: s[k] for k in ("id", "model", "model_name", "firmware")} for s in found] == [
            {"id": i, "model": 1020, "model_name": "XM430-W350", "firmware": 52}
            for i in (1, 2, 5)]


def test_scan_tries_several_baud_rates():
    with cli_sim_bus("--ids", "3", "--baud", "1000000") as path:
        proc = run_rig("heads", "scan", "--port", path, "--json", timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert [(s["id"], s["baud"]) for s in json.loads(proc.stdout)] == [(3, 1000000)]


def test_move_30_minus_15_reaches_goal_ticks():
    with cli_sim_bus("--ids", "1,2", "--speed", "5") as path:
        proc = run_rig("heads", "move", "--port", path, "--pan-id", "1", "--tilt-id", "2",
                       "--pan", "30", "--tilt", "-15", "--json", timeout=60)
        assert proc.returncode == 0, proc.stderr
        out = json.loads(proc.stdout)
        assert out["goal_ticks"] == [2389, 1877]
        assert out["pan_deg"] == pytest.approx(30, abs=0.1)
        assert out["tilt_deg"] == pytest.approx(-15, abs=0.1)
        assert read_raw(path, 1, GOAL, 4) == 2389 and read_raw(path, 2, GOAL, 4) == 1877
        assert read_raw(path, 1, 132, 4) == 2389          # arrived (present position)
        proc = run_rig("heads", "torque", "off", "--port", f"dxl://{path}", "--pan-id", "1",
                       "--tilt-id", "2", timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert read_raw(path, 1, TORQUE, 1) == 0 and read_raw(path, 2, TORQUE, 1) == 0


def test_out_of_range_is_refused_and_nothing_written():
    with cli_sim_bus("--ids", "1,2") as path:
        proc = run_rig("heads", "move", "--port", path, "--pan-id", "1", "--tilt-id", "2",
                       "--pan", "200", "--tilt", "0", timeout=60)
        assert_one_line_error(proc, 2, "pan 200.00 deg outside the limits", "nothing was written")
        for sid in (1, 2):
            assert read_raw(path, sid, GOAL, 4) == 2048
            assert read_raw(path, sid, TORQUE, 1) == 0
            assert read_raw(path, sid, PROFILE_VELOCITY, 4) == 0     # not even the profile


def test_move_finds_the_baud_rate_when_none_is_given():
    with cli_sim_bus("--ids", "1,2", "--speed", "5", "--baud", "1000000") as path:
        proc = run_rig("heads", "move", "--port", path, "--pan-id", "1", "--tilt-id", "2",
                       "--pan", "-10", "--tilt", "5", "--json", timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout)["goal_ticks"] == [2048 - 114, 2048 + 57]
        proc = run_rig("heads", "torque", "off", "--port", path, "--pan-id", "1",
                       "--tilt-id", "2", "--baud", "1000000", timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert read_raw(path, 1, TORQUE, 1, baud=1000000) == 0


@pytest.mark.parametrize("after", ["0", "1"])
def test_overloaded_servo_exits_1_naming_it(after):
    with cli_sim_bus("--ids", "1,2", "--speed", "5", "--faults",
                     f"hwerr=2:overload@{after}") as path:
        proc = run_rig("heads", "move", "--port", path, "--pan-id", "1", "--tilt-id", "2",
                       "--pan", "30", "--tilt", "-15", timeout=30)      # never a hang
        assert_one_line_error(proc, 1, "servo 2: overload")
        assert read_raw(path, 1, TORQUE, 1) == 0 and read_raw(path, 2, TORQUE, 1) == 0


def test_status_and_torque_from_a_rig_config(tmp_path):
    with cli_sim_bus("--ids", "1,2,3,4", "--speed", "5") as path:
        cfg = tmp_path / "rig.toml"
        cfg.write_text(f"""
[room]
min = [0, 0, 0]
max = [4, 4, 3]
[heads.a]
bus = "dxl://{path}"
pan_id = 1
tilt_id = 2
[heads.b]
bus = "dxl://{path}"
pan_id = 3
tilt_id = 4
tilt = {{ offset_deg = 10.0, direction = -1 }}
[cameras.cam0]
url = "v4l2:///dev/video0"
head = "a"
""")
        proc = run_rig("heads", "torque", "on", "--config", cfg, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert all(read_raw(path, i, TORQUE, 1) == 1 for i in (1, 2, 3, 4))
        proc = run_rig("heads", "status", "--config", cfg, "--json", timeout=60)
        assert proc.returncode == 0, proc.stderr
        status = {s["head"]: s for s in json.loads(proc.stdout)}
        assert status["b"]["tilt"]["deg"] == pytest.approx(10.0)    # offset applied at 0 rad
        assert status["a"]["pan"]["torque"] and status["a"]["pan"]["hardware_error"] == []
        proc = run_rig("heads", "move", "--config", cfg, "--head", "b", "--pan", "5",
                       "--tilt", "0", timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert read_raw(path, 4, GOAL, 4) == 2048 + round(10 / (360 / 4096))   # -1 * (0 - 10)
        proc = run_rig("heads", "torque", "off", "--config", cfg, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert all(read_raw(path, i, TORQUE, 1) == 0 for i in (1, 2, 3, 4))


@pytest.mark.parametrize("args, needle", [
    (["heads", "move", "--port", "ttyUSB0", "--pan-id", "1", "--tilt-id", "2", "--pan", "0",
      "--tilt", "0"], "expected a device path"),
    (["heads", "move", "--port", "/dev/ttyUSB0", "--pan-id", "1", "--pan", "0", "--tilt", "0"],
     "--tilt-id"),
    (["heads", "scan", "--port", "nope://x"], "unknown scheme"),
    (["heads"], "needs an action"),
    (["sim-bus", "--faults", "gremlins=1"], "unknown gremlins"),
    (["heads", "move", "--port", "/dev/ttyUSB0", "--pan-id", "1", "--tilt-id", "1", "--pan",
      "0", "--tilt", "0"], "must differ"),
])
def test_bad_input_exits_2(args, needle, capsys):
    # in-process (the same main() the console script runs) to keep the suite fast
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err


def test_missing_port_exits_1(capsys):
    assert main(["heads", "scan", "--port", "/dev/does-not-exist", "--baud", "57600"]) == 1
    assert "cannot open the port" in capsys.readouterr().err


def test_help_teaches_with_examples(capsys):
    for args, needle in ((["heads", "--help"], "rig heads move --port"),
                         (["sim-bus", "--help"], "hwerr=ID:NAME@N")):
        with pytest.raises(SystemExit) as exc:
            main(args)
        assert exc.value.code == 0 and needle in capsys.readouterr().out
