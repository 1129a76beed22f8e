"""The unmodified dynamixel-sdk against the simulated bus served on a real pty."""

from __future__ import annotations

import math
import time

import dynamixel_sdk as sdk
import pytest
from heads_helpers import pty_server, sdk_port

GOAL, TORQUE, PRESENT, MOVING, HW_ERROR = 116, 64, 132, 122, 70


def _patient(call) -> int:
    """A group transaction, repeated while nothing at all came back (see heads_helpers.Patient)."""
    for _ in range(5):
        result = call()
        if result != sdk.COMM_RX_TIMEOUT:
            break
    return result


@pytest.fixture(scope="module")
def server():
    with pty_server("1,2,3", baud=1000000, speed=4) as s:
        yield s


@pytest.fixture
def port(server):
    with sdk_port(server.path, 1000000) as p:
        yield p
    # every test leaves the servos safe: torque off
    for s in server.sim.servos:
        s.write(TORQUE, b"\x00")


def test_ping_and_broadcast_ping(port):
    p, ph = port
    model, comm, error = ph.ping(p, 2)
    assert (model, comm, error) == (1060, sdk.COMM_SUCCESS, 0)
    assert ph.ping(p, 9)[1] == sdk.COMM_RX_TIMEOUT
    found, comm = ph.broadcastPing(p)
    assert comm == sdk.COMM_SUCCESS
    assert found == {1: [1060, 52], 2: [1060, 52], 3: [1060, 52]}


def test_wrong_baud_gets_no_answer(server):
    with sdk_port(server.path, 57600) as (p, ph):
        assert ph.ph.ping(p, 1)[1] == sdk.COMM_RX_TIMEOUT


def test_goal_outside_limits_is_error_6(port):
    p, ph = port
    assert ph.write4ByteTxRx(p, 1, 52, 1000) == (sdk.COMM_SUCCESS, 0)   # min position limit
    assert ph.write1ByteTxRx(p, 1, TORQUE, 1) == (sdk.COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(p, 1, GOAL, 500) == (sdk.COMM_SUCCESS, 6)
    assert ph.read4ByteTxRx(p, 1, GOAL)[0] == 2048          # unchanged
    ph.write1ByteTxRx(p, 1, TORQUE, 0)
    assert ph.write4ByteTxRx(p, 1, 52, 0) == (sdk.COMM_SUCCESS, 0)


def test_eeprom_write_with_torque_on_is_error_7(port):
    p, ph = port
    ph.write1ByteTxRx(p, 2, TORQUE, 1)
    assert ph.write1ByteTxRx(p, 2, 9, 0) == (sdk.COMM_SUCCESS, 7)       # return delay time
    assert ph.read1ByteTxRx(p, 2, 9)[0] == 250
    assert ph.write1ByteTxRx(p, 2, PRESENT, 0) == (sdk.COMM_SUCCESS, 7)  # read-only
    ph.write1ByteTxRx(p, 2, TORQUE, 0)
    assert ph.write1ByteTxRx(p, 2, 9, 250) == (sdk.COMM_SUCCESS, 0)


def test_unknown_instruction_is_error_2(port):
    p, ph = port
    tx = [0] * 10
    tx[4], tx[5], tx[6], tx[7] = 1, 3, 0, 0x77
    _rx, comm, error = ph.txRxPacket(p, tx)
    assert comm == sdk.COMM_SUCCESS and error == 2


def test_bad_crc_is_ignored(port, server):
    p, ph = port
    packet = bytearray([0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E])  # ping 1
    packet[-1] ^= 0xFF
    before = server.sim.parser.crc_errors
    p.clearPort()
    p.writePort(packet)
    time.sleep(0.05)
    assert p.getBytesAvailable() == 0
    assert server.sim.parser.crc_errors == before + 1
    assert ph.ping(p, 1)[1] == sdk.COMM_SUCCESS     # and the line still works


def test_goal_reached_after_plausible_time_with_moving_flag(port, server):
    p, ph = port
    clock = server.sim.clock                 # simulated seconds (speed x real time)
    ph.write4ByteTxRx(p, 3, 112, 40)     # profile velocity 40 * 0.229 rpm = 55 deg/s
    ph.write4ByteTxRx(p, 3, 108, 28)     # 28 * 214.577 rev/min^2 = 1.67 rev/s^2 = 600 deg/s^2
    ph.write1ByteTxRx(p, 3, TORQUE, 1)
    v = 40 * 0.229 * 360 / 60
    a = 28 * 214.577 * 360 / 3600
    expected_s = 90.0 / v + v / a            # trapezoid (90 deg > v^2/a)
    t_lo = clock()                           # the profile starts between t_lo and t_hi
    assert ph.write4ByteTxRx(p, 3, GOAL, 2048 + 1024) == (sdk.COMM_SUCCESS, 0)
    t_hi = clock()
    samples = []                             # (sim time before, after, moving, position)
    while clock() - t_hi < expected_s + 2.0:
        before = clock()
        moving, c1, _ = ph.read1ByteTxRx(p, 3, MOVING)
        pos, c2, _ = ph.read4ByteTxRx(p, 3, PRESENT)
        if c1 == c2 == sdk.COMM_SUCCESS:
            samples.append((before, clock(), moving, pos))
    arrived = [s for s in samples if not s[2] and s[3] == 3072]
    early = [s for s in samples if s[1] < t_lo + 0.98 * expected_s]
    late = [s for s in samples if s[0] > t_hi + 1.02 * expected_s]
    assert early and late and arrived
    assert all(s[2] == 1 and s[3] < 3072 for s in early)      # moving flag seen, not there
    assert all(s[2] == 0 and s[3] == 3072 for s in late)      # there, and still, on time
    positions = [s[3] for s in samples]
    assert positions == sorted(positions)                     # no overshoot
    assert ph.read4ByteTxRx(p, 3, 128)[0] == 0                # present velocity


def test_sync_write_and_sync_read(port):
    p, ph = port
    for sid in (1, 2, 3):
        ph.write1ByteTxRx(p, sid, TORQUE, 1)
        ph.write4ByteTxRx(p, sid, 112, 0)     # as fast as the motor goes
    sw = sdk.GroupSyncWrite(p, ph.ph, GOAL, 4)
    goals = {1: 2100, 2: 1900, 3: 2500}
    for sid, g in goals.items():
        assert sw.addParam(sid, list(g.to_bytes(4, "little")))
    assert sw.txPacket() == sdk.COMM_SUCCESS
    time.sleep(0.2)
    sr = sdk.GroupSyncRead(p, ph.ph, PRESENT, 4)
    for sid in goals:
        sr.addParam(sid)
    deadline = time.monotonic() + 3
    while True:
        assert _patient(sr.txRxPacket) == sdk.COMM_SUCCESS
        got = {sid: sr.getData(sid, PRESENT, 4) for sid in goals}
        if got == goals or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert got == goals


def test_bulk_read_and_write_and_reg_write_action(port):
    p, ph = port
    bw = sdk.GroupBulkWrite(p, ph.ph)
    bw.addParam(1, 65, 1, [1])                  # LED
    bw.addParam(2, 112, 4, list((40).to_bytes(4, "little")))
    assert bw.txPacket() == sdk.COMM_SUCCESS
    br = sdk.GroupBulkRead(p, ph.ph)
    br.addParam(1, 65, 1)
    br.addParam(2, 112, 4)
    assert _patient(br.txRxPacket) == sdk.COMM_SUCCESS
    assert br.getData(1, 65, 1) == 1 and br.getData(2, 112, 4) == 40
    assert ph.regWriteTxRx(p, 1, 65, 1, [0]) == (sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(p, 1, 69)[0] == 1           # registered instruction pending
    assert ph.read1ByteTxRx(p, 1, 65)[0] == 1           # not applied yet
    ph.action(p, 1)
    time.sleep(0.01)
    assert ph.read1ByteTxRx(p, 1, 65)[0] == 0
    assert ph.read1ByteTxRx(p, 1, 69)[0] == 0


def test_reboot_clears_hardware_error_and_torque(port, server):
    p, ph = port
    ph.write1ByteTxRx(p, 2, TORQUE, 1)
    server.sim.servo(2).set_hardware_error(0x20)            # overload
    _model, comm, error = ph.ping(p, 2)
    assert comm == sdk.COMM_SUCCESS and error & 0x80        # alert bit in every status
    assert ph.read1ByteTxRx(p, 2, HW_ERROR)[0] == 0x20
    assert ph.read1ByteTxRx(p, 2, TORQUE)[0] == 0           # shutdown switched torque off
    assert ph.reboot(p, 2) == (sdk.COMM_SUCCESS, 0x80)
    deadline = time.monotonic() + 2
    while ph.ping(p, 2)[1] != sdk.COMM_SUCCESS:              # silent while booting
        assert time.monotonic() < deadline
    value, comm, error = ph.read1ByteTxRx(p, 2, HW_ERROR)
    assert (value, comm, error) == (0, sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(p, 2, TORQUE)[0] == 0


def test_present_values_are_plausible(port):
    p, ph = port
    volts = ph.read2ByteTxRx(p, 1, 144)[0] / 10
    temp = ph.read1ByteTxRx(p, 1, 146)[0]
    assert 10.0 <= volts <= 12.5                # XL430 at its recommended 11.1 V
    assert 20 <= temp <= 60
    assert math.isfinite(ph.read2ByteTxRx(p, 1, 126)[0])
