"""Fixtures for the heads tests: simulated buses (in-process and on a pty), the CLI sim-bus."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from urllib.parse import urlencode

import dynamixel_sdk as sdk
import pytest

from drivers.registry import open_device
from mocks.dxlsim import registry

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def unique(prefix: str = "t") -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def sim_url(ids: str = "1,2", **params: object) -> tuple[str, str]:
    """A dxlsim:// URL for fresh servos; returns (url, bus name)."""
    name = str(params.pop("name", unique()))
    query = {"ids": ids, "name": name, **{k: str(v) for k, v in params.items()}}
    return "dxlsim://?" + urlencode(query, safe=",:@;"), name


@contextlib.contextmanager
def sim_bus(ids: str = "1,2", **params: object):
    """(DxlBus over the in-process simulated port, SimBus) for fresh servos."""
    url, name = sim_url(ids, **params)
    bus = open_device("buses", url)
    try:
        yield bus, registry.get_bus(name)
    finally:
        bus.close()
        registry.remove_bus(name)


@contextlib.contextmanager
def pty_server(ids: str = "1,2", **params: object):
    """A PtyServer serving fresh simulated servos from a thread; yields the server."""
    url, name = sim_url(ids, **params)
    server = open_device("simulators", url)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    # the stock SDK busy-polls the port holding the GIL; switch often so the server thread
    # (same process) gets to answer
    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0002)
    thread.start()
    try:
        yield server
    finally:
        sys.setswitchinterval(interval)
        server.close()
        thread.join(timeout=2)
        registry.remove_bus(name)


class Patient:
    """The stock PacketHandler, repeating a call that got no status packet at all.

    The machine running the tests is shared and loaded: a reply can miss the SDK's 34 ms window
    for scheduling reasons alone. A missing reply is never what these tests check (except where
    they call the handler directly), so up to 5 tries are allowed; wrong replies still fail.
    """

    def __init__(self, ph: object) -> None:
        self.ph = ph

    def __getattr__(self, name: str):
        f = getattr(self.ph, name)
        if not callable(f):
            return f
        first = name.startswith(("write", "reg", "reboot", "action", "factory"))

        def call(*args):
            for _ in range(5):
                r = f(*args)
                if not isinstance(r, int | tuple):
                    return r
                comm = r if isinstance(r, int) else (r[0] if first else r[1])
                if comm != sdk.COMM_RX_TIMEOUT:
                    return r
                time.sleep(0.1)          # let a late reply arrive, then drop it: the SDK
                args[0].clearPort()      # would take it as the answer to the next request
            return r
        return call


@contextlib.contextmanager
def sdk_port(path: str, baud: int = 57600) -> Iterator[tuple[sdk.PortHandler, object]]:
    """The stock SDK PortHandler + (patient) PacketHandler(2.0) opened on ``path``."""
    port = sdk.PortHandler(path)
    assert port.openPort() and port.setBaudRate(baud)
    try:
        yield port, Patient(sdk.PacketHandler(2.0))
    finally:
        port.closePort()


@contextlib.contextmanager
def cli_sim_bus(*args: str) -> Iterator[str]:
    """``rig sim-bus ARGS`` in a subprocess; yields the pty path from its first stdout line."""
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "sim-bus", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        line = proc.stdout.readline().strip()
        assert line, proc.stderr.read()
        deadline = time.monotonic() + 5
        while not os.path.exists(line) and time.monotonic() < deadline:
            time.sleep(0.01)
        yield line
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def read_raw(path: str, sid: int, address: int, size: int, baud: int = 57600) -> int:
    """One register read through the stock SDK (a second client checking the servo state)."""
    with sdk_port(path, baud) as (port, ph):
        for _ in range(5):
            data, comm, _ = ph.readTxRx(port, sid, address, size)
            if comm == sdk.COMM_SUCCESS and len(data) == size:   # not a stale late reply
                return int.from_bytes(bytes(data), "little", signed=size == 4)
    raise AssertionError(f"servo {sid} did not answer a read of {address}")


def hardware_port() -> str:
    port = os.environ.get("RIG_TEST_DXL_PORT")
    if not port:
        pytest.skip("set RIG_TEST_DXL_PORT (e.g. /dev/ttyUSB0) to test a real bus")
    return port
