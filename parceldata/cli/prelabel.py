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


def _predictions(path: Path, images: dict[int, tuple[int, int]]) -> dict[int, list[dict[str, Any]]]:
    """Read and check the results list; returns image_id -> entries with a decoded ``_mask`` or ``_box``."""
    from parceldata.errors import FormatError
    from parceldata.importers import coco as coco_import
    from parceldata.importers.common import _read_json, check_type, need
    from parceldata.schema import CATEGORIES

    data = _read_json(path)
    if not isinstance(data, list):
        raise FormatError(f"a results file is a JSON list, got {type(data).__name__}", file=path)
    out: dict[int, list[dict[str, Any]]] = {}
    for i, e in enumerate(data):
        f = f"[{i}]"
        iid = need(e, "image_id", int, file=path, field=f"{f}.image_id")
        if iid not in images:
            raise FormatError(f"image_id {iid} is not an image of --data", file=path, field=f"{f}.image_id",
                              hint="image ids are 1-based positions of the scenes, as the COCO export numbers them")
        cid = need(e, "category_id", int, file=path, field=f"{f}.category_id")
        if not 1 <= cid <= len(CATEGORIES):
            raise FormatError(f"category_id {cid} is not 1..{len(CATEGORIES)}", file=path, field=f"{f}.category_id")
        score = float(need(e, "score", (int, float), file=path, field=f"{f}.score"))
        w, h = images[iid]
        entry: dict[str, Any] = {"category": CATEGORIES[cid - 1], "score": score}
        if e.get("segmentation") is not None:
            entry["_mask"] = coco_import.rle_mask(e["segmentation"], h, w, file=path, field=f"{f}.segmentation")
        elif e.get("bbox") is not None:
            box = e["bbox"]
            coco_import._bbox_mask(box, h, w, file=path, field=f"{f}.bbox")  # checks it
            entry["_box"] = [float(x) for x in box]
        else:
            raise FormatError("needs a segmentation or a bbox", file=path, field=f)
        kps = e.get("keypoints")
        if kps is not None:
            check_type(kps, list, file=path, field=f"{f}.keypoints")
            if len(kps) != 12 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in kps):
                raise FormatError("keypoints must be 12 numbers [u1, v1, s1, ..., u4, v4, s4]", file=path,
                                  field=f"{f}.keypoints")
            entry["keypoints"] = [float(x) for x in kps]
        out.setdefault(iid, []).append(entry)
    return out


def run(args: argparse.Namespace) -> int:
    from parceldata import io
    from parceldata.exporters import _common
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
    preds = _predictions(args.pred, {ids[sid]: images[ids[sid]] for sid in scenes}
                         if args.split else images)
    out = _common.prepare_out(args.out, "labelme")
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
            if "_mask" in e:
                for poly in _common.contours(e["_mask"])[:1]:
                    shapes.append(lm._shape(e["category"], poly, rank, desc))
            else:
                x, y, w, h = e["_box"]
                shp = lm._shape(e["category"], [[x, y], [x + w - 1, y + h - 1]], rank, desc)
                shp["shape_type"] = "rectangle"
                shapes.append(shp)
            for k, name in enumerate(KEYPOINT_NAMES):
                if "keypoints" in e and e["keypoints"][3 * k + 2] > 0:
                    shp = lm._shape(name, [[e["keypoints"][3 * k], e["keypoints"][3 * k + 1]]], rank, desc)
                    shp["shape_type"] = "point"
                    shapes.append(shp)
        _common.link_or_copy(_common.scene_file(args.data, scene, scene.files.rgb), out / f"{sid}.png")
        depth_rel = None
        if scene.files.depth is not None:
            depth_rel = f"depth/{sid}.png"
            _common.link_or_copy(_common.scene_file(args.data, scene, scene.files.depth), out / depth_rel)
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
