"""Helpers shared by the subcommands: adding a parser, printing results."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

from drivers.files import to_jsonable


def add_command(
    sub: argparse._SubParsersAction, common: argparse.ArgumentParser, name: str, *,
    help: str, description: str, func: Callable[[argparse.Namespace], int | None],
    epilog: str | None = None,
) -> argparse.ArgumentParser:
    """Add subcommand ``name`` with the common options and ``func`` as its action."""
    p = sub.add_parser(name, parents=[common], help=help, description=description,
                       epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=func)
    return p


def emit(args: argparse.Namespace, result: Any, text: str | None = None) -> None:
    """Print ``result`` as JSON with ``--json``, else ``text`` (or the JSON when no text)."""
    if getattr(args, "json", False) or text is None:
        json.dump(to_jsonable(result), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(text)
    sys.stdout.flush()


def positive_float(s: str) -> float:
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s}")
    return v


def positive_int(s: str) -> int:
    v = int(s)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s}")
    return v
