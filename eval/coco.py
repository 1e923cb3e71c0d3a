"""COCO detection and instance-segmentation metrics, through pycocotools.

The twelve summary numbers are ``COCOeval.stats`` exactly as ``COCOeval.summarize`` prints them
(Lin et al., "Microsoft COCO", ECCV 2014; http://cocodataset.org/#detection-eval): AP over IoU
0.50:0.05:0.95, AP50, AP75, AP for small / medium / large objects (area < 32², 32²..96², > 96²),
AR with 1, 10 and 100 detections per image, and AR for small / medium / large objects. We do not
reimplement any of it: pycocotools is the reference every paper's number comes from.
"""

from __future__ import annotations

import contextlib
import copy
import io as _io
from typing import Any

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

COCO_KEYS: tuple[str, ...] = (
    "AP",
    "AP50",
    "AP75",
    "APs",
    "APm",
    "APl",
    "AR1",
    "AR10",
    "AR100",
    "ARs",
    "ARm",
    "ARl",
)
"""Names of ``COCOeval.stats[0:12]``, in order."""

IOU_TYPES: tuple[str, ...] = ("bbox", "segm")


def coco_from_dict(dataset: dict[str, Any]) -> COCO:
    """A pycocotools ``COCO`` index over an in-memory COCO dict (no file, nothing printed)."""
    coco = COCO()
    coco.dataset = copy.deepcopy(dataset)
    with contextlib.redirect_stdout(_io.StringIO()):
        coco.createIndex()
    return coco


def results_for(results: list[dict[str, Any]], iou_type: str) -> list[dict[str, Any]]:
    """Copies of ``results`` shaped for ``COCO.loadRes`` and ``iou_type``.

    ``loadRes`` takes its branch from the first entry and then mutates every entry, so each entry
    gets the same keys: for ``segm`` the box is dropped (as detectron2 does), so that areas come
    from the masks; for ``bbox`` the mask is dropped and pycocotools derives the area from the box.
    """
    out = []
    for r in results:
        r = {
            k: copy.deepcopy(v)
            for k, v in r.items()
            if k in ("image_id", "category_id", "score", "bbox", "segmentation")
        }
        if iou_type == "segm":
            r.pop("bbox", None)
            if "segmentation" not in r:
                raise ValueError("segm evaluation needs a 'segmentation' in every result")
        else:
            r.pop("segmentation", None)
            if "bbox" not in r:
                raise ValueError("bbox evaluation needs a 'bbox' in every result")
        out.append(r)
    return out


def coco_metrics(
    gt: COCO, results: list[dict[str, Any]], iou_type: str, img_ids: list[int] | None = None
) -> dict[str, float | None]:
    """The 12 COCO summary metrics of ``results`` (COCO results format) against ``gt``.

    ``results`` must already be validated (known image and category ids, finite numbers); they are
    not modified. An empty list is valid and scores 0 everywhere. A metric that COCO reports as -1
    (no ground truth in that area range) is returned as ``None``: absent, not zero.
    """
    if iou_type not in IOU_TYPES:
        raise ValueError(f"iou_type must be one of {IOU_TYPES}, got {iou_type!r}")
    quiet = _io.StringIO()
    with contextlib.redirect_stdout(quiet):
        if results:
            dt = gt.loadRes(results_for(results, iou_type))
        else:  # loadRes cannot take an empty list (it reads anns[0]); an empty detection set is valid
            dt = COCO()
            dt.dataset = {
                "images": list(gt.dataset["images"]),
                "categories": list(gt.dataset["categories"]),
                "annotations": [],
            }
            dt.createIndex()
        ev = COCOeval(gt, dt, iou_type)
        ev.params.imgIds = sorted(img_ids if img_ids is not None else gt.getImgIds())
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    stats = np.asarray(ev.stats, dtype=np.float64)
    return {k: (None if s < 0 else float(s)) for k, s in zip(COCO_KEYS, stats, strict=True)}
