"""Each dynamixel-sdk behaviour we work around (drivers/dynamixel/sdk_fixes.py), shown on the
stock SDK and fixed in ours."""

from __future__ import annotations

import time

import dynamixel_sdk as sdk
import pytest
import serial
from heads_helpers import pty_server, sim_bus

from drivers.dynamixel import sdk_fixes
from mocks.dxlsim.protocol import Parser
from mocks.dxlsim.sim_port import SimPortHandler

STUFF_ME = [0xFF, 0xFF, 0xFD, 0xFD]   # goal PWM -1, goal current -515 on an XM430 (address 100)


class _Capture:
    is_using = False

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def clearPort(self):
        pass

    def writePort(self, packet):
        self.sent.append(bytes(packet))
        return len(packet)


@pytest.mark.parametrize("handler, ok", [(sdk.PacketHandler(2.0), False),
                                         (sdk_fixes.PacketHandler(), True)])
def test_transmit_byte_stuffing(handler, ok):
    port = _Capture()
    handler.writeTxOnly(port, 1, 100, 4, list(STUFF_ME))
    (inst,) = Parser().feed(port.sent[0])          # an e-manual receiver: un-stuffs
    assert (inst.params[2:] == bytes(STUFF_ME)) is ok, port.sent[0].hex(" ")


def test_stuffed_write_reaches_the_servo_intact():
    with sim_bus("1", model="xm430") as (bus, sim):
        bus.write_raw(1, "goal_pwm", -1)
        bus.write_raw(1, "goal_current", -515)
        assert bus.read_raw(1, "goal_pwm") == -1 and bus.read_raw(1, "goal_current") == -515
        # one 4-byte write with FF FF FD FD in its parameters, through our handler ...
        comm, err = bus.ph.writeTxRx(bus.port, 1, 100, 4, list(STUFF_ME))
        assert (comm, err) == (sdk.COMM_SUCCESS, 0)
        assert bytes(sim.servo(1).mem[100:104]) == bytes(STUFF_ME)
        # ... and through the stock one: the servo un-stuffs and gets 3 bytes, not 4
        sim.servo(1).mem[100:104] = b"\0\0\0\0"
        sdk.PacketHandler(2.0).writeTxRx(bus.port, 1, 100, 4, list(STUFF_ME))
        assert bytes(sim.servo(1).mem[100:104]) != bytes(STUFF_ME)


def test_packet_timeout_uses_the_real_latency():
    stock = sdk.PortHandler("/dev/null")
    ours = sdk_fixes.PortHandler("/dev/null", latency_ms=1.0)
    for p in (stock, ours):
        p.tx_time_per_byte = 10.0 * 1000 / 1_000_000
        p.setPacketTimeout(11)
    assert stock.packet_timeout == pytest.approx(0.11 + 2 * 16 + 2)    # 34 ms whatever the port
    # ours: the real latency, plus the instruction's own bytes and the maximum return delay
    assert ours.packet_timeout == pytest.approx(0.01 * (11 + 14) + 0.508 + 2 * 1 + 2)


def test_sync_read_timeout_covers_instruction_and_return_delays():
    port = sdk_fixes.PortHandler("/dev/null", latency_ms=1.0)
    port.tx_time_per_byte = 10.0 * 1000 / 57600
    n, length = 8, 14                           # 8 servos: moving .. present position
    wire_ms = (14 + n + n * (11 + length)) * port.tx_time_per_byte + n * 0.5
    port.setPacketTimeout((11 + length) * n)     # what syncReadTx asks for
    sdk_formula = port.packet_timeout - 14 * port.tx_time_per_byte - 0.508
    assert sdk_formula < wire_ms                 # would time out on every cycle
    assert sdk_fixes.sync_read_timeout_ms(port, n, length, 1.0) > wire_ms


def test_packet_timeout_ignores_wall_clock_steps(monkeypatch):
    stock = sdk.PortHandler("/dev/null")
    ours = sdk_fixes.PortHandler("/dev/null", latency_ms=1.0)
    for p in (stock, ours):
        p.setPacketTimeout(11)
    real = time.time
    monkeypatch.setattr(time, "time", lambda: real() + 3600.0)       # NTP steps the clock
    assert stock.isPacketTimeout()          # a spurious timeout
    assert not ours.isPacketTimeout()


def test_reads_block_instead_of_spinning():
    with pty_server("1") as server:
        results = {}
        for name, port in (("stock", sdk.PortHandler(server.path)),
                           ("ours", sdk_fixes.PortHandler(server.path))):
            assert port.openPort()
            port.setPacketTimeoutMillis(300)
            cpu0, wall0 = time.process_time(), time.monotonic()
            while not port.isPacketTimeout():       # how the SDK waits for a status packet
                port.readPort(11)
            results[name] = (time.process_time() - cpu0) / (time.monotonic() - wall0)
            port.closePort()
    assert results["ours"] < 0.3, results
    assert results["ours"] < results["stock"], results


def test_signed_registers_decode_negative():
    with sim_bus("1") as (bus, _sim):
        bus.write_raw(1, "homing_offset", -100)
        raw, comm, _ = sdk.PacketHandler(2.0).read4ByteTxRx(bus.port, 1, 20)
        assert comm == sdk.COMM_SUCCESS and raw == 2**32 - 100       # stock: unsigned
        assert bus.read_raw(1, "homing_offset") == -100


def test_busy_flag_after_an_exception_is_cleared():
    with sim_bus("1,2") as (bus, sim):
        port = SimPortHandler(sim)
        assert port.openPort() and port.setBaudRate(57600)
        ph = sdk.PacketHandler(2.0)
        sim.vanish(0.2)
        with pytest.raises(serial.SerialException):
            ph.ping(port, 1)
        sim.restore()
        port.openPort()
        assert ph.ping(port, 1)[1] == sdk.COMM_PORT_BUSY        # stock: stuck for good
        sdk_fixes.release(port)
        assert ph.ping(port, 1)[1] == sdk.COMM_SUCCESS
        # our bus does it by itself
        sim.vanish(0.2)
        assert bus.ping(1).model == 1060
        assert bus.stats.reopens == 1


def test_a_late_reply_is_not_taken_as_the_answer(monkeypatch):
    with sim_bus("1") as (bus, _):
        # a status packet that arrives just after the SDK flushed the input (as a late reply
        # to a request that timed out does): flushing never catches it
        monkeypatch.setattr(bus.port, "clearPort", lambda: None)
        stock = sdk.PacketHandler(2.0)
        stock.readTx(bus.port, 1, 65, 1)        # a read whose reply nobody waited for
        sdk_fixes.release(bus.port)
        with pytest.raises(IndexError):          # stock: takes the 1-byte reply for 4 bytes
            stock.read4ByteTxRx(bus.port, 1, 132)
        sdk_fixes.release(bus.port)
        time.sleep(0.05)
        while bus.port.readPort(100):            # drop what is left
            pass
        stock.readTx(bus.port, 1, 65, 1)
        sdk_fixes.release(bus.port)
        assert bus.read_raw(1, "present_position") == 0 + 2048   # ours: checked, retried
        assert bus.stats.retries >= 1
