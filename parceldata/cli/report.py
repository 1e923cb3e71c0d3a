"""`parceldata report`: the reproduction report (a later issue)."""

from __future__ import annotations

import argparse

from parceldata.cli._common import add_command, not_available


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "report",
                    "the reproduction report (a later issue); not available yet",
                    "parceldata report --profile quick --out report/")
    # The options of the design (DESIGN.md, command line), so that the example parses today.
    p.add_argument("--profile", choices=["smoke", "quick", "paper"], default="smoke")
    p.add_argument("--out", default=None)
    p.add_argument("--tables", default=None)
    p.add_argument("--seeds", type=int, default=1)
    return p


def run(args: argparse.Namespace) -> int:
    return not_available("report", "the reproduction report (a later issue)")
