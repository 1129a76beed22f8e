"""``dxlsim://`` in the bus registry: a DxlBus over the in-process simulated port.

``dxlsim://?ids=1,2,3,4&model=xl430&name=NAME&speed=10&baud=57600`` plus fault parameters
(``drop``, ``corrupt``, ``hwerr``, ``vanish``, ``timing``, ``seed``, ``return_delay_us``), see
docs/heads.md. The servos live in :mod:`mocks.dxlsim.registry` under ``name``.
"""

from __future__ import annotations

from drivers.dynamixel.bus import DxlBus
from drivers.errors import UsageError
from drivers.registry import DeviceUrl
from mocks.dxlsim.registry import create_bus
from mocks.dxlsim.sim_port import SimPortHandler
from mocks.dxlsim.simbus import Faults, SimBus

__all__ = ["SIM_KEYS", "bus_from_url", "open_url"]

SIM_KEYS = {"ids", "model", "name", "speed", "baud", "drop", "corrupt", "hwerr", "vanish",
            "timing", "seed", "return_delay_us", "alert"}
BUS_KEYS = {"retries", "latency_ms", "reopen_s"}


def _ids(text: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"ids={text!r}: expected servo ids like 1,2,3,4") from None
    if not ids or any(not 0 <= i <= 252 for i in ids) or len(set(ids)) != len(ids):
        raise UsageError(f"ids={text!r}: expected distinct servo ids in 0..252")
    return ids


def _flag(text: str) -> bool:
    return text.strip().lower() not in ("0", "false", "no", "off")


def bus_from_url(url: DeviceUrl) -> SimBus:
    """The simulated servos a ``dxlsim://`` URL names (created on first use)."""
    url.check_keys(SIM_KEYS | BUS_KEYS)
    try:
        faults = Faults(
            drop=url.get("drop", 0.0, float), corrupt=url.get("corrupt", 0.0, float),
            timing=url.get("timing", True, _flag),
            hwerr=Faults.parse_hwerr(url.get("hwerr", "")),
            vanish=Faults.parse_vanish(url.query["vanish"]) if "vanish" in url.query else None,
            seed=url.get("seed", 0, int), alert=url.get("alert", True, _flag))
    except (KeyError, ValueError) as exc:
        raise UsageError(f"bad fault parameter: {exc}", where=url.raw) from None
    rd = url.get("return_delay_us", None, float)
    try:
        return create_bus(url.get("name", "default"), _ids(url.get("ids", "1,2")),
                          url.get("model", "xl430"), baud=url.get("baud", 57600, int),
                          speed=url.get("speed", 1.0, float), faults=faults,
                          return_delay_s=None if rd is None else rd * 1e-6)
    except KeyError as exc:
        raise UsageError(str(exc.args[0]), where=url.raw) from None


def open_url(url: DeviceUrl) -> DxlBus:
    """Open a DxlBus on the simulated bus (opened and ready)."""
    sim = bus_from_url(url)
    port = SimPortHandler(sim, latency_ms=url.get("latency_ms", 2.0, float))
    baud = url.get("baud", 57600, int)
    return DxlBus(port, url=url.raw, baud=baud, retries=url.get("retries", 3, int),
                  reopen_s=url.get("reopen_s", 2.0, float)).open()
