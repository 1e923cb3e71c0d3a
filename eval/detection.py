"""Detection precision, recall and F1 at one operating point, and ROC AUC over scores.

Definitions:
- Matching is COCO's greedy rule (pycocotools ``COCOeval.evaluateImg``) at one IoU threshold: per
  image and category, detections in descending score order (stable sort) each take the unmatched
  ground truth of highest IoU >= the threshold. A detection matched to nothing is a false positive;
  a ground truth left unmatched is a false negative. Crowd ground truth (``iscrowd = 1``) is never
  a false negative, and a detection that only overlaps a crowd region is ignored (neither TP nor FP).
- Precision = TP / (TP + FP), recall = TP / (TP + FN), F1 = 2PR / (P + R) at a score threshold and
  IoU 0.5: seed 001 Table 2 (precision and recall of the detector), seed 002 section 4.1 (F1).
- ROC AUC (seed 002 Fig. 9): every detection is a sample whose label is "matched at IoU 0.5" and
  whose score is its confidence; the AUC is the probability that a true detection outscores a false
  one (ties count 1/2), i.e. the Mann-Whitney U statistic divided by n_pos * n_neg.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np
from pycocotools import mask as mask_utils
from scipy.stats import mannwhitneyu


@dataclass(frozen=True)
class Matches:
    """The outcome of greedy matching over a whole set of images."""

    dt_scores: np.ndarray  # (D,) float, every non-ignored detection
    dt_matched: np.ndarray  # (D,) bool, True = true positive
    n_gt: int  # non-crowd ground-truth objects
    pairs: tuple[tuple[int, int], ...]  # (result index, gt annotation index) of every TP


def box_iou_xywh(dt: np.ndarray, gt: np.ndarray, gt_crowd: np.ndarray | None = None) -> np.ndarray:
    """(D, G) IoU of COCO [x, y, w, h] boxes (pixel edges), by pycocotools ``maskUtils.iou``.

    For a crowd ground truth the "IoU" is intersection over the detection's area, as in COCO.
    """
    dt = np.asarray(dt, dtype=np.float64).reshape(-1, 4)
    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 4)
    if len(dt) == 0 or len(gt) == 0:
        return np.zeros((len(dt), len(gt)))
    crowd = np.zeros(len(gt), np.uint8) if gt_crowd is None else np.asarray(gt_crowd, np.uint8)
    return np.asarray(mask_utils.iou(dt, gt, crowd), dtype=np.float64).reshape(len(dt), len(gt))


def _rle(seg: Any, h: int, w: int) -> dict[str, Any]:
    """A COCO segmentation (compressed RLE with str or bytes counts, uncompressed RLE, or polygons)
    as one compressed RLE, as pycocotools' ``COCO.annToRLE`` does."""
    if isinstance(seg, list):
        return mask_utils.merge(mask_utils.frPyObjects(seg, h, w))
    if isinstance(seg, dict) and isinstance(seg.get("counts"), list):
        return mask_utils.frPyObjects(seg, h, w)
    counts = seg["counts"]
    return {"size": list(seg["size"]), "counts": counts.encode("ascii") if isinstance(counts, str) else counts}


def mask_iou(dt_segs: list[Any], gt_segs: list[Any], h: int, w: int,
             gt_crowd: np.ndarray | None = None) -> np.ndarray:
    """(D, G) mask IoU of COCO segmentations on an ``h`` x ``w`` image, by pycocotools ``maskUtils.iou``
    (for a crowd ground truth: intersection over the detection's area, as in COCO)."""
    if len(dt_segs) == 0 or len(gt_segs) == 0:
        return np.zeros((len(dt_segs), len(gt_segs)))
    crowd = np.zeros(len(gt_segs), np.uint8) if gt_crowd is None else np.asarray(gt_crowd, np.uint8)
    d = [_rle(s, h, w) for s in dt_segs]
    g = [_rle(s, h, w) for s in gt_segs]
    return np.asarray(mask_utils.iou(d, g, crowd), dtype=np.float64).reshape(len(d), len(g))


def greedy_match(
    iou: np.ndarray, scores: np.ndarray, iou_threshold: float, gt_crowd: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """COCO's greedy matching for one image and category.

    ``iou`` is (D, G), ``scores`` (D,). Returns ``(dt_to_gt, dt_ignored)``: (D,) int index of the
    matched ground truth or -1, and (D,) bool for detections matched to a crowd region. Detections
    are visited in descending score order (stable, as pycocotools' mergesort); each takes the
    unmatched non-crowd ground truth of highest IoU >= ``iou_threshold``, else a crowd region.
    """
    iou = np.asarray(iou, dtype=np.float64)
    d, g = iou.shape
    crowd = np.zeros(g, bool) if gt_crowd is None else np.asarray(gt_crowd, bool)
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="mergesort")
    # pycocotools visits non-crowd ground truth first, so a crowd is taken only when no regular one fits.
    g_order = np.argsort(crowd, kind="mergesort")
    taken = np.zeros(g, bool)
    dt_to_gt = np.full(d, -1, dtype=np.int64)
    ignored = np.zeros(d, bool)
    thr = min(iou_threshold, 1 - 1e-10)
    for i in order:
        best, best_iou = -1, thr
        for j in g_order:
            if taken[j] and not crowd[j]:
                continue
            if best > -1 and not crowd[best] and crowd[j]:
                break  # a regular match beats any crowd region
            if iou[i, j] < best_iou:
                continue
            best, best_iou = int(j), iou[i, j]
        if best == -1:
            continue
        if crowd[best]:
            ignored[i] = True
        else:
            taken[best] = True
            dt_to_gt[i] = best
    return dt_to_gt, ignored


def match_coco(
    gt: dict[str, Any],
    results: list[dict[str, Any]],
    *,
    iou_threshold: float = 0.5,
    score_threshold: float = 0.0,
    iou_type: str = "bbox",
) -> Matches:
    """Greedy matching of COCO ``results`` against the COCO dict ``gt``, per image and category, by box
    IoU (``iou_type="bbox"``) or mask IoU (``"segm"``).

    Results with a score below ``score_threshold`` are dropped first. Every result needs a ``bbox``;
    with ``"segm"`` every result and ground truth needs a ``segmentation``.
    """
    if iou_type not in ("bbox", "segm"):
        raise ValueError(f"iou_type must be 'bbox' or 'segm', got {iou_type!r}")
    sizes = {int(i["id"]): (int(i["height"]), int(i["width"])) for i in gt.get("images", [])}
    gt_by: dict[tuple[int, int], list[int]] = defaultdict(list)
    for k, a in enumerate(gt["annotations"]):
        gt_by[(a["image_id"], a["category_id"])].append(k)
    dt_by: dict[tuple[int, int], list[int]] = defaultdict(list)
    for k, r in enumerate(results):
        if r["score"] >= score_threshold:
            dt_by[(r["image_id"], r["category_id"])].append(k)
    scores, matched, pairs = [], [], []
    n_gt = sum(1 for a in gt["annotations"] if not a.get("iscrowd", 0))
    for key, d_idx in dt_by.items():
        g_idx = gt_by.get(key, [])
        g_boxes = np.array([gt["annotations"][k]["bbox"] for k in g_idx], np.float64).reshape(-1, 4)
        crowd = np.array([bool(gt["annotations"][k].get("iscrowd", 0)) for k in g_idx], bool)
        d_boxes = np.array([results[k]["bbox"] for k in d_idx], np.float64).reshape(-1, 4)
        s = np.array([results[k]["score"] for k in d_idx], np.float64)
        if iou_type == "segm":
            h, w = sizes[int(key[0])]
            iou = mask_iou([results[k]["segmentation"] for k in d_idx],
                           [gt["annotations"][k]["segmentation"] for k in g_idx], h, w, crowd)
        else:
            iou = box_iou_xywh(d_boxes, g_boxes, crowd)
        to_gt, ignored = greedy_match(iou, s, iou_threshold, crowd)
        for i, k in enumerate(d_idx):
            if ignored[i]:
                continue
            scores.append(s[i])
            matched.append(to_gt[i] >= 0)
            if to_gt[i] >= 0:
                pairs.append((k, g_idx[int(to_gt[i])]))
    return Matches(
        dt_scores=np.asarray(scores, np.float64),
        dt_matched=np.asarray(matched, bool),
        n_gt=n_gt,
        pairs=tuple(pairs),
    )


def precision_recall_f1(tp: int, fp: int, fn: int) -> dict[str, float | None]:
    """Precision TP/(TP+FP), recall TP/(TP+FN) and F1 = 2PR/(P+R); ``None`` where undefined (0/0).

    Seed 001 Table 2; seed 002 section 4.1.
    """
    if min(tp, fp, fn) < 0:
        raise ValueError("counts must be >= 0")
    p = tp / (tp + fp) if tp + fp else None
    r = tp / (tp + fn) if tp + fn else None
    f1 = None
    if p is not None and r is not None:
        f1 = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return {"precision": p, "recall": r, "F1": f1}


def roc_auc(labels: np.ndarray, scores: np.ndarray) -> float | None:
    """Area under the ROC curve of binary ``labels`` (N,) ranked by ``scores`` (N,).

    Equals P(score of a positive > score of a negative) + 1/2 P(tie), computed as the Mann-Whitney
    U statistic (scipy) over n_pos * n_neg. ``None`` when either class is empty (seed 002 Fig. 9).
    """
    y = np.asarray(labels, dtype=bool).reshape(-1)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if y.shape != s.shape:
        raise ValueError(f"labels {y.shape} and scores {s.shape} differ in length")
    if not np.isfinite(s).all():
        raise ValueError("scores contain NaN or infinity")
    pos, neg = s[y], s[~y]
    if len(pos) == 0 or len(neg) == 0:
        return None
    u = mannwhitneyu(pos, neg, alternative="two-sided", method="asymptotic").statistic
    return float(u) / (len(pos) * len(neg))


def detection_metrics(
    gt: dict[str, Any],
    results: list[dict[str, Any]],
    *,
    score_threshold: float = 0.5,
    iou_threshold: float = 0.5,
    iou_type: str = "bbox",
) -> dict[str, float | None]:
    """Precision, recall and F1 at ``score_threshold`` and ``iou_threshold``, and ROC AUC over all scores,
    matching by box IoU or, with ``iou_type="segm"``, mask IoU.

    The AUC uses every detection (no score threshold): it measures the ranking, not one operating point.
    """
    m = match_coco(gt, results, iou_threshold=iou_threshold, score_threshold=score_threshold, iou_type=iou_type)
    tp = int(m.dt_matched.sum())
    out = precision_recall_f1(tp, int((~m.dt_matched).sum()), m.n_gt - tp)
    all_m = match_coco(gt, results, iou_threshold=iou_threshold, score_threshold=-np.inf, iou_type=iou_type)
    out["ROC_AUC"] = roc_auc(all_m.dt_matched, all_m.dt_scores)
    return out
