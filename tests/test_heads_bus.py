"""DxlBus: control tables, registers in SI units, scan, SDK results -> values or exceptions."""

from __future__ import annotations

import itertools
import math

import pytest
from heads_helpers import sim_bus

from drivers.dynamixel.control_table import MODELS, model_by_name
from drivers.dynamixel.hardware_error import (
    decode_hardware_error,
    encode_hardware_error,
    status_error_text,
)
from drivers.errors import DeviceCommError, DeviceTimeout, LimitError
from mocks.dxlsim import protocol


def test_control_tables_follow_the_emanual():
    assert {m: t.model_name for m, t in MODELS.items()} == {
        1060: "XL430-W250", 1020: "XM430-W350", 1120: "XM540-W270"}
    for t in MODELS.values():
        addr = {r.name: (r.address, r.size) for r in t.registers}
        assert addr["torque_enable"] == (64, 1)
        assert addr["hardware_error_status"] == (70, 1)
        assert addr["profile_acceleration"] == (108, 4)
        assert addr["profile_velocity"] == (112, 4)
        assert addr["goal_position"] == (116, 4)
        assert addr["moving"] == (122, 1)
        assert addr["present_velocity"] == (128, 4)
        assert addr["present_position"] == (132, 4)
        assert addr["present_input_voltage"] == (144, 2)
        assert t["return_delay_time"].eeprom and not t["goal_position"].eeprom
        assert t["present_velocity"].signed and not t["profile_velocity"].signed
        # registers never overlap
        spans = sorted((r.address, r.address + r.size) for r in t.registers)
        assert all(a[1] <= b[0] for a, b in itertools.pairwise(spans))
    assert "present_load" in model_by_name("xl430") and "goal_current" not in MODELS[1060]
    assert model_by_name("XM430-W350")["current_limit"].default == 1193
    assert model_by_name("xm540")["current_limit"].default == 2047
    assert model_by_name("xm540")["velocity_limit"].default == 128
    with pytest.raises(KeyError, match="known"):
        model_by_name("ax12")


def test_hardware_error_bits_by_name():
    assert decode_hardware_error(0x20) == ("overload",)
    assert decode_hardware_error(0x01 | 0x04 | 0x08 | 0x10) == (
        "input voltage", "overheating", "motor encoder", "electrical shock")
    assert encode_hardware_error("overload") == 0x20
    assert encode_hardware_error(["electrical_shock", "input voltage"]) == 0x11
    assert status_error_text(0x86) == "data limit error, hardware error alert"
    with pytest.raises(KeyError):
        encode_hardware_error("gremlins")


def test_crc_matches_the_emanual_example():
    # e-manual, Protocol 2.0 "Ping" example: FF FF FD 00 01 03 00 01 19 4E
    assert protocol.packet(1, b"\x01") == bytes.fromhex("FFFFFD0001030001194E")


def test_registers_in_si_units():
    with sim_bus("1", speed=20) as (bus, sim):
        assert bus.read(1, "present_position") == pytest.approx(0.0)
        assert bus.read(1, "return_delay_time") == pytest.approx(500e-6)
        assert 10.5 < bus.read(1, "present_input_voltage") < 11.5
        bus.write(1, "profile_velocity", math.radians(90))
        raw = bus.read_raw(1, "profile_velocity")
        assert raw == round(math.radians(90) / (0.229 * 2 * math.pi / 60))     # 66 (0.229 rpm)
        assert bus.read(1, "profile_velocity") == pytest.approx(math.radians(90), rel=0.01)
        bus.write(1, "homing_offset", -math.radians(10))
        assert bus.read_raw(1, "homing_offset") == -114
        with pytest.raises(LimitError, match="read-only"):
            bus.write(1, "present_position", 0.0)
        with pytest.raises(LimitError, match="outside"):
            bus.write_raw(1, "profile_velocity", 40000)
        assert sim.servo(1).mem[112] == 66                 # refused values were not sent


def test_servo_errors_become_exceptions():
    with sim_bus("1,2", speed=20) as (bus, _sim):
        bus.write_raw(1, "max_position_limit", 3000)
        bus.write_raw(1, "torque_enable", 1)
        with pytest.raises(LimitError, match=r"servo 1.*goal_position.*exceeds the limit"):
            bus.write_raw(1, "goal_position", 3500)                 # error 6 from the servo
        with pytest.raises(DeviceCommError, match="writable only with torque off"):
            bus.write_raw(1, "max_position_limit", 3100)            # error 7 from the servo
        with pytest.raises(DeviceTimeout, match=r"servo 7.*no reply after 4 tries"):
            bus.ping(7)
        assert bus.stats.retries == 3


def test_scan_finds_servos_at_their_baud_rate():
    with sim_bus("3,5", model="xm430", baud=1000000) as (bus, _sim):
        found = bus.scan([57600, 1000000])
        assert list(found) == [1000000]
        assert [(s.id, s.model, s.model_name) for s in found[1000000]] == [
            (3, 1020, "XM430-W350"), (5, 1020, "XM430-W350")]


def test_scan_pings_ids_when_broadcast_gets_nothing(monkeypatch):
    with sim_bus("3,5") as (bus, _sim):
        monkeypatch.setattr(bus, "broadcast_ping", lambda: [])   # e.g. a bridge that drops it
        found = bus.scan([57600], ids=range(2, 7))
        assert [s.id for s in found[57600]] == [3, 5]


def test_sync_read_and_write_are_one_packet_each():
    with sim_bus("1,2,3,4", speed=20) as (bus, sim):
        for sid in (1, 2, 3, 4):
            bus.write_raw(sid, "torque_enable", 1)
        before = len(sim.log)
        bus.sync_write("goal_position", {1: 0.1, 2: 0.2, 3: -0.1, 4: -0.2})
        values = bus.sync_read([1, 2, 3, 4], ["moving", "present_position"])
        assert [e[0] for e in sim.log[before:]] == [0x83, 0x82]
        assert set(values) == {1, 2, 3, 4} and set(values[1]) == {"moving", "present_position"}
        for sid, goal in {1: 0.1, 2: 0.2, 3: -0.1, 4: -0.2}.items():
            assert sim.servo(sid)._p_end == round(goal / (2 * math.pi / 4096)) + 2048


def test_ftdi_latency_warning_names_the_fix(tmp_path, caplog):
    from drivers.dynamixel.latency import check_latency, latency_timer_ms

    (tmp_path / "ttyUSB7").mkdir()
    (tmp_path / "ttyUSB7" / "latency_timer").write_text("16\n")
    assert latency_timer_ms("/dev/ttyUSB7", tmp_path) == 16
    msg = check_latency("/dev/ttyUSB7", tmp_path)
    assert "latency timer is 16 ms" in msg
    assert f"echo 1 | sudo tee {tmp_path}/ttyUSB7/latency_timer" in msg
    assert any("latency timer" in r.message for r in caplog.records)
    (tmp_path / "ttyUSB7" / "latency_timer").write_text("1\n")
    assert check_latency("/dev/ttyUSB7", tmp_path) is None
    assert latency_timer_ms("/dev/pts/3", tmp_path) is None        # a pty has none


def test_status_return_level_in_the_simulator():
    import dynamixel_sdk as sdk

    with sim_bus("1") as (bus, sim):
        bus.write_raw(1, "status_return_level", 1)
        assert bus.read_raw(1, "status_return_level") == 1      # reads still answered
        comm, _ = bus.ph.write1ByteTxRx(bus.port, 1, 65, 1)      # writes no longer
        assert comm == sdk.COMM_RX_TIMEOUT and sim.servo(1).mem[65] == 1
        sim.servo(1).mem[68] = 0
        assert bus.ph.readTxRx(bus.port, 1, 65, 1)[1] == sdk.COMM_RX_TIMEOUT
        assert bus.ping(1).model == 1060                         # ping always answers
