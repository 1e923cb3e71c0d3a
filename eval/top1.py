"""TOP1 precision of graspable-region proposals (seed 004, section 4.2).

Seed 004: "Among the detected graspable regions, the one with the largest area is designated as
TOP1. If the center pixel of a proposal is manually labeled as a suction-cup graspable area, it's
considered a true positive (TP) ... Precision(TOP1) = TP / (TP + FP)."

Choices the paper leaves open, fixed here:
- a "detected graspable region" is an 8-connected component of the predicted pickable class;
- its centre is the component pixel farthest from the component's border (the maximum of the L2
  distance transform, ties broken by the first pixel in row-major order), so the centre always lies
  inside the region even when it is not convex (a centroid may fall outside an L-shaped region);
- an image with no predicted graspable pixel contributes neither a TP nor an FP.
"""

from __future__ import annotations

import cv2
import numpy as np

from parceldata.schema import REGION_PICKABLE


def graspable_truth(
    regions: np.ndarray, instances: np.ndarray, pickable_ids: set[int] | list[int]
) -> np.ndarray:
    """(H, W) bool ground-truth graspable map: the pickable region of parcels whose ``pickable`` flag is set.

    This is ParcelNet's "graspable area" (seed 004's 3-level map), derived from the regions map and the
    per-parcel flag as DESIGN.md says: a visible sorting face of a parcel that fails the pick rule is
    not graspable.
    """
    if regions.shape != instances.shape:
        raise ValueError(f"regions {regions.shape} and instances {instances.shape} differ in size")
    ids = np.fromiter(sorted(set(int(i) for i in pickable_ids)), dtype=np.int64)
    return (regions == REGION_PICKABLE) & np.isin(instances, ids)


def _largest_component(mask: np.ndarray) -> tuple[np.ndarray, tuple[int, int]] | None:
    """The largest 8-connected component of ``mask`` cropped to its bounding box, and the crop's
    (row, col) offset; None if ``mask`` is empty. Ties in area go to the component whose first pixel
    comes first in row-major order (OpenCV labels components in that order)."""
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return None
    _, lab, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y = stats[k, cv2.CC_STAT_LEFT], stats[k, cv2.CC_STAT_TOP]
    w, h = stats[k, cv2.CC_STAT_WIDTH], stats[k, cv2.CC_STAT_HEIGHT]
    return lab[y : y + h, x : x + w] == k, (int(y), int(x))


def largest_region(mask: np.ndarray) -> np.ndarray | None:
    """(H, W) bool mask of the largest 8-connected component of ``mask``, or None if it is empty."""
    found = _largest_component(mask)
    if found is None:
        return None
    crop, (y, x) = found
    out = np.zeros(np.shape(mask), dtype=bool)
    out[y : y + crop.shape[0], x : x + crop.shape[1]] = crop
    return out


def region_centre(region: np.ndarray) -> tuple[int, int]:
    """(row, col) of the region pixel farthest from the region's border (L2 distance-transform maximum).

    The image border counts as outside the region; ties go to the first pixel in row-major order.
    The returned pixel always belongs to ``region``.
    """
    m = np.asarray(region, dtype=bool)
    if not m.any():
        raise ValueError("empty region has no centre")
    padded = np.pad(m.astype(np.uint8), 1)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    r, c = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return int(r), int(c)


def top1_hit(pred_graspable: np.ndarray, gt_graspable: np.ndarray) -> bool | None:
    """One image: is the centre of the largest predicted graspable region graspable in the truth?

    Both maps are (H, W) bool. ``None`` when nothing was predicted graspable (no proposal). The
    distance transform runs on the region's bounding box only (padded by one pixel, so the result is
    the same as on the whole image, where everything outside the box is background anyway).
    """
    if pred_graspable.shape != gt_graspable.shape:
        raise ValueError(f"prediction {pred_graspable.shape} and truth {gt_graspable.shape} differ in size")
    found = _largest_component(pred_graspable)
    if found is None:
        return None
    crop, (y, x) = found
    r, c = region_centre(crop)
    return bool(gt_graspable[y + r, x + c])


def top1_precision(hits: list[bool | None]) -> float | None:
    """TP / (TP + FP) over images (seed 004, section 4.2); images without a proposal are skipped."""
    scored = [h for h in hits if h is not None]
    return (sum(scored) / len(scored)) if scored else None
