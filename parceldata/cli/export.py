"""`parceldata export`: write a dataset in other tools' formats."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from parceldata.cli._common import add_command, write_run_record
from parceldata.errors import ParcelDataError

# format -> module in parceldata.exporters exposing export(root, out, **options) -> dict summary
FORMATS = {"coco": "coco", "yolo": "yolo", "labelme": "labelme", "grayscale": "grayscale"}


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "export", "write a dataset as COCO, YOLO, Labelme or ParcelNet grayscale maps",
                    "parceldata export data/tiny --format coco --out data/tiny_coco.json\n"
                    "parceldata export data/tiny --format yolo --out data/tiny_yolo")
    p.add_argument("dir", type=Path, help="ParcelData dataset folder")
    p.add_argument("--format", required=True, choices=sorted(FORMATS), help="output format")
    p.add_argument("--out", required=True, type=Path,
                   help="output: a .json file for coco, a folder for the others")
    p.add_argument("--split", default=None, help="export only this split (default: all scenes)")
    p.add_argument("--task", default=None, choices=["detect", "segment", "pose"],
                   help="yolo only: the ultralytics layout (default: all three)")
    p.add_argument("--force", action="store_true", help="replace an earlier export at --out")
    return p


def run(args: argparse.Namespace) -> int:
    try:
        mod = importlib.import_module(f"parceldata.exporters.{FORMATS[args.format]}")
    except ModuleNotFoundError as e:
        raise ParcelDataError(f"the {args.format} exporter is not available in this build ({e.name})") from None
    options = {"split": args.split, "force": args.force}
    if args.format == "yolo":
        options["task"] = args.task
    summary = mod.export(args.dir, args.out, **options)
    write_run_record(Path(summary.get("file", args.out)), args)
    print(f"wrote {args.format} export to {args.out}: " + ", ".join(f"{k} {v}" for k, v in summary.items()),
          file=sys.stdout)
    return 0
