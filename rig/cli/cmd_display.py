"""``rig display``: serve the pattern page a phone, tablet or laptop shows full-screen."""

from __future__ import annotations

import argparse
import io
import sys
import time

from calibrate.pattern import read_pattern
from drivers.errors import UsageError
from rig.cli.common import add_command, emit, positive_int

EXAMPLE = """examples:
  rig display --pattern pattern/                 # this computer's browser (loopback only)
  rig display --pattern pattern/ --lan           # a phone/tablet on the same network

Open the printed URL, tap the page to go full-screen, and hold the screen before the camera.
With --lan the URL holds a random access token (also shown as a QR code); without it the page
is not served to the network at all."""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "display", func=run, epilog=EXAMPLE,
        help="serve the calibration pattern page (full-screen, 1:1 device pixels)",
        description="Serve the page that shows the LCD pattern at one image pixel per device\n"
                    "pixel. A running calibration drives it (pattern scale for the distance,\n"
                    "Gray-code/phase-shift sequences while the screen is held still); the page\n"
                    "reports what it shows. The server accepts nothing from a browser but the\n"
                    "page's own status messages.",
    )
    p.add_argument("--pattern", required=True, metavar="DIR",
                   help="pattern folder (or its pattern.json) written by 'rig pattern'")
    p.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0 = any)")
    p.add_argument("--lan", action="store_true",
                   help="serve the local network too (URL with an access token, QR code)")
    p.add_argument("--scale", type=positive_int, default=1, metavar="K",
                   help="draw each pattern pixel as KxK device pixels (default 1)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")


def qr_text(url: str) -> str:
    import qrcode

    q = qrcode.QRCode(border=1)
    q.add_data(url)
    q.make(fit=True)
    buf = io.StringIO()
    q.print_ascii(out=buf, invert=True)
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    from rig.display import DisplayServer

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port: expected 0-65535, got {args.port}")
    pattern = read_pattern(args.pattern)
    try:
        server = DisplayServer(pattern, port=args.port, lan=args.lan)
    except OSError as exc:
        raise UsageError(f"--port {args.port}: cannot listen ({exc.strerror or exc}); "
                         "choose another port or 0") from None
    server.show_pattern(args.scale)
    url = server.url()
    with server:
        emit(args, {"url": url, "lan": args.lan, "port": server.port},
             f"serving the pattern at {url}" + ("" if args.lan else " (loopback only)"))
        if args.lan:
            print(qr_text(url), file=sys.stderr)
        try:
            end = None if args.duration is None else time.monotonic() + args.duration
            while end is None or time.monotonic() < end:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    return 0
