"""Process-global simulated buses, keyed by name (the URL's ``name``, default ``"default"``).

``dxlsim://?ids=1,2&name=demo`` opened twice gives the same simulated servos, and the simulated
world reads their motion here: ``get_bus("demo").servo(1).present_position_rad()``.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable

from drivers.dynamixel.control_table import ControlTable, model_by_name
from mocks.dxlsim.simbus import Faults, SimBus

__all__ = ["create_bus", "get_bus", "names", "remove_bus"]

_buses: dict[str, SimBus] = {}
_lock = threading.Lock()


def get_bus(name: str = "default") -> SimBus:
    """The simulated bus ``name``; KeyError when none was opened under that name."""
    with _lock:
        if name not in _buses:
            raise KeyError(f"no simulated bus named {name!r}; open dxlsim://?ids=..&name={name} "
                           f"first (known: {', '.join(sorted(_buses)) or 'none'})")
        return _buses[name]


def create_bus(name: str = "default", ids: Iterable[int] = (1, 2),
               model: str | ControlTable = "xl430", *, baud: int = 57600, speed: float = 1.0,
               faults: Faults | None = None, return_delay_s: float | None = None) -> SimBus:
    """The bus ``name``, created on first use (later calls return the same servos)."""
    with _lock:
        bus = _buses.get(name)
        if bus is None:
            table = model if isinstance(model, ControlTable) else model_by_name(model)
            bus = SimBus(name, ids, table, baud=baud, speed=speed, faults=faults,
                         return_delay_s=return_delay_s)
            _buses[name] = bus
        return bus


def remove_bus(name: str) -> None:
    """Forget bus ``name`` (tests start from fresh servos)."""
    with _lock:
        _buses.pop(name, None)


def names() -> list[str]:
    with _lock:
        return sorted(_buses)
