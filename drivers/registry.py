"""Every device opens from one URL (pyserial's ``serial_for_url``; python-can's plugin registry).

``open_device("cameras", "v4l2:///dev/video0?width=640")`` parses the URL, finds the backend for
its scheme in the entry-point group ``rig.cameras`` (or one registered at run time) and calls it
with the parsed :class:`DeviceUrl`. Mock backends are just other schemes (``replay://``,
``sim://``, ``dxlsim://``), so nothing above the drivers names a mock.

Kinds: ``cameras``, ``buses`` and ``simulators`` (servers and worlds that back the mock
schemes, e.g. the simulated servo bus served on a pseudo-terminal).
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qsl, unquote, urlsplit

from drivers.errors import UsageError

__all__ = ["DeviceUrl", "open_device", "parse_url", "register", "schemes"]

KINDS = ("cameras", "buses", "simulators")
_runtime: dict[str, dict[str, Callable[[DeviceUrl], Any]]] = {k: {} for k in KINDS}


@dataclass(frozen=True)
class DeviceUrl:
    """A parsed device URL: ``scheme://netloc/path?query#fragment``.

    ``path`` joins netloc and path (``replay://rec/a`` and ``replay:///abs/rec`` both give the
    folder); ``query`` holds the parameters; ``fragment`` names a sub-device (``#cam0``).
    """

    raw: str
    scheme: str
    path: str
    query: dict[str, str] = field(default_factory=dict)
    fragment: str = ""

    def get(self, key: str, default: Any = None, cast: Callable[[str], Any] = str) -> Any:
        """Query parameter ``key`` converted by ``cast``; a bad value names the URL and key."""
        if key not in self.query:
            return default
        try:
            return cast(self.query[key])
        except (TypeError, ValueError):
            raise UsageError(
                f"parameter {key}={self.query[key]!r} is not a valid {cast.__name__}",
                where=self.raw,
            ) from None

    def check_keys(self, allowed: set[str]) -> None:
        """Refuse query parameters the backend does not know (catches typos)."""
        unknown = sorted(set(self.query) - allowed)
        if unknown:
            raise UsageError(
                f"unknown parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(allowed))}",
                where=self.raw,
            )


def parse_url(url: str) -> DeviceUrl:
    """Parse a device URL; a string with no scheme is refused with a hint."""
    if not isinstance(url, str) or "://" not in url:
        raise UsageError(
            "a device URL looks like scheme://path (e.g. v4l2:///dev/video0, dxl:///dev/ttyUSB0)",
            where=repr(url),
        )
    parts = urlsplit(url)
    path = unquote(parts.netloc + parts.path)
    query = dict(parse_qsl(parts.query, keep_blank_values=True))
    return DeviceUrl(url, parts.scheme.lower(), path, query, unquote(parts.fragment))


def register(kind: str, scheme: str, factory: Callable[[DeviceUrl], Any]) -> None:
    """Add a backend at run time (tests, plugins not installed as packages)."""
    _check_kind(kind)
    _runtime[kind][scheme.lower()] = factory


def schemes(kind: str) -> list[str]:
    """The schemes known for ``kind``."""
    _check_kind(kind)
    eps = importlib.metadata.entry_points(group=f"rig.{kind}")
    return sorted({ep.name for ep in eps} | set(_runtime[kind]))


def open_device(kind: str, url: str) -> Any:
    """Open the device ``url`` names with the backend registered for its scheme."""
    _check_kind(kind)
    parsed = parse_url(url)
    factory = _runtime[kind].get(parsed.scheme)
    if factory is None:
        eps = [e for e in importlib.metadata.entry_points(group=f"rig.{kind}")
               if e.name == parsed.scheme]
        if not eps:
            known = ", ".join(f"{s}://" for s in schemes(kind)) or "none"
            raise UsageError(f"unknown scheme {parsed.scheme!r} for {kind}; known: {known}",
                             where=url)
        factory = eps[0].load()
    return factory(parsed)


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"device kind must be one of {KINDS}, got {kind!r}")
