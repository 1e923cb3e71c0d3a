"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def add_command(sub: argparse._SubParsersAction, name: str, help: str, example: str,
                description: str | None = None) -> argparse.ArgumentParser:
    """A subparser whose help ends with a worked example."""
    return sub.add_parser(name, help=help, description=description or help,
                          epilog="example:\n" + "\n".join(f"  {line}" for line in example.strip().splitlines()),
                          formatter_class=argparse.RawDescriptionHelpFormatter)


def progress(items: Iterable[T], *, total: int | None = None, desc: str = "", unit: str = "it",
             disable: bool | None = None) -> Iterator[T]:
    """A tqdm progress bar on stderr (rate and ETA), off when stderr is not a terminal unless forced."""
    from tqdm import tqdm

    if disable is None:
        disable = not sys.stderr.isatty()
    return iter(tqdm(items, total=total, desc=desc, unit=unit, disable=disable, dynamic_ncols=True,
                     file=sys.stderr))


def not_available(name: str, issue: str) -> int:
    print(f"parceldata {name}: not available yet in this version ({issue}).", file=sys.stderr)
    return 2
