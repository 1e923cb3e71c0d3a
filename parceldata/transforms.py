"""Augmentation pipelines that keep images, depth, masks, boxes and keypoints consistent.

Built on albumentations: depth and the regions map travel as extra "mask" targets (nearest
interpolation, so depth values are never blended across parcel edges, and no photometric change);
boxes are pascal_voc pixel edges; keypoints are (u, v) in the pixel-centre convention, which is the
one albumentations flips with (u' = W - 1 - u).

Randomness: a pipeline is reseeded per sample from (seed, epoch, index), so the augmentation a
sample receives depends on neither the worker that loads it nor the order of loading.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import albumentations as A


@dataclass(frozen=True)
class AugmentConfig:
    hflip: float = 0.5
    vflip: float = 0.0
    rotate90: float = 0.0
    brightness_contrast: float = 0.5  # probability of a brightness/contrast jitter (RGB only)
    scale_limit: float = 0.0  # random scale in [1 - s, 1 + s], 0 = off
    size: tuple[int, int] | None = None  # (width, height) to resize to, None = keep


class _Resize(A.Resize):
    """``A.Resize`` with keypoints in the pixel-centre convention.

    albumentations scales keypoints as u' = s u, which is right for pixel-edge coordinates; for
    pixel centres (pixel c spans [c - 0.5, c + 0.5]) the map is u' = s (u + 0.5) - 0.5.
    """

    def apply_to_keypoints(self, keypoints: np.ndarray, **params: object) -> np.ndarray:
        height, width = params["shape"][:2]  # type: ignore[index]
        out = np.array(super().apply_to_keypoints(keypoints, **params), copy=True)
        out[:, 0] += 0.5 * (self.width / width - 1.0)
        out[:, 1] += 0.5 * (self.height / height - 1.0)
        return out


def build_pipeline(cfg: AugmentConfig, *, train: bool) -> A.Compose:
    """An albumentations Compose with boxes, keypoints, depth and regions targets."""
    ops: list = []
    if train:
        if cfg.hflip:
            ops.append(A.HorizontalFlip(p=cfg.hflip))
        if cfg.vflip:
            ops.append(A.VerticalFlip(p=cfg.vflip))
        if cfg.rotate90:
            ops.append(A.RandomRotate90(p=cfg.rotate90))
        if cfg.scale_limit:
            ops.append(A.Affine(scale=(1 - cfg.scale_limit, 1 + cfg.scale_limit), p=1.0,
                                interpolation=1, mask_interpolation=0, border_mode=0))
        if cfg.brightness_contrast:
            ops.append(A.RandomBrightnessContrast(p=cfg.brightness_contrast))
    if cfg.size is not None:
        ops.append(_Resize(height=cfg.size[1], width=cfg.size[0], interpolation=1, mask_interpolation=0))
    return A.Compose(
        ops,
        bbox_params=A.BboxParams(format="pascal_voc", label_fields=["box_index"], min_visibility=0.0,
                                 min_area=0.0, clip=True),
        keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
        additional_targets={"depth": "mask", "regions": "mask"},
        seed=0,
    )


def sample_seed(seed: int, epoch: int, index: int) -> int:
    """The per-sample augmentation seed, independent of worker count and load order."""
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0])


def apply(pipeline: A.Compose, seed: int, *, image: np.ndarray, depth: np.ndarray | None = None,
          regions: np.ndarray | None = None, masks: list[np.ndarray] | None = None,
          boxes: np.ndarray | None = None, keypoints: np.ndarray | None = None) -> dict:
    """Run ``pipeline`` reseeded with ``seed``. Inputs are not modified.

    ``boxes`` (N, 4) xyxy pixel edges; ``keypoints`` (N, K, 2) pixel (u, v). Boxes that the
    transform drops come back as rows of NaN so that rows stay aligned with masks and keypoints.
    ``masks`` may be bool: OpenCV's warps (scale, resize) take no bool arrays, so they travel as
    uint8 and come back bool.
    """
    pipeline.set_random_seed(seed)
    h, w = image.shape[:2]
    n = 0 if boxes is None else len(boxes)
    kp = np.zeros((0, 2)) if keypoints is None else np.asarray(keypoints, np.float64).reshape(-1, 2)
    data = {"image": image, "bboxes": np.zeros((0, 4)) if boxes is None else np.asarray(boxes, np.float64),
            "box_index": list(range(n)), "keypoints": kp,
            "depth": depth if depth is not None else np.zeros((h, w), np.uint16),
            "regions": regions if regions is not None else np.zeros((h, w), np.uint8)}
    bool_masks = [np.asarray(m).dtype == np.bool_ for m in masks] if masks is not None else []
    if masks is not None and len(masks):
        data["masks"] = [np.asarray(m).astype(np.uint8) if b else m for m, b in zip(masks, bool_masks)]
    out = pipeline(**data)
    result = {"image": out["image"]}
    if depth is not None:
        result["depth"] = out["depth"]
    if regions is not None:
        result["regions"] = out["regions"]
    if masks is not None:
        result["masks"] = [np.asarray(m).astype(bool) if b else m
                           for m, b in zip(out["masks"], bool_masks)] if len(masks) else []
    if boxes is not None:
        full = np.full((n, 4), np.nan)
        for row, idx in zip(np.asarray(out["bboxes"]).reshape(-1, 4), out["box_index"]):
            full[int(idx)] = row
        result["boxes"] = full
    if keypoints is not None:
        result["keypoints"] = np.asarray(out["keypoints"], np.float64)[:, :2].reshape(np.shape(keypoints))
    return result
