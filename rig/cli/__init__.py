"""The ``rig`` command line.

Each subcommand lives in its own module ``rig/cli/cmd_<name>.py`` exposing
``register(sub, common)``: it adds its parser with ``common`` as a parent and sets
``func=run``. Modules are discovered, so adding a command touches no other file.

Errors: a :class:`~drivers.errors.UserError` (bad argument, file, camera) prints one line
``error: ...`` and exits 2; any other :class:`~drivers.errors.RigError` exits 1; no traceback
unless ``--debug``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from drivers.errors import RigError, UsageError
from rig import __version__

log = logging.getLogger("rig")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of usage dumps."""

    def error(self, message: str) -> None:  # type: ignore[override]
        if "invalid choice" in message and "argument COMMAND" in message:
            bad = message.split("invalid choice: ", 1)[1].split(" (choose", 1)[0]
            raise UsageError(f"unknown command {bad} (see 'rig --help')")
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _common() -> argparse.ArgumentParser:
    # Options every command takes, before or after the subcommand name. SUPPRESS keeps a
    # subparser's default from overwriting a value given before the subcommand.
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("common options")
    g.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                   help="machine-readable JSON on stdout")
    g.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show tracebacks and debug logs")
    g.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress bars or info logs")
    return p


def build_parser() -> argparse.ArgumentParser:
    common = _common()
    parser = _Parser(
        prog="rig", parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Calibrate, localize and aim V4L2 cameras on Dynamixel pan-tilt heads.",
        epilog="Start with 'rig demo --out out/demo' (the whole loop on a simulated rig).\n"
               "Every command takes --help. Devices are URLs: v4l2:///dev/video0, "
               "dxl:///dev/ttyUSB0,\nreplay://REC#cam0, sim://SCENE#cam0, dxlsim://?ids=1,2.",
    )
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for mod in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if mod.name.startswith("cmd_"):
            importlib.import_module(f"{__name__}.{mod.name}").register(sub, common)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    logging.basicConfig(level=logging.DEBUG if debug else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        for k in ("json", "debug", "quiet"):
            if not hasattr(args, k):
                setattr(args, k, False)
        if args.quiet:
            logging.getLogger().setLevel(logging.WARNING)
            from rig.progress import set_quiet

            set_quiet(True)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except RigError as exc:
        if debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        if debug:
            raise
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug, not a user error: still one line, with the way to see more
        if debug:
            raise
        print(f"error: internal error: {type(exc).__name__}: {exc} (run with --debug for the "
              "traceback and please report it)", file=sys.stderr)
        return 1
