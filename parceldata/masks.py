"""Binary masks <-> COCO RLE, through pycocotools."""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

from parceldata.schema import Rle


def encode(mask: np.ndarray) -> Rle:
    """Encode an (H, W) boolean mask as COCO RLE."""
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {mask.shape}")
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return Rle(size=(int(rle["size"][0]), int(rle["size"][1])), counts=rle["counts"].decode("ascii"))


def to_coco(rle: Rle) -> dict:
    """The pycocotools dict form ({'size': [h, w], 'counts': bytes})."""
    return {"size": [rle.size[0], rle.size[1]], "counts": rle.counts.encode("ascii")}


def to_json(rle: Rle) -> dict:
    """The JSON form COCO files use ({'size': [h, w], 'counts': str})."""
    return {"size": [rle.size[0], rle.size[1]], "counts": rle.counts}


def decode(rle: Rle) -> np.ndarray:
    """Decode to an (H, W) boolean mask."""
    return mask_utils.decode(to_coco(rle)).astype(bool)


def area(rle: Rle) -> int:
    return int(mask_utils.area(to_coco(rle)))


def bbox(rle: Rle) -> tuple[float, float, float, float]:
    """COCO [x, y, w, h] measuring pixel edges: a single pixel (r, c) gives [c, r, 1, 1]."""
    x, y, w, h = mask_utils.toBbox(to_coco(rle)).tolist()
    return (float(x), float(y), float(w), float(h))


def bbox_of_mask(mask: np.ndarray) -> tuple[float, float, float, float]:
    """Tight COCO box of a boolean mask, (0, 0, 0, 0) if empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return (0.0, 0.0, 0.0, 0.0)
    cols = np.flatnonzero(mask.any(axis=0))
    return (float(cols[0]), float(rows[0]), float(cols[-1] - cols[0] + 1), float(rows[-1] - rows[0] + 1))
