"""`parceldata prelabel`: predictions (results format) -> Labelme files for people to correct.

The results format is a COCO results list (datasets/README.md, "Predictions"): entries with
``image_id`` (the COCO image id of `parceldata export --format coco`: the 1-based position of the
scene in the dataset), ``category_id``, ``score``, and ``segmentation`` (RLE) and/or ``bbox``, and
optionally ``keypoints``. Each kept prediction becomes a polygon (from its mask) or a rectangle
(from its box), labelled with its category, ``group_id`` = its rank in the image, and its score in
``description``; keypoints become ``point`` shapes p1..p4 with the same ``group_id`` (which
``import labelme`` skips). Every scene gets a file, so images without predictions are labelled too.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from parceldata.cli._common import add_command, progress, write_run_record


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "prelabel", "turn model predictions into Labelme files for people to correct",
                    "parceldata prelabel --pred runs/pred/predictions.json --data data/real --out data/real_prelabel\n"
                    "labelme data/real_prelabel   # correct, then:\n"
                    "parceldata import labelme data/real_prelabel --out data/real_fixed")
    p.add_argument("--pred", required=True, type=Path, help="predictions JSON (COCO results list)")
    p.add_argument("--data", required=True, type=Path, help="the ParcelData dataset the predictions are for")
    p.add_argument("--out", required=True, type=Path, help="output folder of Labelme files")
    p.add_argument("--min-score", type=float, default=0.5, help="drop predictions below this score (default 0.5)")
    p.add_argument("--split", default=None, help="only this split's scenes (default: all)")
    return p


def _predictions(path: Path, images: dict[int, tuple[int, int]], categories: dict[int, str]
                 ) -> dict[int, list[dict[str, Any]]]:
    """Read the results list with the one predictions reader (:mod:`parceldata.formats.predictions`);
    returns image_id -> entries with their category name and a decoded ``mask`` (when they have one)."""
    from parceldata import masks
    from parceldata.formats.predictions import read_predictions
    from parceldata.schema import Rle

    out: dict[int, list[dict[str, Any]]] = {}
    for r in read_predictions(path, images=images, category_ids=set(categories)):
        entry = {**r, "category": categories[r["category_id"]]}
        if "segmentation" in r:
            seg = r["segmentation"]
            entry["mask"] = masks.decode(Rle(size=tuple(seg["size"]), counts=seg["counts"]))
        out.setdefault(r["image_id"], []).append(entry)
    return out


def run(args: argparse.Namespace) -> int:
    from parceldata import io
    from parceldata.exporters import common
    from parceldata.exporters import labelme as lm
    from parceldata.exporters.coco import image_id_map
    from parceldata.io import atomic_write_json
    from parceldata.schema import KEYPOINT_NAMES

    ds = io.Dataset(args.data)
    ids = image_id_map(ds)
    images = {}
    wanted = ds.split(args.split) if args.split else ds.scene_ids
    scenes = {sid: ds.scene(sid) for sid in wanted}
    for sid, s in scenes.items():
        images[ids[sid]] = (s.camera.width, s.camera.height)
    preds = _predictions(args.pred, {ids[sid]: images[ids[sid]] for sid in scenes} if args.split else images,
                         {c.id: c.name for c in ds.manifest.categories})
    out = common.prepare_out(args.out, "labelme")
    kept = dropped = 0
    for sid, scene in progress(scenes.items(), total=len(scenes), desc="prelabel", unit="scene"):
        entries = sorted(preds.get(ids[sid], []), key=lambda e: -e["score"])
        shapes = []
        rank = 0
        for e in entries:
            if e["score"] < args.min_score:
                dropped += 1
                continue
            rank += 1
            kept += 1
            desc = f"score {e['score']:.3f}"
            if "mask" in e:
                for poly in common.contours(e["mask"])[:1]:
                    shapes.append(lm.shape(e["category"], poly, rank, desc))
            else:
                x, y, w, h = e["bbox"]
                shp = lm.shape(e["category"], [[x, y], [x + w - 1, y + h - 1]], rank, desc)
                shp["shape_type"] = "rectangle"
                shapes.append(shp)
            for k, name in enumerate(KEYPOINT_NAMES):
                if "keypoints" in e and e["keypoints"][3 * k + 2] > 0:
                    shp = lm.shape(name, [[e["keypoints"][3 * k], e["keypoints"][3 * k + 1]]], rank, desc)
                    shp["shape_type"] = "point"
                    shapes.append(shp)
        common.link_or_copy(common.scene_file(args.data, scene, scene.files.rgb), out / f"{sid}.png")
        depth_rel = None
        if scene.files.depth is not None:
            depth_rel = f"depth/{sid}.png"
            common.link_or_copy(common.scene_file(args.data, scene, scene.files.depth), out / depth_rel)
        cam = scene.camera
        extra = {"scene_id": sid, "K": [list(r) for r in cam.K], "camera_model": cam.model,
                 "T_world_cam": None if cam.T_world_cam is None else [list(r) for r in cam.T_world_cam],
                 "depth_file": depth_rel}
        atomic_write_json(out / f"{sid}.json", lm.document(f"{sid}.png", cam.width, cam.height, shapes, extra))
    write_run_record(args.out, args)
    print(f"wrote {len(scenes)} Labelme files to {args.out}: {kept} predictions kept, {dropped} below "
          f"--min-score {args.min_score}")
    print(f"next: labelme {args.out}  (correct), then: parceldata import labelme {args.out} --out DIR")
    return 0
