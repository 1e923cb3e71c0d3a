"""`parceldata split`: deterministic train/val/test split by scene, stratified by layout and condition."""

from __future__ import annotations

import argparse
from pathlib import Path

from parceldata.cli._common import add_command


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "split", "re-split a dataset in place by scene, stratified by layout and condition suite",
                    "parceldata split data/real --ratios 0.8,0.1,0.1 --seed 0")
    p.add_argument("dir", type=Path, help="ParcelData dataset folder (rewritten in place)")
    p.add_argument("--ratios", default="0.8,0.1,0.1", help="train,val,test shares summing to 1 (default 0.8,0.1,0.1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the shuffle (default 0)")
    return p


def run(args: argparse.Namespace) -> int:
    from parceldata.housekeeping import parse_ratios, split_dataset

    splits = split_dataset(args.dir, parse_ratios(args.ratios), args.seed)
    print(f"split {args.dir}: " + ", ".join(f"{k} {len(v)}" for k, v in splits.items()))
    return 0
