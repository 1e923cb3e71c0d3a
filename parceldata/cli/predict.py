"""`parceldata predict`: a trained run's detections on a dataset, in the results format of `evaluate`."""

from __future__ import annotations

import argparse
from pathlib import Path

from parceldata.cli._common import add_command, progress, write_run_record


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "predict", "detections of a trained run, in the results format `evaluate` reads",
                    "parceldata predict runs/yolo --data data/tiny --split val --out pred.json\n"
                    "parceldata evaluate --data data/tiny --pred pred.json --split val")
    p.add_argument("run", type=Path, help="run folder of `parceldata train` or `parceldata prune`")
    p.add_argument("--data", type=Path, required=True, help="dataset folder")
    p.add_argument("--split", help="one split (default: every scene)")
    p.add_argument("--out", type=Path, required=True, help="results JSON to write")
    p.add_argument("--regions", type=Path, metavar="DIR",
                   help="also write the regions maps (<image_id>.png: 0 background, 1 pickable, 2 unpickable) "
                        "that `evaluate --regions` reads; only for models that predict a regions map. The "
                        "detection models here do not (Mask R-CNN's masks cover whole parcels, not their "
                        "sorting faces), so they refuse it")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--score-threshold", type=float, help="drop detections below this score (default: keep all "
                                                         "the model returns)")
    return p


def run(args: argparse.Namespace) -> int:
    from parceldata import io
    from parceldata.datasets import DetectionDataset
    from parceldata.errors import ParcelDataError
    from parceldata.models import predict as predict_mod
    from parceldata.models import trainer

    entry, _cfg, model = trainer.load_run_model(args.run, args.device)
    if args.regions is not None and not getattr(model, "predicts_regions", False):
        what = "boxes and whole-parcel instance masks" if entry.name == "maskrcnn_rgbd" else "boxes"
        raise ParcelDataError(f"--regions needs a model that predicts the regions map (pickable sorting faces vs "
                              f"the rest of each parcel); {entry.name!r} predicts {what} only",
                              file=str(args.run / "run.yaml"), field="model.name",
                              hint="drop --regions; score the boxes (and masks) with `parceldata evaluate --pred`")
    ds = DetectionDataset(args.data, args.split, modality="rgb")
    no_depth = [sid for sid in ds.ids if ds.data.scene(sid).files.depth is None]
    if entry.needs_depth and no_depth:
        sid = no_depth[0]
        raise ParcelDataError(f"model {entry.name!r} takes RGB-D input and needs depth, but {len(no_depth)} "
                              f"scene(s) have none (first: {sid})",
                              file=str(io.scene_dir(ds.data.root, sid) / "scene.json"), field="files.depth",
                              hint="use an RGB model (yolov3_slim, imp_yolov3, ssd_r50, odmf) on RGB-only data")
    if entry.modality == "rgbd" and not no_depth:
        ds = DetectionDataset(args.data, args.split, modality="rgbd")  # use the depth where every scene has it
    results = predict_mod.predict_dataset(
        model, ds, device=args.device, batch_size=args.batch_size,
        progress=lambda it, total: progress(it, total=total, desc="predict", unit="batch"))
    if args.score_threshold is not None:
        results = [r for r in results if r["score"] >= args.score_threshold]
    io.atomic_write_json(args.out, results)
    write_run_record(args.out, args, {"model": entry.name})
    print(f"{len(results)} detections on {len(ds)} images -> {args.out}")
    split = f" --split {args.split}" if args.split else ""
    print(f"next: parceldata evaluate --data {args.data} --pred {args.out}{split}")
    return 0
