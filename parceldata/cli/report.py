"""`parceldata report`: the reproduction report (a later issue)."""

from __future__ import annotations

import argparse

from parceldata.cli._common import add_command, not_available


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "report",
                    "the reproduction report (a later issue); not available yet",
                    "parceldata report --profile quick --out report/")
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return p


def run(args: argparse.Namespace) -> int:
    return not_available("report", "the reproduction report (a later issue)")
