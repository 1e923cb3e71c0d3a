"""`parceldata prune`: slim a trained YOLOv3 run by BN-gamma channel pruning (seed 000)."""

from __future__ import annotations

import argparse
from pathlib import Path

from parceldata.cli._common import add_command, write_run_record


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "prune", "global-threshold channel pruning of a trained yolov3_slim run",
                    "parceldata prune runs/yolo --ratio 0.4 --out runs/yolo_p40\n"
                    "parceldata train yolov3_slim --finetune runs/yolo_p40 --data data/tiny --out runs/yolo_p40_ft",
                    description="Remove the channels whose |BN gamma| falls below the global threshold at RATIO, "
                                "rebuild a physically smaller network, and write it as a run folder (best.pt, "
                                "run.yaml, prune.json with the kept channels per slot).")
    p.add_argument("run", type=Path, help="trained run folder")
    p.add_argument("--ratio", type=float, required=True, help="fraction of BN channels under the threshold (0..1)")
    p.add_argument("--out", type=Path, required=True, help="run folder for the pruned network")
    return p


def run(args: argparse.Namespace) -> int:
    from parceldata import io
    from parceldata.errors import ParcelDataError
    from parceldata.models import prune, trainer
    from parceldata.models.registry import config_to_dict, count_parameters
    from parceldata.models.yolo import YOLOv3

    entry, _cfg, model = trainer.load_run_model(args.run)
    if not isinstance(model, YOLOv3) or model.cfg.block != "residual":
        raise ParcelDataError(f"pruning supports yolov3_slim runs; {args.run} holds {entry.name!r}",
                              file=str(args.run / "run.yaml"), field="model.name")
    if not 0 <= args.ratio < 1:
        raise ParcelDataError(f"--ratio must be in [0, 1), got {args.ratio}", field="ratio")
    small, spec = prune.prune(model, args.ratio)
    n0, n1 = count_parameters(model), count_parameters(small)
    spec.update({"model": entry.name, "pruned_from": str(args.run), "params_before": n0, "params_after": n1})
    args.out.mkdir(parents=True, exist_ok=True)
    trainer.save_state(args.out / "best.pt", {"model": small.state_dict()})
    io.atomic_write_json(args.out / "prune.json", spec)
    write_run_record(args.out, args, {"model": {"name": entry.name, "profile": "pruned", "modality": entry.modality,
                                                "config": config_to_dict(small.cfg)},
                                      "pruned": {"from": str(args.run), "ratio": args.ratio,
                                                 "threshold": spec["threshold"], "params_before": n0,
                                                 "params_after": n1}})
    print(f"pruned {entry.name}: {n0:,} -> {n1:,} parameters ({100 * n1 / n0:.1f} %), "
          f"{100 * spec['channels_removed_fraction']:.1f} % of BN channels removed (threshold {spec['threshold']:.4g})")
    print(f"next: parceldata train {entry.name} --finetune {args.out} --data DIR --out RUN")
    return 0
