"""`parceldata train`: reference model training (a later issue)."""

from __future__ import annotations

import argparse

from parceldata.cli._common import add_command, not_available


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "train",
                    "reference model training (a later issue); not available yet",
                    "parceldata train od_mf --data data/tiny --out runs/odmf --profile quick")
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return p


def run(args: argparse.Namespace) -> int:
    return not_available("train", "reference model training (a later issue)")
