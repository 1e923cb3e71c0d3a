"""`parceldata pick-test`: the closed-loop simulated pick test (a later issue)."""

from __future__ import annotations

import argparse

from parceldata.cli._common import add_command, not_available


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "pick-test",
                    "the closed-loop simulated pick test (a later issue); not available yet",
                    "parceldata pick-test --policy vs_mf --rounds 5 --seed 0 --out pick/")
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return p


def run(args: argparse.Namespace) -> int:
    return not_available("pick-test", "the closed-loop simulated pick test (a later issue)")
