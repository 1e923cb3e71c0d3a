"""`parceldata pick-test`: the closed-loop simulated pick test (a later issue)."""

from __future__ import annotations

import argparse

from parceldata.cli._common import add_command, not_available


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "pick-test",
                    "the closed-loop simulated pick test (a later issue); not available yet",
                    "parceldata pick-test --policy heuristic --rounds 5 --seed 0 --out pick/")
    # The options of the design (DESIGN.md, command line), so that the example parses today.
    p.add_argument("--policy", choices=["oracle", "heuristic", "random"], default=None)
    p.add_argument("--model", default=None, metavar="PIPELINE")
    p.add_argument("--order", default=None)
    p.add_argument("--rounds", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    return p


def run(args: argparse.Namespace) -> int:
    return not_available("pick-test", "the closed-loop simulated pick test (a later issue)")
