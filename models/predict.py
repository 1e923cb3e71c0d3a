"""Model outputs -> the COCO results format that ``parceldata evaluate`` reads (datasets/README.md,
"Predictions format"): ``image_id``, ``category_id``, ``score``, ``bbox`` [x, y, w, h] in pixel
edges and, for instance models, ``segmentation`` (compressed RLE of the visible mask)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from pycocotools import mask as mask_utils

from parceldata.datasets import DetectionDataset, detection_collate, make_loader


def to_results(output: dict[str, torch.Tensor], image_id: int, *, mask_threshold: float = 0.5) -> list[dict[str, Any]]:
    """One image's detections as results entries (boxes clipped to be finite, w and h >= 0)."""
    boxes = output["boxes"].detach().cpu().double().numpy().reshape(-1, 4)
    scores = output["scores"].detach().cpu().double().numpy().reshape(-1)
    labels = output["labels"].detach().cpu().numpy().reshape(-1)
    masks = output.get("masks")
    out = []
    for k in range(len(boxes)):
        x0, y0, x1, y1 = (float(v) for v in boxes[k])
        if not np.isfinite([x0, y0, x1, y1, scores[k]]).all():
            continue
        bbox = [round(x0, 3), round(y0, 3), round(max(0.0, x1 - x0), 3), round(max(0.0, y1 - y0), 3)]
        r: dict[str, Any] = {"image_id": int(image_id), "category_id": int(labels[k]),
                             "score": round(float(scores[k]), 6), "bbox": bbox}
        if masks is not None:
            m = (masks[k, 0] >= mask_threshold).cpu().numpy().astype(np.uint8)
            rle = mask_utils.encode(np.asfortranarray(m))
            r["segmentation"] = {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")}
        out.append(r)
    return out


@torch.no_grad()
def predict_dataset(model: torch.nn.Module, ds: DetectionDataset, *, device: str = "cpu", batch_size: int = 4,
                    progress=lambda it, total: it) -> list[dict[str, Any]]:
    """Run ``model`` (eval mode) over ``ds`` in order; the results list of every image."""
    was_training = model.training
    model.eval()
    loader = make_loader(ds, batch_size=batch_size, seed=0, shuffle=False, collate_fn=detection_collate)
    results: list[dict[str, Any]] = []
    for images, targets in progress(loader, len(loader)):
        outputs = model([im.to(device) for im in images])
        for o, t in zip(outputs, targets):
            results.extend(to_results(o, int(t["image_id"])))
    model.train(was_training)
    return results
