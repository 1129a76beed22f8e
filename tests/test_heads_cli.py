"""``rig heads`` and ``rig sim-bus`` as a user runs them: subprocesses on a real pty."""

from __future__ import annotations

import json

import pytest
from conftest import assert_one_line_error, run_rig
from heads_helpers import cli_sim_bus, read_raw

from rig.cli import main

GOAL, TORQUE, PROFILE_VELOCITY = 116, 64, 112
MBPS = 1000000


@pytest.fixture(scope="module")
def bus_path():
    """One ``rig sim-bus`` for the module at 1 Mbps; each test uses its own servo ids."""
    with cli_sim_bus("--ids", "1,2,3,4,5,6,7,8", "--model", "xm430", "--baud", "1000000",
                     "--speed", "5") as path:
        yield path


def test_scan_tries_baud_rates_and_lists_servos_as_json(bus_path):
    proc = run_rig("heads", "scan", "--port", bus_path, "--json", timeout=60)
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout)
    assert [{k: s[k] for k in ("id", "model", "model_name", "firmware", "baud")}
            for s in found] == [{"id": i, "model": 1020, "model_name": "XM430-W350",
                                 "firmware": 52, "baud": 1000000} for i in range(1, 9)]


def test_move_30_minus_15_reaches_goal_ticks(bus_path):
    # no --baud: the servos are found at 1 Mbps after 57600 gets no answer
    proc = run_rig("heads", "move", "--port", bus_path, "--pan-id", "1", "--tilt-id", "2",
                   "--pan", "30", "--tilt", "-15", "--json", timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["goal_ticks"] == [2389, 1877]
    assert out["pan_deg"] == pytest.approx(30, abs=0.1)
    assert out["tilt_deg"] == pytest.approx(-15, abs=0.1)
    assert read_raw(bus_path, 1, GOAL, 4, MBPS) == 2389
    assert read_raw(bus_path, 2, GOAL, 4, MBPS) == 1877
    assert read_raw(bus_path, 1, 132, 4, MBPS) == 2389          # arrived (present position)
    proc = run_rig("heads", "torque", "off", "--port", f"dxl://{bus_path}?baud=1000000",
                   "--pan-id", "1", "--tilt-id", "2", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert read_raw(bus_path, 1, TORQUE, 1, MBPS) == 0 == read_raw(bus_path, 2, TORQUE, 1, MBPS)


def test_out_of_range_is_refused_and_nothing_written(bus_path):
    proc = run_rig("heads", "move", "--port", bus_path, "--baud", "1000000", "--pan-id", "3",
                   "--tilt-id", "4", "--pan", "200", "--tilt", "0", timeout=60)
    assert_one_line_error(proc, 2, "pan 200.00 deg outside the limits", "nothing was written")
    for sid in (3, 4):
        assert read_raw(bus_path, sid, GOAL, 4, MBPS) == 2048
        assert read_raw(bus_path, sid, TORQUE, 1, MBPS) == 0
        assert read_raw(bus_path, sid, PROFILE_VELOCITY, 4, MBPS) == 0   # not even the profile


def test_overloaded_servo_exits_1_naming_it():
    # servo 2 is overloaded from the start, servo 4 on its first move
    with cli_sim_bus("--ids", "1,2,3,4", "--speed", "5", "--faults",
                     "hwerr=2:overload@0;4:overload@1") as path:
        for pan_id, tilt_id in ((1, 2), (3, 4)):
            proc = run_rig("heads", "move", "--port", path, "--baud", "57600", "--pan-id",
                           str(pan_id), "--tilt-id", str(tilt_id), "--pan", "30", "--tilt",
                           "-15", timeout=30)      # never a hang
            assert_one_line_error(proc, 1, f"servo {tilt_id}: overload")
            assert read_raw(path, pan_id, TORQUE, 1) == 0 == read_raw(path, tilt_id, TORQUE, 1)


def test_status_move_and_torque_from_a_rig_config(tmp_path, bus_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f"""
[room]
min = [0, 0, 0]
max = [4, 4, 3]
[heads.a]
bus = "dxl://{bus_path}?baud=1000000"
pan_id = 5
tilt_id = 6
[heads.b]
bus = "dxl://{bus_path}?baud=1000000"
pan_id = 7
tilt_id = 8
tilt = {{ offset_deg = 10.0, direction = -1 }}
[cameras.cam0]
url = "v4l2:///dev/video0"
head = "a"
""")
    proc = run_rig("heads", "torque", "on", "--config", cfg, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert all(read_raw(bus_path, i, TORQUE, 1, MBPS) == 1 for i in (5, 6, 7, 8))
    proc = run_rig("heads", "move", "--config", cfg, "--head", "b", "--pan", "5",
                   "--tilt", "0", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert read_raw(bus_path, 8, GOAL, 4, MBPS) == 2048 + round(10 / (360 / 4096))  # -(0 - 10)
    proc = run_rig("heads", "status", "--config", cfg, "--json", timeout=60)
    assert proc.returncode == 0, proc.stderr
    status = {s["head"]: s for s in json.loads(proc.stdout)}
    assert status["b"]["tilt"]["deg"] == pytest.approx(0.0, abs=0.1)
    assert status["b"]["pan"]["deg"] == pytest.approx(5.0, abs=0.1)
    assert status["a"]["pan"]["torque"] and status["a"]["pan"]["hardware_error"] == []
    proc = run_rig("heads", "torque", "off", "--config", cfg, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert all(read_raw(bus_path, i, TORQUE, 1, MBPS) == 0 for i in (5, 6, 7, 8))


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


def test_reboot_clears_a_hardware_error(capsys):
    from heads_helpers import sim_url

    from mocks.dxlsim import registry

    url, name = sim_url("1,2", hwerr="2:overload@0")
    try:
        assert main(["heads", "reboot", "--port", url, "--id", "2", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out == [{"id": 2, "cleared": ["overload"], "torque": False}]
        sim = registry.get_bus(name)
        assert sim.servo(2).hardware_error == 0 and not sim.servo(2).torque
    finally:
        registry.remove_bus(name)
