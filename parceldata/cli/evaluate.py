"""`parceldata evaluate`: score predictions with every metric that applies (issue 4).

Two forms:
- ``--data DIR --pred PRED.json [--regions PRED_DIR] [--picks LOG.json] [--out metrics.json]``
  against a ParcelData dataset;
- ``--coco-gt GT.json --pred PRED.json --iou-type bbox|segm`` against any COCO file.

Prints a table and the score threshold precision and recall use, says why each metric that does not
apply was skipped, and writes the metrics as JSON with the counts, the reasons for each skipped
metric and the settings beside them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from parceldata.cli._common import add_command, progress, write_run_record

EXAMPLE = """\
parceldata evaluate --data data/tiny --pred runs/msst/pred.json --regions runs/msst/regions --out metrics.json
parceldata evaluate --coco-gt instances_val2014_100.json --pred fake_bbox_results.json --iou-type bbox"""


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(
        sub,
        "evaluate",
        "score predictions: COCO AP/AR, P/R/F1, PA/MIoU, TOP1, NME, grasp MAE, stability",
        EXAMPLE,
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", type=Path, metavar="DIR", help="a ParcelData dataset (ground truth)")
    src.add_argument("--coco-gt", type=Path, metavar="GT.json", help="any COCO ground-truth file")
    p.add_argument(
        "--pred",
        type=Path,
        nargs="+",
        metavar="PRED.json",
        help="COCO results file(s), with the optional fields keypoints, grasp, occlusion_degree; "
        "several files are runs: means and standard deviations are reported",
    )
    p.add_argument(
        "--regions",
        type=Path,
        metavar="PRED_DIR",
        help="folder of region predictions <image_id>.png (uint8 0/1/2); --data only",
    )
    p.add_argument(
        "--picks", type=Path, metavar="LOG.json", help="pick log: stability and sorting success rate"
    )
    p.add_argument(
        "--latency", type=Path, metavar="LAT.json", help="latency record to carry into the metrics"
    )
    p.add_argument("--split", help="evaluate one split of the dataset (default: all scenes)")
    p.add_argument(
        "--iou-type", choices=("bbox", "segm"), default="bbox", help="COCO IoU type (default bbox)"
    )
    p.add_argument(
        "--score-threshold",
        type=float,
        default=0.5,
        help="operating point for precision/recall/F1 and the matched-pair metrics (default 0.5)",
    )
    p.add_argument(
        "--ransac-grasp",
        action="store_true",
        help="also fit RANSAC sorting planes on the predicted pickable regions and the sensor depth and "
        "score them against the true grasps (seed 001 Table 5, MS-ST); --data with --regions",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the RANSAC draws (default 0)")
    p.add_argument("--out", type=Path, metavar="FILE", help="write the metrics JSON here")
    return p


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4f}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items())
    return str(v)


def table(metrics: dict[str, Any]) -> str:
    """The metrics as a two-column text table (mean ± std where several runs were given)."""
    rows = []
    for k, v in metrics.items():
        if k.endswith("_std"):
            continue
        items = v.items() if isinstance(v, dict) and k.endswith("_per_class") else [(None, v)]
        for sub, x in items:
            s = _fmt(x)
            std = metrics.get(f"{k}_std")
            if isinstance(std, float):
                s += f" ± {std:.4f}"
            rows.append((k if sub is None else f"{k}[{sub}]", s))
    if not rows:
        return "(no metric applies)"
    width = max(len(k) for k, _ in rows)
    return "\n".join(
        [f"{'metric':<{width}}  value", f"{'-' * width}  -----"] + [f"{k:<{width}}  {v}" for k, v in rows]
    )


def run(args: argparse.Namespace) -> int:
    from parceldata import io
    from parceldata.eval.evaluate import evaluate

    res = evaluate(
        data=args.data,
        coco_gt=args.coco_gt,
        pred=args.pred,
        regions_dir=args.regions,
        picks_path=args.picks,
        latency_path=args.latency,
        split=args.split,
        iou_type=args.iou_type,
        score_threshold=args.score_threshold,
        ransac_seed=args.seed if args.ransac_grasp else None,
        progress=lambda it: progress(it, desc="regions", unit="img"),
    )
    print(table(res.metrics))
    if "score_threshold" in res.settings:
        print(f"precision, recall, F1 and the matched-pair metrics count detections scoring >= "
              f"{res.settings['score_threshold']:g} (--score-threshold) matched at "
              f"{res.settings.get('match_iou_type', 'box')} IoU >= "
              f"{res.settings['match_iou']:g}; AP, AR and ROC_AUC use every score")
    for k, why in res.skipped.items():
        print(f"skipped {k}: {why}")
    if res.counts:
        print("counted: " + ", ".join(f"{k}={v}" for k, v in res.counts.items()))
    if args.out is not None:
        io.atomic_write_json(args.out, res.to_json())
        write_run_record(args.out, args)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0
