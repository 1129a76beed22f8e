"""Every fault the driver handles, injected in the simulator; each test ends in a safe state
(torque off on every servo)."""

from __future__ import annotations

import math
import threading
import time

import pytest
from heads_helpers import pty_server, sim_bus

from drivers.dynamixel.head import PanTiltHead
from drivers.dynamixel.port import open_bus
from drivers.errors import DeviceCommError, DeviceTimeout, HardwareFault
from drivers.head_config import HeadConfig

D = math.radians


def _head(bus) -> PanTiltHead:
    return PanTiltHead(bus, HeadConfig("h", "dxlsim://", 1, 2, move_timeout_s=5.0))


def _safe(sim) -> None:
    assert [s.torque for s in sim.servos] == [False] * len(sim.servos)


def test_dropped_replies_are_retried():
    with sim_bus("1,2", speed=20, drop=0.15, seed=1) as (bus, sim):
        h = _head(bus)
        pan, _tilt = h.move_to(D(20), D(-10))
        assert math.degrees(pan) == pytest.approx(20, abs=0.1)
        assert bus.stats.retries > 0
        h.torque(False)
        _safe(sim)


def test_no_replies_at_all_times_out_and_torque_goes_off():
    with sim_bus("1,2", speed=20) as (bus, sim):
        h = _head(bus)
        h.prepare()
        sim.faults.drop = 1.0                  # the servos still hear, nobody answers
        with pytest.raises(DeviceTimeout, match=r"servo 1 register min_position_limit: "
                                                r"no reply after 4 tries"):
            h.move_to(D(20), D(-10))
        _safe(sim)                             # the abort path's writes were heard
        sim.faults.drop = 0.0
        h.prepare()
        h.limits_rad()
        sim.faults.drop = 1.0
        with pytest.raises(DeviceTimeout, match=r"servos 1,2 register moving,present_position"
                                                r": no reply after 4 tries"):
            h.move_to(D(20), D(-10))
        _safe(sim)


def test_corrupt_replies_are_retried():
    with sim_bus("1,2", speed=20, corrupt=0.15, seed=2) as (bus, sim):
        h = _head(bus)
        pan, _ = h.move_to(D(-25), D(5))
        assert math.degrees(pan) == pytest.approx(-25, abs=0.1)
        assert bus.stats.retries > 0
        h.torque(False)
        _safe(sim)


def test_always_corrupt_replies_fail_with_comm_error():
    with sim_bus("1,2", speed=20) as (bus, sim):
        h = _head(bus)
        h.prepare()
        h.limits_rad()
        sim.faults.corrupt = 1.0
        with pytest.raises(DeviceCommError, match="failed after 4 tries"):
            h.move_to(D(20), D(-10))
        _safe(sim)


def test_hardware_error_during_a_move_is_reported_by_name():
    with sim_bus("1,2", speed=5, hwerr="2:overload@1") as (bus, sim):
        h = _head(bus)
        with pytest.raises(HardwareFault, match=r"^servo 2: overload") as exc:
            h.move_to(D(40), D(20))
        assert exc.value.faults == ("overload",) and exc.value.exit_code == 1
        _safe(sim)
        # recovery only when asked: reboot clears the error, torque back on
        bus.recover(2)
        assert bus.hardware_error(2) == () and sim.servo(2).torque
        h.torque(False)
        _pan, tilt = h.move_to(D(40), D(20))
        assert math.degrees(tilt) == pytest.approx(20, abs=0.1)
        h.torque(False)
        _safe(sim)


def test_hardware_error_without_alert_bit_is_found_quickly():
    """A firmware that sets register 70 but not the status alert bit: the head stops short,
    the driver reads register 70 instead of waiting for the move timeout."""
    with sim_bus("1,2", speed=5, hwerr="2:overload@1", alert=0) as (bus, sim):
        h = _head(bus)
        t0 = time.monotonic()
        with pytest.raises(HardwareFault, match=r"^servo 2: overload"):
            h.move_to(D(40), D(20))
        assert time.monotonic() - t0 < h.config.move_timeout_s / 2
        _safe(sim)


@pytest.mark.parametrize("fault, names", [("2:overheating", ("overheating",)),
                                          ("1:input_voltage+electrical_shock",
                                           ("input voltage", "electrical shock"))])
def test_hardware_error_before_a_move(fault, names):
    with sim_bus("1,2", speed=20, hwerr=fault) as (bus, sim):
        h = _head(bus)
        with pytest.raises(HardwareFault) as exc:
            h.move_to(D(10), D(10))
        assert exc.value.faults == names
        assert str(exc.value).startswith(f"servo {fault[0]}: {', '.join(names)}")
        _safe(sim)


def test_port_vanishing_and_coming_back_in_process():
    with sim_bus("1,2", speed=5, vanish="12:0.3") as (bus, sim):
        h = _head(bus)
        pan, _ = h.move_to(D(30), D(0))
        assert bus.stats.reopens == 1
        assert math.degrees(pan) == pytest.approx(30, abs=0.1)
        h.torque(False)
        _safe(sim)


def test_port_vanishing_for_good():
    with sim_bus("1,2", speed=5, vanish="12:0", reopen_s=0.3) as (bus, sim):
        h = _head(bus)
        with pytest.raises(DeviceCommError, match="port vanished and did not come back"):
            h.move_to(D(30), D(0))
        sim.restore()                           # plugged back in: make it safe
        h.torque(False)
        _safe(sim)


def test_port_vanishing_on_a_real_pty():
    with pty_server("1,2", speed=5, vanish="14:0.4") as server:
        assert server.path != server.slave_path          # a symlink that follows the pty
        bus = open_bus(f"dxl://{server.path}?latency_ms=4&reopen_s=5")
        try:
            h = _head(bus)
            pan, _ = h.move_to(D(-30), D(0))
            assert math.degrees(pan) == pytest.approx(-30, abs=0.1)
            assert bus.stats.reopens >= 1
            h.torque(False)
        finally:
            bus.close()
        _safe(server.sim)


def test_byte_timing_follows_the_baud_rate():
    elapsed = {}
    for timing in (1, 0):
        with sim_bus("1,2", baud=57600, timing=timing) as (bus, _sim):
            bus.sync_read([1, 2], ["present_position"])     # warm up (pings for the tables)
            t0 = time.monotonic()
            bus.sync_read([1, 2], ["present_position"])
            elapsed[timing] = time.monotonic() - t0
    wire_s = (16 + 2 * 15) * 10 / 57600 + 2 * 500e-6       # bytes + two return delays
    assert elapsed[1] >= 0.95 * wire_s
    assert elapsed[0] < elapsed[1]


def test_bus_is_thread_compatible_with_the_world_reader():
    """The simulated world reads present positions while the driver moves the head."""
    from mocks.dxlsim.registry import get_bus

    with sim_bus("1,2", speed=5) as (bus, sim):
        seen = []
        stop = threading.Event()

        def world():
            while not stop.is_set():
                seen.append(get_bus(sim.name).servo(1).present_position_rad())
                time.sleep(0.005)
        t = threading.Thread(target=world)
        t.start()
        h = _head(bus)
        h.move_to(D(45), 0.0)
        stop.set()
        t.join()
        h.torque(False)
        assert seen[0] == pytest.approx(0.0) and max(seen) == pytest.approx(D(45), abs=D(0.1))
        assert seen == sorted(seen)
        _safe(sim)


def test_termios_error_from_a_vanished_port_is_handled(monkeypatch):
    """pyserial's reset_input_buffer lets termios.error (not an OSError) escape on a dead fd."""
    import termios

    with sim_bus("1,2") as (bus, sim):
        real = bus.port.clearPort
        calls = {"n": 0}

        def dead_once():
            calls["n"] += 1
            if calls["n"] == 1:
                raise termios.error(5, "Input/output error")
            return real()
        monkeypatch.setattr(bus.port, "clearPort", dead_once)
        assert bus.ping(1).model == 1060
        assert bus.stats.reopens == 1
        _safe(sim)
