"""PanTiltHead / move_heads on the in-process simulated bus."""

from __future__ import annotations

import math
import time
import types

import pytest
from heads_helpers import sim_bus

from drivers.dynamixel import head as head_mod
from drivers.dynamixel.head import PanTiltHead, move_heads
from drivers.errors import DeviceTimeout, LimitError
from drivers.head_config import HeadConfig, JointConfig

D = math.radians
TICK_DEG = 360 / 4096


def _head(bus, pan_id=1, tilt_id=2, **kw) -> PanTiltHead:
    return PanTiltHead(bus, HeadConfig(f"h{pan_id}", "dxlsim://", pan_id, tilt_id, **kw))


def _goal(sim, sid) -> int:
    return int.from_bytes(sim.servo(sid).mem[116:120], "little", signed=True)


def test_move_default_convention_reaches_goal_ticks():
    with sim_bus("1,2", speed=20) as (bus, sim):
        h = _head(bus)
        pan, tilt = h.move_to(D(30), D(-15))
        assert (_goal(sim, 1), _goal(sim, 2)) == (2389, 1877)
        assert math.degrees(pan) == pytest.approx(30, abs=TICK_DEG)
        assert math.degrees(tilt) == pytest.approx(-15, abs=TICK_DEG)
        assert h.angles() == (pan, tilt)
        # the world helper sees the same angles in-process
        assert sim.servo(1).present_position_rad() == pytest.approx(pan, abs=1e-9)
        h.torque(False)
        assert not sim.servo(1).torque and not sim.servo(2).torque


def test_offset_and_direction():
    cfg = dict(pan=JointConfig(offset_deg=10.0, direction=-1),
               tilt=JointConfig(offset_deg=-5.0, direction=1))
    with sim_bus("1,2", speed=20) as (bus, sim):
        h = _head(bus, **cfg)
        pan, tilt = h.move_to(D(30), D(20))
        # servo_rad = direction * (joint - offset): pan -20 deg, tilt +25 deg
        assert _goal(sim, 1) == round(-20 / TICK_DEG) + 2048
        assert _goal(sim, 2) == round(25 / TICK_DEG) + 2048
        assert math.degrees(pan) == pytest.approx(30, abs=TICK_DEG)
        assert math.degrees(tilt) == pytest.approx(20, abs=TICK_DEG)
        h.torque(False)


@pytest.mark.parametrize("pan_deg, tilt_deg, where", [
    (50.0, 0.0, "pan 50.00 deg outside the limits -45.00..45.00"),     # config limit
    (0.0, -40.0, "tilt -40.00 deg outside"),                          # servo register limit
    (float("nan"), 0.0, "pan nan deg"),
])
def test_out_of_limits_refused_before_anything_is_written(pan_deg, tilt_deg, where):
    with sim_bus("1,2", speed=20) as (bus, sim):
        sim.servo(2).mem[52:56] = (2048 - 300).to_bytes(4, "little")   # min limit -26.4 deg
        h = _head(bus, pan=JointConfig(min_deg=-45, max_deg=45))
        with pytest.raises(LimitError, match=where) as exc:
            h.move_to(D(pan_deg), D(tilt_deg))
        assert exc.value.exit_code == 2 and "nothing was written" in str(exc.value)
        assert sim.writes() == []
        assert not sim.servo(1).torque and _goal(sim, 1) == 2048


def test_direction_flips_servo_limits():
    with sim_bus("1,2", speed=20) as (bus, sim):
        sim.servo(1).mem[48:52] = (2048 + 500).to_bytes(4, "little")   # servo max +43.9 deg
        h = _head(bus, pan=JointConfig(direction=-1))
        lo, hi = h.limits_rad()["pan"]
        assert math.degrees(lo) == pytest.approx(-500 * TICK_DEG)
        assert math.degrees(hi) == pytest.approx(180.0)
        with pytest.raises(LimitError):
            h.move_to(D(-50), 0.0)


def test_many_heads_move_in_one_sync_write():
    with sim_bus("1,2,3,4,5,6,7,8", speed=20) as (bus, sim):
        heads = [_head(bus, 2 * k + 1, 2 * k + 2) for k in range(4)]
        for h in heads:
            h.prepare()
            h.limits_rad()          # position-limit registers: read once per head
        before = len(sim.log)
        targets = [(h, D(10 * k), D(-5 * k)) for k, h in enumerate(heads)]
        result = move_heads(targets)
        sent = [e[0] for e in sim.log[before:]]
        assert sent.count(0x83) == 1                     # one Sync Write for all 8 goals
        assert set(sent) == {0x83, 0x82}                 # then only Sync Reads
        for (_, p, t), (mp, mt) in zip(targets, result):
            assert mp == pytest.approx(p, abs=D(0.5)) and mt == pytest.approx(t, abs=D(0.5))
        for h in heads:
            h.torque(False)


def test_one_head_out_of_limits_refuses_the_whole_move():
    with sim_bus("1,2,3,4", speed=20) as (bus, sim):
        a, b = _head(bus, 1, 2), _head(bus, 3, 4, tilt=JointConfig(max_deg=10))
        with pytest.raises(LimitError, match=r"head h3: tilt 20\.00"):
            move_heads([(a, D(5), D(5)), (b, D(5), D(20))])
        assert sim.writes() == []


def test_timeout_when_not_arriving_then_torque_off():
    with sim_bus("1,2", speed=1) as (bus, sim):
        h = _head(bus, profile_velocity_deg_s=5.0, move_timeout_s=0.3)
        with pytest.raises(DeviceTimeout, match=r"head h1: not at the goal after 0.3 s"):
            h.move_to(D(90), 0.0)
        assert not sim.servo(1).torque and not sim.servo(2).torque


@pytest.mark.parametrize("torque_off", [True, False])
def test_ctrl_c_during_move(monkeypatch, torque_off):
    with sim_bus("1,2", speed=1) as (bus, sim):
        h = _head(bus, profile_velocity_deg_s=20.0, torque_off_on_abort=torque_off)
        calls = {"n": 0}

        def interrupt(s):          # Ctrl-C arrives during the third poll pause
            calls["n"] += 1
            if calls["n"] == 3:
                raise KeyboardInterrupt
            time.sleep(s)
        monkeypatch.setattr(head_mod, "time", types.SimpleNamespace(
            monotonic=time.monotonic, sleep=interrupt))
        with pytest.raises(KeyboardInterrupt):
            h.move_to(D(60), D(10))
        assert sim.servo(1).torque is (not torque_off)
        assert sim.servo(2).torque is (not torque_off)
        monkeypatch.undo()
        h.torque(False)


def test_lost_goal_packet_is_resent():
    with sim_bus("1,2", speed=20) as (bus, _sim):
        h = _head(bus)
        h.prepare()
        real = bus.sync_write
        calls = {"n": 0}

        def lossy(name, values, raw=False):
            calls["n"] += 1
            if calls["n"] == 1:
                return None       # the broadcast packet never reached the servos
            return real(name, values, raw=raw)
        bus.sync_write = lossy
        pan, _tilt = h.move_to(D(20), D(5))
        assert calls["n"] == 2 and math.degrees(pan) == pytest.approx(20, abs=TICK_DEG)
        h.torque(False)


def test_status_report():
    with sim_bus("1,2", speed=20) as (bus, _sim):
        h = _head(bus)
        h.move_to(D(10), D(0))
        s = h.status()
        assert s["pan"]["deg"] == pytest.approx(10, abs=TICK_DEG) and s["pan"]["torque"]
        assert s["tilt"]["hardware_error"] == [] and 10 < s["tilt"]["voltage_v"] < 12
        h.torque(False)


def test_open_heads_shares_one_bus_per_url():
    from heads_helpers import sim_url

    from drivers.dynamixel.head import open_heads
    from mocks.dxlsim import registry

    url, name = sim_url("1,2,3,4", speed=20)
    heads = open_heads([HeadConfig("a", url, 1, 2), HeadConfig("b", url, 3, 4)])
    try:
        assert heads["a"].bus is heads["b"].bus
        result = move_heads([(heads["a"], D(10), 0.0), (heads["b"], D(-10), 0.0)])
        assert math.degrees(result[1][0]) == pytest.approx(-10, abs=TICK_DEG)
        for h in heads.values():
            h.torque(False)
        assert not any(s.torque for s in registry.get_bus(name).servos)
    finally:
        heads["a"].bus.close()
        registry.remove_bus(name)


def test_a_servo_not_in_position_mode_is_refused():
    from drivers.errors import DeviceError

    with sim_bus("1,2", speed=20) as (bus, sim):
        sim.servo(2).mem[11] = 1                      # velocity control mode
        with pytest.raises(DeviceError, match=r"servo 2 register operating_mode: operating "
                                              r"mode 1, a head needs position control"):
            _head(bus).move_to(D(10), 0.0)
        assert not sim.servo(1).torque and not sim.servo(2).torque
