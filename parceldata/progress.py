"""Progress bars for long work (tqdm on stderr with rate and ETA), shared by library and CLI."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def progress(items: Iterable[T], *, total: int | None = None, desc: str = "", unit: str = "it",
             disable: bool | None = None) -> Iterator[T]:
    """Iterate ``items`` under a tqdm bar on stderr; off when stderr is not a terminal unless forced."""
    from tqdm import tqdm

    if disable is None:
        disable = not sys.stderr.isatty()
    return iter(tqdm(items, total=total, desc=desc, unit=unit, disable=disable, dynamic_ncols=True,
                     file=sys.stderr))
