"""The same checks on a real bus: RIG_TEST_DXL_PORT=/dev/ttyUSB0 (ids in RIG_TEST_DXL_IDS,
default 1,2 = pan, tilt; baud in RIG_TEST_DXL_BAUD, default 57600). The head moves by at most
10 degrees around its start and its torque is off at the end of every test.

    RIG_TEST_DXL_PORT=/dev/ttyUSB0 .venv/bin/pytest -q -m hardware_dxl tests/test_heads_hardware.py
"""

from __future__ import annotations

import math
import os

import pytest
from heads_helpers import hardware_port

from drivers.dynamixel.control_table import MODELS
from drivers.dynamixel.head import PanTiltHead
from drivers.dynamixel.port import open_bus
from drivers.errors import DeviceTimeout, LimitError
from drivers.head_config import HeadConfig

pytestmark = pytest.mark.hardware_dxl


@pytest.fixture
def head():
    port = hardware_port()
    ids = [int(i) for i in os.environ.get("RIG_TEST_DXL_IDS", "1,2").split(",")]
    baud = int(os.environ.get("RIG_TEST_DXL_BAUD", "57600"))
    bus = open_bus(port, baud)
    h = PanTiltHead(bus, HeadConfig("hw", port, ids[0], ids[1], profile_velocity_deg_s=30.0))
    try:
        yield h
    finally:
        h.torque(False)
        assert bus.read_raw(ids[0], "torque_enable") == 0
        assert bus.read_raw(ids[1], "torque_enable") == 0
        bus.close()


def test_scan_finds_both_servos(head):
    found = {s.id: s for s in head.bus.broadcast_ping()}
    for sid in head.ids:
        assert sid in found and found[sid].model in MODELS


def test_small_move_arrives_and_is_measured(head):
    pan0, tilt0 = head.angles()
    pan, tilt = head.move_to(pan0 + math.radians(10), tilt0 - math.radians(5))
    assert math.degrees(pan - pan0) == pytest.approx(10, abs=head.config.arrival_tolerance_deg)
    assert math.degrees(tilt - tilt0) == pytest.approx(-5, abs=head.config.arrival_tolerance_deg)
    head.move_to(pan0, tilt0)


def test_out_of_limits_is_refused_without_writing(head):
    goal = head.bus.read_raw(head.config.pan_id, "goal_position")
    with pytest.raises(LimitError):
        head.move_to(math.radians(400), 0.0)
    assert head.bus.read_raw(head.config.pan_id, "goal_position") == goal


def test_missing_servo_times_out(head):
    with pytest.raises(DeviceTimeout):
        head.bus.ping(252)


def test_eeprom_is_locked_with_torque_on(head):
    from drivers.errors import DeviceCommError

    head.torque(True)
    with pytest.raises(DeviceCommError, match="torque off"):
        head.bus.write_raw(head.config.pan_id, "return_delay_time",
                           head.bus.read_raw(head.config.pan_id, "return_delay_time"))
