"""`parceldata validate DIR`: every check of the format and of label consistency."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from parceldata.cli._common import add_command, progress


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "validate", "check a dataset's files and label consistency; exit 1 listing each problem",
                    "parceldata validate data/tiny\nparceldata validate data/tiny --max-problems 20")
    p.add_argument("dir", type=Path, help="ParcelData dataset folder (holds dataset.json)")
    p.add_argument("--max-problems", type=int, default=200, help="print at most this many problems (default 200)")
    p.add_argument("--quiet", action="store_true", help="print problems only, no summary")
    return p


def run(args: argparse.Namespace) -> int:
    from parceldata.validate import validate_dataset

    report = validate_dataset(args.dir, progress=progress)
    if report.not_a_dataset is not None:
        raise report.not_a_dataset
    for prob in report.problems[: args.max_problems]:
        print(f"{args.dir}: {prob}", file=sys.stderr)
    if len(report.problems) > args.max_problems:
        print(f"... and {len(report.problems) - args.max_problems} more problems", file=sys.stderr)
    if not args.quiet:
        if report.skipped:
            skipped = ", ".join(f"{k} ({n}x)" for k, n in sorted(report.skipped.items()))
            print(f"not checked, absent in the data: {skipped}")
        state = "OK" if report.ok else f"FAILED with {len(report.problems)} problem(s)"
        print(f"{args.dir}: {state}: {report.scenes_checked} scenes, {report.parcels_checked} parcels checked")
    return 0 if report.ok else 1
