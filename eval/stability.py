"""System stability of a picking sequence and the sorting success rate (seed 001, section 3.3).

Seed 001: "We recorded the positions of other parcels in the two frames of images before and after
sorting, and calculated the IOU of bounding boxes of the corresponding parcels. The parameter overlap
was set to 0.7. When the IOU exceeded the set overlap, the selection was considered to be stable.
By 300 tests, the MAP in Table 6 could be obtained." And: "If the robot with suction completed all
sorting tasks, it was considered a successful sorting."

Definitions used here:
- per pick: the share of the *other* parcels (all parcels seen before the pick except the picked one)
  whose box IoU between before and after is >= 0.7; a parcel missing after the pick (fell out of
  view) counts as moved (IoU 0). A pick with no other parcel has no share and is left out;
- Table 6's "MAP" (``stability_map``): the mean of the per-pick shares over all picks;
- ``stable_pick_rate``: the share of picks that moved no other parcel at all;
- sorting success rate per pick: successful picks / attempted picks; per round: rounds in which every
  parcel was sorted / rounds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

STABLE_IOU = 0.7  # seed 001 section 3.3, "the parameter overlap was set to 0.7"


def paired_box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) IoU of corresponding COCO [x, y, w, h] boxes in (N, 4) ``a`` and ``b``.

    Written out because pycocotools and torchvision only give the full (N, M) matrix; this is its
    diagonal (the tests check it against ``pycocotools.mask.iou``). Zero-area pairs give 0.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    if a.shape != b.shape:
        raise ValueError(f"box arrays {a.shape} and {b.shape} differ")
    iw = np.clip(np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = iw * ih
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return iou


def pick_stability(
    before: Mapping[int, Sequence[float]],
    after: Mapping[int, Sequence[float]],
    picked: int,
    iou_threshold: float = STABLE_IOU,
) -> float | None:
    """Share of the other parcels that stayed put through one pick (seed 001 section 3.3).

    ``before`` / ``after`` map instance id -> COCO box [x, y, w, h] in pixels, in the images taken
    before and after picking ``picked``. ``None`` when there was no other parcel.
    """
    others = [i for i in before if i != picked]
    if not others:
        return None
    missing = np.zeros(4)
    b = np.array([before[i] for i in others], dtype=np.float64)
    a = np.array([after[i] if i in after else missing for i in others], dtype=np.float64)
    return float((paired_box_iou(b, a) >= iou_threshold).mean())


def pick_stability_naive(
    before: Mapping[int, Sequence[float]],
    after: Mapping[int, Sequence[float]],
    picked: int,
    iou_threshold: float = STABLE_IOU,
) -> float | None:
    """The same share by a plain Python loop (the benchmark's reference point)."""
    stable = n = 0
    for i, (x, y, w, h) in before.items():
        if i == picked:
            continue
        n += 1
        if i not in after:
            continue
        x2, y2, w2, h2 = after[i]
        iw = max(0.0, min(x + w, x2 + w2) - max(x, x2))
        ih = max(0.0, min(y + h, y2 + h2) - max(y, y2))
        union = w * h + w2 * h2 - iw * ih
        if union > 0 and iw * ih / union >= iou_threshold:
            stable += 1
    return stable / n if n else None


def pick_stability_batch(
    before: np.ndarray,
    after: np.ndarray,
    others: np.ndarray,
    present_after: np.ndarray,
    iou_threshold: float = STABLE_IOU,
) -> np.ndarray:
    """:func:`pick_stability` for P picks at once, each with up to M other parcels (padded).

    ``before`` and ``after`` are (P, M, 4) COCO boxes; ``others`` (P, M) bool marks the real other
    parcels of each pick (False = padding); ``present_after`` (P, M) bool says whether that parcel was
    seen after the pick (absent counts as moved). Returns (P,) shares, NaN for a pick with no other.
    """
    b = np.asarray(before, dtype=np.float64)
    a = np.asarray(after, dtype=np.float64)
    others = np.asarray(others, dtype=bool)
    if b.shape != a.shape or b.ndim != 3 or b.shape[2] != 4 or others.shape != b.shape[:2]:
        raise ValueError(
            f"before {b.shape}, after {a.shape} must be (P, M, 4) and others {others.shape} (P, M)"
        )
    stable = paired_box_iou(b.reshape(-1, 4), a.reshape(-1, 4)).reshape(others.shape) >= iou_threshold
    stable &= others & np.asarray(present_after, dtype=bool)
    n = others.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, stable.sum(axis=1) / n, np.nan)


def stability_summary(shares: Sequence[float | None]) -> dict[str, float | None]:
    """Aggregate per-pick shares as seed 001 Table 6: ``stability_map`` (their mean) and
    ``stable_pick_rate`` (share of picks that moved nothing); picks with no share are left out."""
    s = np.array([x for x in shares if x is not None], dtype=np.float64)
    if s.size == 0:
        return {"stability_map": None, "stable_pick_rate": None}
    return {"stability_map": float(s.mean()), "stable_pick_rate": float((s >= 1.0).mean())}


@dataclass(frozen=True)
class RoundOutcome:
    """One sorting round (6-8 parcels in seed 001): how many parcels, how many picks tried and sorted."""

    n_parcels: int
    attempts: int
    sorted: int

    def __post_init__(self) -> None:
        if min(self.n_parcels, self.attempts, self.sorted) < 0 or self.sorted > min(
            self.attempts, self.n_parcels
        ):
            raise ValueError(f"inconsistent round: {self}")


def sorting_success(rounds: Sequence[RoundOutcome]) -> dict[str, float | None]:
    """Sorting success rate per pick (sorted / attempts) and per round (every parcel sorted / rounds)."""
    attempts = sum(r.attempts for r in rounds)
    return {
        "sorting_success_pick": (sum(r.sorted for r in rounds) / attempts) if attempts else None,
        "sorting_success_round": (sum(r.sorted == r.n_parcels for r in rounds) / len(rounds))
        if rounds
        else None,
    }
