"""`parceldata stats`: counts, distributions and plots of a dataset."""

from __future__ import annotations

import argparse
from pathlib import Path

from parceldata.cli._common import add_command, write_run_record


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "stats", "counts per category, parcels per scene, occlusion histogram, pickable share, "
                    "depth range: a Markdown table and PNG plots",
                    "parceldata stats data/real\nparceldata stats data/tiny --out reports/tiny_stats --split train")
    p.add_argument("dir", type=Path, help="ParcelData dataset folder")
    p.add_argument("--out", type=Path, default=None, help="output folder (default DIR/stats)")
    p.add_argument("--split", default=None, help="only this split (default: all scenes)")
    return p


def run(args: argparse.Namespace) -> int:
    from parceldata.stats import write_stats

    res = write_stats(args.dir, args.out, args.split)
    print(res["files"][0].read_text(), end="")
    record = write_run_record(res["files"][0].parent, args)
    print("wrote " + ", ".join(str(f) for f in [*res["files"], record]))
    return 0
