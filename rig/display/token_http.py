"""A small HTTP server for pages a phone or laptop shows, every URL behind a random token.

The rig's pages (the calibration pattern, the SLAT walker's page) are served by subclasses of
:class:`TokenServer`: the base does the generic work (the token, binding, the static assets,
headers, the size limit on a posted body, refusing every other method) and a subclass
implements two small hooks, :meth:`TokenServer._get` and :meth:`TokenServer._post`.

Safety: every URL carries a random token (``/t/<token>/...``); anything else is 404. Binding to
the LAN is opt-in (``lan=True``); the default is loopback.
"""

from __future__ import annotations

import secrets
import socket
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any, ClassVar, Self

__all__ = ["MAX_BODY_BYTES", "TokenServer"]

MAX_BODY_BYTES = 2048


class TokenServer:
    """Serve ``ASSETS`` and the subclass's routes under ``/t/<token>/``.

    Parameters
    ----------
    port : TCP port (0 = any free port).
    lan : bind all interfaces (the page is reachable from other devices) instead of loopback.
    """

    #: path under the token -> (file in this package, content type); "" is the page itself
    ASSETS: ClassVar[dict[str, tuple[str, str]]] = {}
    #: paths under the token that take a POST (of at most MAX_BODY_BYTES); others are 404
    POSTS: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, *, port: int = 0, lan: bool = False) -> None:
        self.token = secrets.token_urlsafe(16)
        self.lan = lan
        self._lock = threading.Lock()
        host = "0.0.0.0" if lan else "127.0.0.1"
        self.httpd = ThreadingHTTPServer((host, port), _handler(self))
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self._thread: threading.Thread | None = None

    # -- the hooks ----------------------------------------------------------------------------
    def _get(self, path: str) -> tuple[bytes, str] | None:
        """(body, content type) for a GET of ``path`` (below the token), or None: 404."""
        return None

    def _post(self, path: str, body: bytes) -> str | None:
        """Take a POST of ``body`` to ``path`` (one of ``POSTS``): None when accepted, else
        the error text (400)."""
        return "this page takes no posts"

    # -- serving ------------------------------------------------------------------------------
    def url(self, host: str | None = None) -> str:
        if host is None:
            host = _lan_address() if self.lan else "127.0.0.1"
        return f"http://{host}:{self.port}/t/{self.token}/"

    def start(self) -> Self:
        self._thread = threading.Thread(target=self.httpd.serve_forever,
                                        name=f"rig-{type(self).__name__}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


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


def _handler(server: TokenServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        server_version = "rig-display"
        sys_version = ""

        def log_message(self, format: str, *args: Any) -> None:
            pass  # the pages poll several times a second: no access log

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
            if p in server.ASSETS:
                name, ctype = server.ASSETS[p]
                return self._send(HTTPStatus.OK, _asset(name), ctype)
            got = server._get(p)
            if got is None:
                return self._send(HTTPStatus.NOT_FOUND, b"not found")
            return self._send(HTTPStatus.OK, *got)

        def do_POST(self) -> None:
            p = self._path()
            if p not in server.POSTS:
                return self._send(HTTPStatus.NOT_FOUND, b"not found")
            try:
                n = int(self.headers.get("Content-Length", "-1"))
            except ValueError:
                n = -1
            if n < 0 or n > MAX_BODY_BYTES:
                return self._send(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, b"body too large")
            err = server._post(p, self.rfile.read(n))
            if err:
                return self._send(HTTPStatus.BAD_REQUEST, err.encode())
            return self._send(HTTPStatus.NO_CONTENT, b"")

        def _refuse(self) -> None:
            self._send(HTTPStatus.METHOD_NOT_ALLOWED, b"method not allowed")

        do_PUT = do_DELETE = do_PATCH = _refuse

    return Handler
