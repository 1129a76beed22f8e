"""The pattern page's HTTP server (stdlib ``http.server``), driven by the running calibration.

The page (``page.html`` + ``page.js``) polls ``state.json`` and shows what it says: the pattern
at an integer scale (each pattern pixel drawn as ``scale`` x ``scale`` device pixels, for a
camera far away) or one frame of the structured-light sequence; it then posts a status message
saying what it shows and on what screen. The calibration calls :meth:`DisplayServer.show_pattern`
/ :meth:`show_sequence_frame` and reads :meth:`DisplayServer.status`.

Safety (with :mod:`rig.display.token_http`, which serves it): every URL carries a random token;
the only request with a body the server accepts is the page's status message:
``POST .../status``, JSON of at most 2 KB with known fields of the right types. Binding to the
LAN is opt-in (``lan=True``); the default is loopback.
"""

from __future__ import annotations

import json
import time
from typing import Any, ClassVar

import cv2
import numpy as np

from calibrate.pattern import Pattern
from calibrate.structured_light import Sequence, make_sequence
from rig.display.token_http import TokenServer

__all__ = ["DisplayServer", "scale_for_view"]

_STATUS_FIELDS = {"shown": str, "scale": int, "frame": int, "version": int, "screen_w": int,
                  "screen_h": int, "dpr": (int, float), "fullscreen": bool, "t_ms": (int, float),
                  "error": str}


def scale_for_view(image_px_per_pattern_px: float, *, target: float = 0.5,
                   max_scale: int = 8) -> int:
    """The display scale that makes one shown pattern pixel ~``target`` camera pixels.

    The paper adapts the pattern to the distance: far from the camera, fine texture blurs
    away and SIFT finds little; drawing each pattern pixel as ``k`` x ``k`` screen pixels brings
    the texture back to a scale the camera resolves. (Intrinsics need the plane's shape, not its
    size, so a per-view scale costs nothing.)
    """
    s = max(float(image_px_per_pattern_px), 1e-6)
    return int(np.clip(round(target / s), 1, max_scale))


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


class DisplayServer(TokenServer):
    """Serve ``pattern`` (and its sequence) to a browser; see the module docstring.

    Parameters
    ----------
    pattern : the pattern shown (its size is the screen size in device pixels).
    port : TCP port (0 = any free port).
    lan : bind all interfaces (the page is reachable from other devices) instead of loopback.
    """

    ASSETS: ClassVar[dict[str, tuple[str, str]]] = {
        "": ("page.html", "text/html; charset=utf-8"),
        "page.js": ("page.js", "text/javascript; charset=utf-8")}
    POSTS: ClassVar[frozenset[str]] = frozenset({"status"})

    def __init__(self, pattern: Pattern, *, port: int = 0, lan: bool = False,
                 period_px: int = 16, steps: int = 6) -> None:
        super().__init__(port=port, lan=lan)
        self.pattern = pattern
        self._state: dict[str, Any] = {"mode": "pattern", "scale": 1, "frame": 0, "version": 1}
        self._status: dict[str, Any] | None = None
        self._status_log: list[dict[str, Any]] = []
        self._seq: Sequence | None = None
        self._seq_args = (period_px, steps)
        self._png_cache: dict[tuple, bytes] = {}

    # -- driving the page (called by the calibration) ----------------------------------------
    def show_pattern(self, scale: int = 1) -> int:
        """Show the pattern at integer ``scale``; returns the state version to wait for."""
        if int(scale) < 1:
            raise ValueError(f"scale must be >= 1, got {scale}")
        return self._set(mode="pattern", scale=int(scale))

    def show_sequence_frame(self, frame: int) -> int:
        """Show frame ``frame`` of the structured-light sequence."""
        seq = self.sequence
        if not 0 <= frame < len(seq.frames):
            raise ValueError(f"sequence frame {frame} outside 0..{len(seq.frames) - 1}")
        return self._set(mode="sequence", frame=int(frame))

    def wait_shown(self, version: int, timeout_s: float = 5.0) -> bool:
        """Block until the page reports showing state ``version`` (False on timeout)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            st = self.status
            if st is not None and st.get("version", 0) >= version and not st.get("error"):
                return True
            time.sleep(0.02)
        return False

    @property
    def status(self) -> dict[str, Any] | None:
        """The page's last status message (with ``received_ns``), or None."""
        with self._lock:
            return dict(self._status) if self._status else None

    @property
    def status_log(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self._status_log)

    @property
    def sequence(self) -> Sequence:
        if self._seq is None:
            w, h = self.pattern.size_px
            self._seq = make_sequence(w, h, period_px=self._seq_args[0], steps=self._seq_args[1])
        return self._seq

    # -- the server's hooks -------------------------------------------------------------------
    def _get(self, path: str) -> tuple[bytes, str] | None:
        if path == "state.json":
            st = self.state()
            st["width_px"], st["height_px"] = self.pattern.size_px
            return json.dumps(st).encode(), "application/json"
        parts = path.split("/")
        if len(parts) == 2 and parts[0] in ("pattern", "sequence") and parts[1].endswith(
                ".png") and parts[1][:-4].isdigit():
            data = self.image_png(parts[0], int(parts[1][:-4]))
            if data is not None:
                return data, "image/png"
        return None

    def _post(self, path: str, body: bytes) -> str | None:
        return self.accept_status(body)

    # -- internals ----------------------------------------------------------------------------
    def _set(self, **kw: Any) -> int:
        with self._lock:
            self._state.update(kw)
            self._state["version"] += 1
            return int(self._state["version"])

    def state(self) -> dict[str, Any]:
        with self._lock:
            return dict(self._state)

    def image_png(self, mode: str, arg: int) -> bytes | None:
        key = (mode, arg)
        if key not in self._png_cache:
            if mode == "pattern":
                if not 1 <= arg <= 16:
                    return None
                img = self.pattern.image
                h, w = img.shape
                # Scale k shows pattern pixel (x, y) on screen pixels [k x, k x + k): the top-left
                # W/k x H/k of the pattern, so pattern coordinates stay screen / k.
                crop = img[: -(-h // arg), : -(-w // arg)]
                big = np.repeat(np.repeat(crop, arg, 0), arg, 1)[:h, :w]
                data = _png(big)
            elif mode == "sequence":
                seq = self.sequence
                if not 0 <= arg < len(seq.frames):
                    return None
                data = _png(seq.frames[arg])
            else:
                return None
            with self._lock:
                if len(self._png_cache) > 64:
                    self._png_cache.clear()
                self._png_cache[key] = data
        return self._png_cache[key]

    def accept_status(self, body: bytes) -> str | None:
        """Validate and store a status message; returns an error text or None."""
        try:
            doc = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            return "status must be JSON"
        if not isinstance(doc, dict):
            return "status must be a JSON object"
        clean: dict[str, Any] = {}
        for k, v in doc.items():
            if k not in _STATUS_FIELDS:
                return f"unknown status field {k!r}"
            typ = _STATUS_FIELDS[k]
            if isinstance(v, bool) and typ is not bool:
                return f"status field {k!r} has the wrong type"
            if not isinstance(v, typ):
                return f"status field {k!r} has the wrong type"
            if isinstance(v, str) and len(v) > 200:
                return f"status field {k!r} is too long"
            clean[k] = v
        clean["received_ns"] = time.time_ns()
        with self._lock:
            self._status = clean
            self._status_log.append(clean)
            del self._status_log[:-1000]
        return None
