"""`parceldata merge`: merge datasets into a new one, re-indexing scene ids."""

from __future__ import annotations

import argparse
from pathlib import Path

from parceldata.cli._common import add_command, write_run_record


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "merge", "merge datasets into a new one (scene ids re-indexed, splits kept)",
                    "parceldata merge data/synth data/real --out data/mixed")
    p.add_argument("dirs", nargs="+", type=Path, help="two or more ParcelData dataset folders")
    p.add_argument("--out", required=True, type=Path, help="new output dataset folder")
    p.add_argument("--allow-category-mismatch", action="store_true",
                   help="merge even if the category lists differ (categories matched by name)")
    p.add_argument("--allow-duplicates", action="store_true",
                   help="merge even when a scene repeats another (same content hash) or a dataset is given twice")
    return p


def run(args: argparse.Namespace) -> int:
    from parceldata.errors import ParcelDataError
    from parceldata.housekeeping import merge_datasets

    if len(args.dirs) < 2:
        raise ParcelDataError("merge needs at least two datasets", field="dirs")
    s = merge_datasets(args.dirs, args.out, allow_category_mismatch=args.allow_category_mismatch,
                       allow_duplicates=args.allow_duplicates)
    write_run_record(args.out, args)
    print(f"merged {s['sources']} datasets into {args.out}: {s['scenes']} scenes, {s['parcels']} parcels")
    return 0
