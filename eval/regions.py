"""Semantic-region metrics (background / pickable / unpickable), as mmsegmentation defines them.

mmsegmentation (``mmseg/evaluation/metrics/iou_metric.py``, ``intersect_and_union`` and
``total_area_to_metrics``) accumulates, over the whole dataset, the per-class areas of intersection,
union, prediction and label, with pixels whose label is the ignore index removed first. From them:
- aAcc (our ``PA``) = sum of intersections / sum of labelled pixels (overall pixel accuracy);
- Acc per class (our ``PA_per_class``) = intersection / label area: the "PA of pickable /
  unpickable region" of seed 001 Table 4;
- IoU per class = intersection / union, and mIoU = its mean over classes, skipping classes absent
  from both prediction and truth (union 0 gives NaN, which the mean ignores).

Everything here comes from one (C, C) confusion matrix ``cm[true, pred]`` summed over images, which
holds exactly those areas: intersection = diagonal, label area = row sums, prediction = column sums.
"""

from __future__ import annotations

import numpy as np

from parceldata.schema import REGION_NAMES

NUM_CLASSES = len(REGION_NAMES)
IGNORE_INDEX = 255


def confusion_matrix(
    gt: np.ndarray, pred: np.ndarray, num_classes: int = NUM_CLASSES, ignore_index: int | None = IGNORE_INDEX
) -> np.ndarray:
    """(C, C) int64 confusion matrix ``cm[true, pred]`` of one image.

    ``gt`` and ``pred`` are (H, W) integer class maps of the same shape. Pixels where ``gt`` equals
    ``ignore_index`` are skipped. Any other value outside ``0..C-1`` in either map is an error.
    Uses one ``np.bincount`` over ``C * gt + pred`` (vectorised; see :func:`confusion_matrix_naive`).
    """
    gt = np.asarray(gt)
    pred = np.asarray(pred)
    if gt.shape != pred.shape or gt.ndim != 2:
        raise ValueError(f"gt {gt.shape} and pred {pred.shape} must be (H, W) of the same shape")
    keep = None if ignore_index is None else gt != ignore_index
    g = gt if keep is None or keep.all() else gt[keep]
    p = pred if keep is None or keep.all() else pred[keep]
    if g.size and (int(g.max()) >= num_classes or int(g.min()) < 0):
        raise ValueError(f"gt has values outside 0..{num_classes - 1}")
    if p.size and (int(p.max()) >= num_classes or int(p.min()) < 0):
        raise ValueError(f"pred has values outside 0..{num_classes - 1}")
    # For C <= 15 the combined index fits a uint8, which keeps the temporary small and bincount fast.
    dtype = np.uint8 if num_classes * num_classes <= 256 else np.int64
    idx = g.astype(dtype, copy=False).ravel() * dtype(num_classes) + p.astype(dtype, copy=False).ravel()
    return (
        np.bincount(idx, minlength=num_classes * num_classes)
        .reshape(num_classes, num_classes)
        .astype(np.int64)
    )


def confusion_matrix_naive(
    gt: np.ndarray, pred: np.ndarray, num_classes: int = NUM_CLASSES, ignore_index: int | None = IGNORE_INDEX
) -> np.ndarray:
    """The same matrix by a plain per-pixel Python loop: the reference the fast one is tested against."""
    cm = np.zeros((num_classes, num_classes), np.int64)
    h, w = gt.shape
    for r in range(h):
        for c in range(w):
            t = int(gt[r, c])
            if ignore_index is not None and t == ignore_index:
                continue
            cm[t, int(pred[r, c])] += 1
    return cm


def region_metrics(cm: np.ndarray, class_names: tuple[str, ...] = REGION_NAMES) -> dict[str, object]:
    """PA, per-class PA, per-class IoU and MIoU from a dataset-accumulated (C, C) confusion matrix.

    Returns ``{"PA": float | None, "PA_per_class": {name: float | None}, "IoU_per_class": {...},
    "MIoU": float | None}``. A class with no labelled pixels has per-class PA ``None``; a class absent
    from both prediction and truth has IoU ``None`` and is left out of the mean (mmsegmentation).
    """
    cm = np.asarray(cm, dtype=np.float64)
    if cm.ndim != 2 or cm.shape[0] != cm.shape[1] or cm.shape[0] != len(class_names):
        raise ValueError(f"cm must be ({len(class_names)}, {len(class_names)}), got {cm.shape}")
    inter = np.diag(cm)
    label = cm.sum(axis=1)
    predicted = cm.sum(axis=0)
    union = label + predicted - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = inter / label
        iou = inter / union
    total = label.sum()

    def opt(x: float) -> float | None:
        return None if not np.isfinite(x) else float(x)

    valid = np.isfinite(iou)
    return {
        "PA": float(inter.sum() / total) if total else None,
        "PA_per_class": {n: opt(a) for n, a in zip(class_names, acc, strict=True)},
        "IoU_per_class": {n: opt(v) for n, v in zip(class_names, iou, strict=True)},
        "MIoU": float(iou[valid].mean()) if valid.any() else None,
    }
