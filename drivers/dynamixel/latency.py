"""FTDI latency-timer check (Linux).

FTDI USB-serial adapters (the U2D2 is one) buffer received bytes for ``latency_timer`` ms
(default 16) before handing them to the host: every status packet then costs up to 16 ms and
a control cycle is 10x slower than the wire allows. The fix is one sysfs write (or a udev rule).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

__all__ = ["check_latency", "latency_timer_ms"]

log = logging.getLogger(__name__)

SYSFS = Path("/sys/bus/usb-serial/devices")


def latency_timer_ms(device: str, sysfs: Path = SYSFS) -> int | None:
    """The adapter's latency timer in ms, or None when the device has none (pty, CDC-ACM)."""
    try:
        name = os.path.basename(os.path.realpath(device))
        text = (sysfs / name / "latency_timer").read_text()
    except OSError:
        return None
    try:
        return int(text.strip())
    except ValueError:
        return None


def check_latency(device: str, sysfs: Path = SYSFS) -> str | None:
    """Warn (log + return the message) when ``device``'s latency timer is above 1 ms."""
    ms = latency_timer_ms(device, sysfs)
    if ms is None or ms <= 1:
        return None
    name = os.path.basename(os.path.realpath(device))
    msg = (f"{device}: FTDI latency timer is {ms} ms (each status packet waits up to that "
           f"long); fix: echo 1 | sudo tee {sysfs / name / 'latency_timer'}  (permanent: udev "
           f"rule ACTION==\"add\", SUBSYSTEM==\"usb-serial\", DRIVER==\"ftdi_sio\", "
           f"ATTR{{latency_timer}}=\"1\")")
    log.warning(msg)
    return msg
