"""Binary masks <-> COCO RLE, through pycocotools."""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

from parceldata.schema import Rle


def encode(mask: np.ndarray) -> Rle:
    """Encode an (H, W) boolean mask as COCO RLE."""
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {mask.shape}")
    m = np.asarray(mask)
    rows = np.flatnonzero(m.any(axis=1))
    # pycocotools reads a column-major uint8 array; only the mask's bounding rows and columns are
    # copied into a zeroed one (the same RLE as converting the whole mask, for a fraction of the copy).
    fortran = np.zeros(m.shape, np.uint8, order="F")
    if rows.size:
        cols = np.flatnonzero(m.any(axis=0))
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        fortran[r0:r1, c0:c1] = m[r0:r1, c0:c1]  # cast as astype(np.uint8) would
    rle = mask_utils.encode(fortran)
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


def rasterize_triangles(uv: np.ndarray, height: int, width: int) -> np.ndarray:
    """(T, 3, 2) pixel-space triangles -> (H, W) bool mask of pixels whose centre lies inside one.

    Pixel (r, c) has its centre at (u, v) = (c, r). Each triangle is cut by the rows through pixel
    centres; each cut gives a span of columns, and the spans are summed into a difference array
    (vectorised over all triangles at once; written here because OpenCV's polygon fill marks every
    pixel an edge touches, not only those whose centre is inside).
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 3, 2)
    mask = np.zeros((height, width), bool)
    if len(uv) == 0:
        return mask
    vmin = np.ceil(uv[:, :, 1].min(axis=1) - 1e-9)
    vmax = np.floor(uv[:, :, 1].max(axis=1) + 1e-9)
    r0 = np.clip(vmin, 0, height - 1).astype(np.int64)
    r1 = np.clip(vmax, 0, height - 1).astype(np.int64)
    ok = (vmax >= 0) & (vmin <= height - 1) & (r1 >= r0)
    tri_idx = np.flatnonzero(ok)
    if tri_idx.size == 0:
        return mask
    counts = r1[tri_idx] - r0[tri_idx] + 1
    t = np.repeat(tri_idx, counts)
    rows = np.repeat(r0[tri_idx], counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
    y = rows.astype(np.float64)
    lo = np.full(len(t), np.inf)
    hi = np.full(len(t), -np.inf)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        pa, pb = uv[t, a], uv[t, b]
        dv = pb[:, 1] - pa[:, 1]
        ymin, ymax = np.minimum(pa[:, 1], pb[:, 1]), np.maximum(pa[:, 1], pb[:, 1])
        cross = (y >= ymin - 1e-9) & (y <= ymax + 1e-9)
        flat = np.abs(dv) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(flat, pa[:, 0], pa[:, 0] + (y - pa[:, 1]) * (pb[:, 0] - pa[:, 0]) / np.where(flat, 1, dv))
        lo = np.where(cross, np.minimum(lo, x), lo)
        hi = np.where(cross, np.maximum(hi, x), hi)
        lo = np.where(cross & flat, np.minimum(lo, np.minimum(pa[:, 0], pb[:, 0])), lo)
        hi = np.where(cross & flat, np.maximum(hi, np.maximum(pa[:, 0], pb[:, 0])), hi)
    c0 = np.clip(np.ceil(lo - 1e-9), 0, width).astype(np.int64)
    c1 = np.clip(np.floor(hi + 1e-9), -1, width - 1).astype(np.int64)
    keep = np.isfinite(lo) & (c1 >= c0)
    if not keep.any():
        return mask
    rows, c0, c1 = rows[keep], c0[keep], c1[keep]
    # The difference array spans only the spans' bounding window (a parcel covers a small part of
    # the image, and the canvas of labels.projected_area_px can be far larger than the image).
    ra, rb, ca, cb = int(rows.min()), int(rows.max()) + 1, int(c0.min()), int(c1.max()) + 1
    shape = (rb - ra, cb - ca + 1)
    n = shape[0] * shape[1]
    starts = np.bincount((rows - ra) * shape[1] + (c0 - ca), minlength=n)
    ends = np.bincount((rows - ra) * shape[1] + (c1 + 1 - ca), minlength=n)
    diff = (starts - ends).reshape(shape)
    mask[ra:rb, ca:cb] = np.cumsum(diff[:, :cb - ca], axis=1) > 0
    return mask
