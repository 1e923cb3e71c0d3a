"""PyTorch datasets over a ParcelData folder, and seeded data loaders.

Three views of the same data, one per family of reference models:
- :class:`DetectionDataset`: whole images with boxes, labels and instance masks, torchvision
  detection style (YOLOv3/v5, SSD, Mask R-CNN; seeds 000-003).
- :class:`RegionsDataset`: the regions map (0 background, 1 pickable, 2 unpickable) and the
  occlusion-degree targets, from RGB, depth or RGB-D (MS-ST of seed 001, ParcelNet of seed 004).
- :class:`KeypointPoseDataset`: one sample per parcel crop with its 4 keypoints, grasp normal and
  Euler angles (the multi-task keypoint/pose network of seed 000).

Depth channels are metres (float32, 0 = no reading); RGB is float32 in [0, 1]; tensors are (C, H, W).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from parceldata import camera, crops, io, labels, masks, transforms
from parceldata.errors import ParcelDataError
from parceldata.schema import CATEGORIES, Scene

MODALITIES = ("rgb", "d", "rgbd")


def _check_modality(modality: str) -> str:
    if modality not in MODALITIES:
        raise ParcelDataError(f"modality {modality!r} is not one of {MODALITIES}", field="modality")
    return modality


def stack_channels(rgb: np.ndarray, depth_m: np.ndarray | None, modality: str) -> torch.Tensor:
    """A model's input tensor (C, H, W) float32 from (H, W, 3) uint8 RGB and (H, W) depth in metres
    (0 = no reading): RGB scaled to [0, 1] first, then depth, as ``modality`` (rgb | d | rgbd) asks.
    Every dataset here and the perception pipeline (``parceldata.eval.pipeline``) build inputs with it."""
    chans = []
    if modality in ("rgb", "rgbd"):
        chans.append(torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0)
    if modality in ("d", "rgbd"):
        if depth_m is None:
            raise ParcelDataError(f"modality {modality!r} needs depth, and there is none", field="depth")
        chans.append(torch.from_numpy(np.ascontiguousarray(depth_m, dtype=np.float32))[None])
    if not chans:
        raise ParcelDataError(f"modality {modality!r} is not one of {MODALITIES}", field="modality")
    return torch.cat(chans, 0)


class _SceneDataset(Dataset):
    """Common scene loading: record + arrays, with the modality's depth."""

    def __init__(self, root: str | Path, split: str | None, modality: str) -> None:
        self.data = io.Dataset(root)
        self.ids = self.data.split(split) if split else self.data.scene_ids
        self.split_name = split
        self.modality = _check_modality(modality)
        self.epoch = 0
        # The COCO export's image ids: 1-based positions in the whole dataset's scene order.
        self.image_ids = {sid: k + 1 for k, sid in enumerate(self.data.scene_ids)}
        # Parsed scene records (frozen dataclasses, a few kB each), kept after the first read: parsing
        # scene.json is ~13 ms a scene, a tenth of a detector's training step per image on the CPU
        # and more for the crop datasets, which read each scene once per parcel.
        self._records: dict[str, Scene] = {}

    def set_epoch(self, epoch: int) -> None:
        """Change the augmentation stream (call once per epoch)."""
        self.epoch = epoch

    def scene(self, i: int) -> Scene:
        """The record of scene ``i`` of this split (parsed once)."""
        sid = self.ids[i]
        rec = self._records.get(sid)
        if rec is None:
            rec = self._records[sid] = self.data.scene(sid)
        return rec

    def _load(self, i: int) -> tuple[Scene, io.SceneArrays, np.ndarray | None]:
        scene = self.scene(i)
        need = ("rgb", "instances", "regions") + (("depth",) if self.modality != "rgb" else ())
        arrays = self.data.arrays(scene, need=need)
        depth_m = None
        if self.modality != "rgb":
            if arrays.depth is None:
                raise ParcelDataError("the model needs depth but this scene has none", file=str(
                    io.scene_dir(self.data.root, scene.scene_id)), field="files.depth",
                    hint="use --modality rgb, or import the captures with their depth")
            depth_m = camera.depth_png_to_metres(arrays.depth, scene.camera.depth_scale)
        return scene, arrays, depth_m

    def _stack(self, rgb: np.ndarray, depth_m: np.ndarray | None) -> torch.Tensor:
        return stack_channels(rgb, depth_m, self.modality)

    def __len__(self) -> int:
        return len(self.ids)


class _AugmentedSceneDataset(_SceneDataset):
    """Whole-scene samples with an optional augmentation pipeline reseeded per sample."""

    def __init__(self, root: str | Path, split: str | None = None, *, modality: str = "rgb",
                 augment: transforms.AugmentConfig | None = None, train: bool = False, seed: int = 0) -> None:
        super().__init__(root, split, modality)
        self.pipeline = transforms.build_pipeline(augment, train=train) if augment else None
        self.seed = seed


class DetectionDataset(_AugmentedSceneDataset):
    """Item: ``(image (C, H, W) float32, target)`` with target keys ``boxes`` (N, 4) xyxy pixel edges,
    ``labels`` (N,) int64 category ids 1..4, ``masks`` (N, H, W) uint8 visible masks, ``keypoints``
    (N, 4, 3) (u, v, visibility), ``instance_ids`` (N,), ``image_id`` (1-based, as in the COCO export).

    Parcels with no visible pixel are left out (and those a crop or flip pushes out of the image).
    """

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        scene, a, depth_m = self._load(i)
        parcels = [p for p in scene.parcels if p.area > 0]
        vis = [masks.decode(p.visible_mask) for p in parcels]
        boxes = np.array([[p.bbox[0], p.bbox[1], p.bbox[0] + p.bbox[2], p.bbox[1] + p.bbox[3]] for p in parcels],
                         np.float64).reshape(-1, 4)
        kps = np.array([[(k.u, k.v, k.visibility) for k in p.keypoints] if p.keypoints else [(0, 0, 0)] * 4
                        for p in parcels], np.float64).reshape(-1, 4, 3)
        rgb = a.rgb
        if self.pipeline is not None:
            out = transforms.apply(self.pipeline, transforms.sample_seed(self.seed, self.epoch, i), image=rgb,
                                   depth=depth_m, masks=vis, boxes=boxes, keypoints=kps[:, :, :2])
            rgb, depth_m, vis = out["image"], out.get("depth"), out["masks"]
            kps = np.concatenate([out["keypoints"], kps[:, :, 2:]], axis=2)
            # A flip mirrors P1..P4; restore the canonical order (datasets/README.md, "Keypoints").
            for j in range(len(kps)):
                if np.ptp(kps[j, :, 0]) + np.ptp(kps[j, :, 1]) > 1e-6:
                    kps[j] = kps[j][labels.corner_order(kps[j, :, :2])]
            # A box kept by albumentations but whose mask vanished is dropped; boxes follow the masks.
            boxes = np.array([_mask_box(m) for m in vis], np.float64).reshape(-1, 4)
            h, w = rgb.shape[:2]
            out_of_image = (kps[:, :, 0] < -0.5) | (kps[:, :, 0] > w - 0.5) | (kps[:, :, 1] < -0.5) | \
                (kps[:, :, 1] > h - 0.5)
            kps[:, :, 2] = np.where(out_of_image & (kps[:, :, 2] > 0), 0, kps[:, :, 2])
        keep = np.array([m.any() for m in vis], bool) if len(vis) else np.zeros(0, bool)
        h, w = rgb.shape[:2]
        target = {
            "boxes": torch.as_tensor(boxes[keep], dtype=torch.float32).reshape(-1, 4),
            "labels": torch.as_tensor([CATEGORIES.index(p.category) + 1 for p, k in zip(parcels, keep) if k],
                                      dtype=torch.int64),
            "masks": torch.as_tensor(np.stack([m for m, k in zip(vis, keep) if k]) if keep.any()
                                     else np.zeros((0, h, w)), dtype=torch.uint8),
            "keypoints": torch.as_tensor(kps[keep], dtype=torch.float32).reshape(-1, 4, 3),
            "instance_ids": torch.as_tensor([p.instance_id for p, k in zip(parcels, keep) if k], dtype=torch.int64),
            "image_id": torch.tensor(self.image_ids[scene.scene_id]),
        }
        return self._stack(rgb, depth_m), target


def _mask_box(m: np.ndarray) -> tuple[float, float, float, float]:
    x, y, w, h = masks.bbox_of_mask(m.astype(bool))
    return (x, y, x + w, y + h)


class RegionsDataset(_AugmentedSceneDataset):
    """Item: ``(image (C, H, W), target)`` with ``regions`` (H, W) int64 in {0, 1, 2}, ``occlusion``
    (H, W) float32 holding each parcel's occlusion degree on its visible pixels (0 on background and
    where it is absent), and ``occlusion_valid`` (H, W) bool marking where it is defined."""

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        scene, a, depth_m = self._load(i)
        occ = np.zeros(a.instances.shape, np.float32)
        valid = np.zeros(a.instances.shape, np.uint8)
        for p in scene.parcels:
            if p.occlusion_degree is not None:
                sel = a.instances == p.instance_id
                occ[sel] = p.occlusion_degree
                valid[sel] = 1
        rgb, regions = a.rgb, a.regions
        if self.pipeline is not None:
            out = transforms.apply(self.pipeline, transforms.sample_seed(self.seed, self.epoch, i), image=rgb,
                                   depth=depth_m, regions=regions, masks=[occ, valid])
            rgb, depth_m, regions, (occ, valid) = out["image"], out.get("depth"), out["regions"], out["masks"]
        target = {"regions": torch.as_tensor(regions, dtype=torch.int64),
                  "occlusion": torch.as_tensor(occ, dtype=torch.float32),
                  "occlusion_valid": torch.as_tensor(valid, dtype=torch.bool)}
        return self._stack(rgb, depth_m), target


@dataclass(frozen=True)
class _CropRef:
    scene_index: int
    instance_id: int


@dataclass
class ParcelCrop:
    """One item of a :class:`ParcelCropDataset` before its subclass builds the target."""

    scene: Any  # the scene record (parceldata.records.Scene)
    arrays: Any  # its arrays (rgb, instances, regions, ...)
    depth_m: np.ndarray | None  # (H, W) metres, for the rgbd modality
    parcel: Any  # the parcel record
    M: np.ndarray  # (2, 3) image pixel centres -> crop pixel centres (parceldata.crops)
    seed: int  # the item's sample seed (seed, epoch, index): for its augmentation


class ParcelCropDataset(_SceneDataset):
    """One item per parcel that :meth:`keep` accepts: a square crop around its box (``parceldata.crops``),
    ``crop_size`` pixels, with ``margin`` context; ``jitter`` (training) moves and scales the box, drawn
    from (seed, epoch, item). Subclasses build the crop's target in ``__getitem__`` from :meth:`crop`;
    the crop models of seed 000 (keypoints) and seed 001 (regions) share this."""

    def __init__(self, root: str | Path, split: str | None = None, *, modality: str = "rgb", crop_size: int = 64,
                 margin: float = 0.15, jitter: crops.Jitter | None = None, seed: int = 0) -> None:
        super().__init__(root, split, modality)
        self.crop_size, self.margin, self.jitter, self.seed = crop_size, margin, jitter, seed
        self.items: list[_CropRef] = [_CropRef(si, p.instance_id) for si in range(len(self.ids))
                                      for p in self.scene(si).parcels if self.keep(p)]

    def keep(self, p: Any) -> bool:
        """Whether parcel ``p`` is an item (default: every visible parcel)."""
        return p.area > 0

    def __len__(self) -> int:
        return len(self.items)

    def crop(self, i: int) -> ParcelCrop:
        ref = self.items[i]
        scene, a, depth_m = self._load(ref.scene_index)
        p = next(q for q in scene.parcels if q.instance_id == ref.instance_id)
        seed = transforms.sample_seed(self.seed, self.epoch, i)
        rng = np.random.default_rng(seed) if self.jitter is not None else None
        M = crops.crop_matrix(p.bbox, self.crop_size, margin=self.margin, jitter=self.jitter, rng=rng)
        return ParcelCrop(scene, a, depth_m, p, M, seed)


class KeypointPoseDataset(ParcelCropDataset):
    """One item per parcel with keypoints: a square crop around its box, resized to ``crop_size``.

    Target: ``keypoints`` (4, 2) float32 in crop pixels, ``visibility`` (4,), ``normal_cam`` (3,),
    ``euler_deg`` (3,), ``grasp_px`` (2,) and ``sorting_px`` (2,, the sorting position) in crop pixels,
    and ``crop_box`` (4,) xyxy in the image.
    Parcels without keypoints, or without a grasp normal, are skipped.
    """

    def keep(self, p: Any) -> bool:
        return p.keypoints is not None and p.area > 0 and p.grasp is not None and bool(p.grasp.normal_cam)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        c = self.crop(i)
        p, M, scene = c.parcel, c.M, c.scene
        rgb = crops.warp(c.arrays.rgb, M, self.crop_size)
        depth_m = crops.warp(c.depth_m, M, self.crop_size, nearest=True) if c.depth_m is not None else None
        kp = np.array([(k.u, k.v) for k in p.keypoints], np.float64)
        sp = p.sorting_position_px if p.sorting_position_px is not None else labels.diagonal_intersection(kp)
        target = {
            "keypoints": torch.as_tensor(crops.to_crop(kp, M), dtype=torch.float32),
            "visibility": torch.as_tensor([k.visibility for k in p.keypoints], dtype=torch.int64),
            "normal_cam": torch.as_tensor(p.grasp.normal_cam, dtype=torch.float32),
            "euler_deg": torch.as_tensor(p.grasp.euler_deg or (0.0, 0.0, 0.0), dtype=torch.float32),
            "grasp_px": torch.as_tensor(crops.to_crop(p.grasp.point_px, M)[0], dtype=torch.float32),
            "sorting_px": torch.as_tensor(crops.to_crop(sp, M)[0], dtype=torch.float32),
            "crop_box": torch.as_tensor(crops.window_xyxy(M, self.crop_size), dtype=torch.float32),
            "crop_matrix": torch.as_tensor(M, dtype=torch.float64),
            "image_id": torch.tensor(self.image_ids[scene.scene_id]),
            "instance_id": torch.tensor(p.instance_id),
        }
        return self._stack(rgb, depth_m), target


def detection_collate(batch: list) -> tuple[list[torch.Tensor], list[dict]]:
    """Keep variable-size targets as lists (torchvision detection convention)."""
    images, targets = zip(*batch)
    return list(images), list(targets)


def seed_worker(worker_id: int) -> None:
    """Seed numpy and Python's random in a loader worker from torch's per-worker seed (timm's _worker_init)."""
    import random

    s = torch.initial_seed() % 2**32
    np.random.seed(s)  # noqa: NPY002 - third-party code in workers may still read the legacy global state
    random.seed(s)


def make_loader(dataset: Dataset, *, batch_size: int, seed: int, shuffle: bool = True, workers: int = 0,
                collate_fn=None, sampler=None) -> DataLoader:
    """A DataLoader whose shuffling and worker seeds derive from ``seed``.

    ``sampler`` (e.g. a ``DistributedSampler``) replaces the loader's own shuffling.
    """
    g = torch.Generator()
    g.manual_seed(seed)
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle if sampler is None else False,
                      sampler=sampler, num_workers=workers, worker_init_fn=seed_worker, generator=g,
                      collate_fn=collate_fn, persistent_workers=False)
