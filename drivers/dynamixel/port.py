"""``dxl://`` in the bus registry: ``dxl:///dev/ttyUSB0?baud=1000000&retries=3&latency_ms=1``.

:func:`open_bus` also takes a plain device path (``/dev/ttyUSB0``, ``/dev/pts/5``), as the
``--port`` option of ``rig heads`` does.
"""

from __future__ import annotations

from urllib.parse import parse_qsl, urlencode

from drivers.dynamixel import sdk_fixes
from drivers.dynamixel.bus import DxlBus
from drivers.dynamixel.latency import check_latency, latency_timer_ms
from drivers.errors import UsageError
from drivers.registry import DeviceUrl, open_device

__all__ = ["DEFAULT_BAUD", "open_bus", "open_url", "port_url"]

DEFAULT_BAUD = 57600      # the X series' factory setting
# Without a known latency timer (pty, CDC-ACM adapters) keep the SDK's conservative 16 ms.
UNKNOWN_LATENCY_MS = 16.0


def open_url(url: DeviceUrl) -> DxlBus:
    """Open the serial port ``url.path`` as a DxlBus (warns about a slow FTDI latency timer)."""
    url.check_keys({"baud", "retries", "latency_ms", "reopen_s"})
    if not url.path:
        raise UsageError("dxl:// needs a device path, e.g. dxl:///dev/ttyUSB0", where=url.raw)
    latency = url.get("latency_ms", None, float)
    if latency is None:
        measured = latency_timer_ms(url.path)
        latency = float(measured) if measured is not None else UNKNOWN_LATENCY_MS
        check_latency(url.path)
    port = sdk_fixes.PortHandler(url.path, latency_ms=latency)
    return DxlBus(port, url=url.raw, baud=url.get("baud", DEFAULT_BAUD, int),
                  retries=url.get("retries", 3, int),
                  reopen_s=url.get("reopen_s", 2.0, float)).open()


def port_url(port: str, baud: int | None = None) -> str:
    """``/dev/ttyUSB0`` -> ``dxl:///dev/ttyUSB0``; a URL stays; ``baud`` replaces its baud."""
    if "://" not in port:
        if not port.startswith("/"):
            raise UsageError(f"--port {port!r}: expected a device path (/dev/ttyUSB0) or a URL "
                             "(dxl:///dev/ttyUSB0?baud=1000000, dxlsim://?ids=1,2)")
        port = "dxl://" + port
    if baud is None:
        return port
    base, _, rest = port.partition("?")
    query_text, hash_, fragment = rest.partition("#")
    query = dict(parse_qsl(query_text, keep_blank_values=True))
    query["baud"] = str(int(baud))
    return f"{base}?{urlencode(query, safe=',:@;/')}{hash_}{fragment}"


def open_bus(port: str, baud: int | None = None) -> DxlBus:
    """A DxlBus for a device path or a bus URL (any scheme in the ``rig.buses`` registry)."""
    return open_device("buses", port_url(port, baud))
