"""Waiting for simulated bytes "on the wire" without spinning.

Spinning keeps a core busy for the whole line time, and on a shared machine the scheduler then
preempts the spinner for whole time slices; sleeping lets it wake promptly. The default 50 us
timer slack of Linux is reduced to 1 us for the threads that wait here.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import threading
import time

__all__ = ["sleep_until"]

_PR_SET_TIMERSLACK = 29
_SPIN_S = 100e-6
_local = threading.local()


def _tighten_timer_slack() -> None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_TIMERSLACK, 1000, 0, 0, 0)     # 1 us, this thread only
    except (OSError, AttributeError):
        pass


def sleep_until(t: float) -> None:
    """Sleep until ``time.monotonic() >= t``."""
    if not getattr(_local, "tight", False):
        _tighten_timer_slack()
        _local.tight = True
    left = t - time.monotonic()
    while left > _SPIN_S:
        time.sleep(left)
        left = t - time.monotonic()
    while time.monotonic() < t:     # a few bytes at 1 Mbps: a wake-up would cost more
        pass
