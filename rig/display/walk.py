"""The SLAT walker's page: the marker itself, and what the live estimate says is left.

A phone opened on this page (``rig run`` logs its URL when the walk starts on a real rig) is
the marker: a disc in the one colour the tracker looks for
(:meth:`track.marker.MarkerSpec.display_bgr`), filling most of the screen, with white text
above it that saturation-thresholding cannot take for the marker. The text is what the walk's
log says every few seconds: which cameras are known, which to walk to and how far away, and
when to stop. The page polls ``walk.json`` twice a second and takes no input (no POST).
"""

from __future__ import annotations

import json
import threading
from typing import Any, ClassVar

from rig.display.token_http import TokenServer
from track.marker import MarkerSpec

__all__ = ["WalkPage"]


class WalkPage(TokenServer):
    """Serve the walker's page for a walk of ``steps`` steps; :meth:`show` updates it.

    Parameters
    ----------
    marker : the tracked marker's colour range; the page shows its middle hue.
    steps : the walk's length in steps (the page shows "step k of steps").
    port, lan : as :class:`rig.display.token_http.TokenServer`.
    """

    ASSETS: ClassVar[dict[str, tuple[str, str]]] = {
        "": ("walk.html", "text/html; charset=utf-8"),
        "walk.js": ("walk.js", "text/javascript; charset=utf-8")}

    def __init__(self, marker: MarkerSpec, *, steps: int, port: int = 0,
                 lan: bool = False) -> None:
        super().__init__(port=port, lan=lan)
        b, g, r = marker.display_bgr()
        self._state: dict[str, Any] = {"version": 0, "marker": f"#{r:02x}{g:02x}{b:02x}",
                                       "step": 0, "steps": int(steps),
                                       "advice": "walk the marker through the room",
                                       "done": False, "ended": False}
        self._opened = threading.Event()

    def show(self, *, step: int, advice: str | None = None, done: bool = False,
             ended: bool = False) -> None:
        """Step ``step`` (1-based) of the walk; ``advice`` replaces the text when given;
        ``done``: every camera is known; ``ended``: the walk is over."""
        with self._lock:
            self._state.update(step=int(step), done=bool(done), ended=bool(ended))
            if advice is not None:
                self._state["advice"] = str(advice)
            self._state["version"] += 1

    @property
    def opened(self) -> bool:
        """True once a browser has fetched the page's state (the page is open somewhere)."""
        return self._opened.is_set()

    def wait_opened(self, timeout_s: float) -> bool:
        """Block until a browser has the page open, at most ``timeout_s`` (False on timeout)."""
        return self._opened.wait(timeout_s)

    def state(self) -> dict[str, Any]:
        with self._lock:
            return dict(self._state)

    def _get(self, path: str) -> tuple[bytes, str] | None:
        if path == "walk.json":
            self._opened.set()
            return json.dumps(self.state()).encode(), "application/json"
        return None
