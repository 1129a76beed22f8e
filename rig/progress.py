"""Progress bars for long work (tqdm on stderr, so ``--json`` stdout stays clean)."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")
_quiet = False


def set_quiet(quiet: bool) -> None:
    global _quiet
    _quiet = quiet


def progress(items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
    """Iterate ``items`` with a progress bar named ``desc``."""
    yield from tqdm(items, desc=desc, total=total, file=sys.stderr, disable=_quiet,
                    leave=False, dynamic_ncols=True)
