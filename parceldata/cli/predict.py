"""`parceldata predict`: predictions from a trained model (a later issue)."""

from __future__ import annotations

import argparse

from parceldata.cli._common import add_command, not_available


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "predict",
                    "predictions from a trained model (a later issue); not available yet",
                    "parceldata predict runs/odmf --data data/tiny --out pred.json")
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return p


def run(args: argparse.Namespace) -> int:
    return not_available("predict", "predictions from a trained model (a later issue)")
