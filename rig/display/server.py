"""The pattern page's HTTP server (stdlib ``http.server``), driven by the running calibration.

The page (``page.html`` + ``page.js``) polls ``state.json`` and shows what it says: the pattern
at an integer scale (each pattern pixel drawn as ``scale`` x ``scale`` device pixels, for a
camera far away) or one frame of the structured-light sequence; it then posts a status message
saying what it shows and on what screen. The calibration calls :meth:`DisplayServer.show_pattern`
/ :meth:`show_sequence_frame` and reads :meth:`DisplayServer.status`.

Safety: every URL carries a random token (``/t/<token>/...``); anything else is 404. The only
request with a body the server accepts is the page's status message: ``POST .../status``, JSON
of at most 2 KB with known fields of the right types. Binding to the LAN is opt-in
(``lan=True``); the default is loopback.
"""

from __future__ import annotations

import json
import secrets
import socket
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

import cv2
import numpy as np

from calibrate.pattern import Pattern
from calibrate.structured_light import Sequence, make_sequence

__all__ = ["DisplayServer", "scale_for_view"]

MAX_STATUS_BYTES = 2048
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


class DisplayServer:
    """Serve ``pattern`` (and its sequence) to a browser; see the module docstring.

    Parameters
    ----------
    pattern : the pattern shown (its size is the screen size in device pixels).
    port : TCP port (0 = any free port).
    lan : bind all interfaces (the page is reachable from other devices) instead of loopback.
    """

    def __init__(self, pattern: Pattern, *, port: int = 0, lan: bool = False,
                 period_px: int = 16, steps: int = 6) -> None:
        self.pattern = pattern
        self.token = secrets.token_urlsafe(16)
        self.lan = lan
        self._lock = threading.Lock()
        self._state: dict[str, Any] = {"mode": "pattern", "scale": 1, "frame": 0, "version": 1}
        self._status: dict[str, Any] | None = None
        self._status_log: list[dict[str, Any]] = []
        self._seq: Sequence | None = None
        self._seq_args = (period_px, steps)
        self._png_cache: dict[tuple, bytes] = {}
        host = "0.0.0.0" if lan else "127.0.0.1"
        self.httpd = ThreadingHTTPServer((host, port), _handler(self))
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self._thread: threading.Thread | None = None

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

    # -- serving ------------------------------------------------------------------------------
    def url(self, host: str | None = None) -> str:
        if host is None:
            host = _lan_address() if self.lan else "127.0.0.1"
        return f"http://{host}:{self.port}/t/{self.token}/"

    def start(self) -> DisplayServer:
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="rig-display",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> DisplayServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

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


def _lan_address() -> str:
    # The address other devices reach us at: the one a UDP socket picks for an outside route
    # (nothing is sent).
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("192.0.2.1", 9))
        return s.getsockname()[0]
    except OSError:
        return socket.gethostbyname(socket.gethostname())
    finally:
        s.close()


def _asset(name: str) -> bytes:
    return resources.files("rig.display").joinpath(name).read_bytes()


def _handler(server: DisplayServer) -> type[BaseHTTPRequestHandler]:
    assets = {"": ("page.html", "text/html; charset=utf-8"),
              "page.js": ("page.js", "text/javascript; charset=utf-8")}

    class Handler(BaseHTTPRequestHandler):
        server_version = "rig-display"
        sys_version = ""

        def log_message(self, format: str, *args: Any) -> None:
            pass  # the page polls ~10 times a second: no access log

        def _send(self, code: int, body: bytes, ctype: str = "text/plain") -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Content-Security-Policy",
                             "default-src 'self'; img-src 'self'; style-src 'unsafe-inline'")
            self.end_headers()
            self.wfile.write(body)

        def _path(self) -> str | None:
            prefix = f"/t/{server.token}/"
            path = self.path.split("?", 1)[0]
            if not path.startswith(prefix):
                return None
            return path[len(prefix):]

        def do_GET(self) -> None:
            p = self._path()
            if p is None:
                return self._send(HTTPStatus.NOT_FOUND, b"not found")
            if p in assets:
                name, ctype = assets[p]
                return self._send(HTTPStatus.OK, _asset(name), ctype)
            if p == "state.json":
                st = server.state()
                st["width_px"], st["height_px"] = server.pattern.size_px
                return self._send(HTTPStatus.OK, json.dumps(st).encode(), "application/json")
            parts = p.split("/")
            if len(parts) == 2 and parts[0] in ("pattern", "sequence") and parts[1].endswith(
                    ".png") and parts[1][:-4].isdigit():
                data = server.image_png(parts[0], int(parts[1][:-4]))
                if data is not None:
                    return self._send(HTTPStatus.OK, data, "image/png")
            return self._send(HTTPStatus.NOT_FOUND, b"not found")

        def do_POST(self) -> None:
            p = self._path()
            if p != "status":
                return self._send(HTTPStatus.NOT_FOUND, b"not found")
            try:
                n = int(self.headers.get("Content-Length", "-1"))
            except ValueError:
                n = -1
            if n < 0 or n > MAX_STATUS_BYTES:
                return self._send(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, b"status too large")
            err = server.accept_status(self.rfile.read(n))
            if err:
                return self._send(HTTPStatus.BAD_REQUEST, err.encode())
            return self._send(HTTPStatus.NO_CONTENT, b"")

        def _refuse(self) -> None:
            self._send(HTTPStatus.METHOD_NOT_ALLOWED, b"method not allowed")

        do_PUT = do_DELETE = do_PATCH = _refuse

    return Handler
