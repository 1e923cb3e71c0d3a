"""Keypoint normalised mean error (NME), seed 000 section 3.2 (Fig. 13).

Seed 000 reports the NME of its four picking-rectangle keypoints without stating the normaliser.
Here it is fixed as the **diagonal of the parcel's sorting face**: the diagonal sqrt(w² + h²) of the
tight box (pixel edges) around the complete (amodal) sorting-face mask, or around the visible face
when no complete face is known. So

    NME = mean over matched parcels i and labelled keypoints k of  ||p̂_ik − p_ik||₂ / d_i

with p in pixels (u, v) and d_i the face diagonal in pixels: NME = 0.1 means the keypoints are off
by a tenth of the face's size on average. Keypoints with ground-truth visibility 0 (not labelled)
are skipped; occluded-but-labelled ones (visibility 1) count, because the corners of the picking
rectangle are defined whether or not they are seen.
"""

from __future__ import annotations

import numpy as np


def face_diagonal_px(bbox_xywh: tuple[float, float, float, float] | np.ndarray) -> float:
    """Diagonal in pixels of a COCO [x, y, w, h] box."""
    b = np.asarray(bbox_xywh, dtype=np.float64).reshape(4)
    return float(np.hypot(b[2], b[3]))


def keypoint_errors(pred: np.ndarray, gt: np.ndarray, visibility: np.ndarray, norm: np.ndarray) -> np.ndarray:
    """Per-keypoint normalised errors of the labelled keypoints, flattened.

    ``pred`` and ``gt`` are (N, K, 2) pixel (u, v); ``visibility`` (N, K) COCO flags of the truth
    (0 = not labelled: skipped); ``norm`` (N,) face diagonals in pixels (> 0).
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    vis = np.asarray(visibility)
    norm = np.asarray(norm, dtype=np.float64).reshape(-1)
    if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[2] != 2:
        raise ValueError(f"pred {pred.shape} and gt {gt.shape} must both be (N, K, 2)")
    if vis.shape != pred.shape[:2] or norm.shape != (pred.shape[0],):
        raise ValueError(f"visibility must be {pred.shape[:2]} and norm ({pred.shape[0]},)")
    if np.any(norm <= 0) or not np.isfinite(norm).all():
        raise ValueError("face diagonals must be positive and finite")
    err = np.linalg.norm(pred - gt, axis=2) / norm[:, None]
    return err[vis > 0]


def keypoint_nme(pred: np.ndarray, gt: np.ndarray, visibility: np.ndarray, norm: np.ndarray) -> float | None:
    """NME normalised by the face diagonal (see the module docstring); ``None`` with no labelled keypoint."""
    e = keypoint_errors(pred, gt, visibility, norm)
    return float(e.mean()) if e.size else None
