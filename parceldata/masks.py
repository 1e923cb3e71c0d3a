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
    """Decode to an (H, W) boolean mask.

    Raises ValueError when the counts do not cover exactly height x width pixels: pycocotools'
    decoder leaves the rest of the mask uninitialised for short counts (random pixels), so they are
    checked first.
    """
    h, w = rle.size
    runs = rle_run_lengths(rle.counts)
    if runs.size == 0 or int(runs.min()) < 0 or int(runs.sum()) != h * w:
        raise ValueError(f"RLE counts cover {int(runs.sum())} pixels (negative runs: {int((runs < 0).sum())}), "
                         f"not the {h}x{w} mask's {h * w}")
    return mask_utils.decode(to_coco(rle)).astype(bool)


def rle_run_lengths(counts: str) -> np.ndarray:
    """Run lengths of a COCO compressed RLE string, checked, without decoding the mask.

    A port of pycocotools' ``rleFrString`` (maskApi.c), vectorised with numpy. We parse it ourselves
    because pycocotools does not validate the string: its decoder writes past the mask for corrupt
    counts (and leaves the mask uninitialised for short ones), so bad counts must be refused before
    pycocotools sees them.
    Raises ValueError for characters outside the alphabet or a truncated last value.
    """
    c = np.frombuffer(counts.encode("ascii", errors="replace"), dtype=np.uint8).astype(np.int64) - 48
    if c.size == 0:
        return np.zeros(0, np.int64)
    if c.min() < 0 or c.max() > 63:
        raise ValueError("characters outside the RLE alphabet ('0'..'o')")
    end = (c & 0x20) == 0  # a character without the continuation bit ends a value
    if not end[-1]:
        raise ValueError("the last value is truncated")
    gid = np.concatenate([[0], np.cumsum(end)[:-1]])
    starts = np.flatnonzero(np.concatenate([[True], end[:-1]]))
    k = np.arange(c.size) - starts[gid]
    if k.max() > 9:
        raise ValueError("a value is longer than 50 bits")
    x = np.zeros(int(gid[-1]) + 1, np.int64)
    np.add.at(x, gid, (c & 0x1F) << (5 * k))
    last = np.flatnonzero(end)
    neg = (c[last] & 0x10) != 0  # sign bit of the last 5-bit group
    x[neg] -= np.left_shift(1, 5 * (k[last][neg] + 1))
    # Values from the third on are deltas against the value two places before (maskApi.c).
    out = x.copy()
    out[2::2] = np.cumsum(x[2::2])
    out[1::2] = np.cumsum(x[1::2])
    out[0] = x[0]
    return out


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
