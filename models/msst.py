"""MS-ST (seed 001 §2.3): a Swin Transformer that segments one detected parcel's crop into background,
pickable and unpickable regions and regresses the parcel's occlusion degree, trained with frequency-
domain (FFT) and depth supervision.

- Encoder: torchvision's Swin Transformer (``features``: patch embedding and four stages of shifted-
  window attention, strides 4, 8, 16 and 32), always built with ``weights=None``. The paper profile is
  torchvision's ``swin_t`` itself; the smoke and quick profiles build ``SwinTransformer`` with a smaller
  ``embed_dim`` / ``depths`` / window for 64-96 px crops. The encoder keeps torchvision's attribute
  name (``features``), so ``--init-weights`` takes a local ``swin_t`` ImageNet state dict as it is.
  A LayerNorm on each stage output (as Swin's segmentation backbones add) feeds the decoders.
- Segmentation decoder: UPerNet (Xiao et al. 2018), the decoder Swin's own segmentation results use: a
  pyramid pooling module on the stride-32 map, an FPN over the four stages, the levels fused at
  stride 4, a 1x1 classifier to 3 classes, and bilinear upsampling to the crop.
- Occlusion head: a two-layer MLP on the stride-32 map's mean and the decoder's features averaged
  over the predicted sorting face and over the predicted parcel (with both areas): the occlusion
  degree (visible / complete sorting-face pixels, datasets/README.md), L1 loss on its raw output,
  clamped to [0, 1] at prediction.
- Auxiliary decoders (seed 001 Fig. 5, "multi-modal supervision branches to estimate the depth image
  and spectrum image"; training only): each a small FPN of its own over the encoder's stages, so its
  gradient shapes the shared encoder but not the segmentation decoder.
  - ``fft_aux``: estimates the centred log-magnitude spectrum of the grayscale crop,
    ``fftshift(log(1 + |fft2(gray)|))`` min-max normalised per crop to [0, 1] (:func:`fft_spectrum`;
    seed 001 Fig. 6, "FFT_Shift"). It is computed from the (augmented) input crop itself.
  - ``depth_aux``: estimates the crop's depth, min-max normalised per crop over its valid readings,
    with an L1 loss on those pixels (the depth map is a supervision signal only).
  ``fft_aux`` / ``depth_aux`` give seed 001 Table 4's four rows (baseline, +FFT, +Depth, +both).

Modality: trains from RGB-D (the depth is a target, never an input), predicts from RGB alone.

The crop (:mod:`parceldata.crops`, the one crop function of the crop models): a square window around
the parcel's box grown by ``margin``, resized to ``crop_size``; training jitters the box. The crop's
target is *this* parcel's pixels of the regions map: 1 on its visible sorting face, 2 on its other
visible pixels, 0 elsewhere -- other parcels in the window are background for this crop, so the net
learns to segment the parcel the box is centred on.

Back in the image (:func:`paste_regions`): each crop's class probabilities are warped back with the
inverse crop map (bilinear); a pixel takes a crop's foreground class (1 or 2) when it lies inside that
crop's window, the crop predicts foreground there, and its confidence, ``detection score x class
probability``, is higher than that of every crop pasted before. Background never overwrites, so a
later parcel's crop cannot erase an earlier parcel, and where two parcels' crops both claim a pixel
the more confident one wins.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from parceldata.models.registry import Profile, TrainConfig, register_model
from parceldata.models.tasks import Task
from torch import nn

from parceldata import crops, io, transforms
from parceldata.datasets import ParcelCropDataset
from parceldata.schema import CATEGORIES

# torchvision.models.swin_t's architecture (Liu et al. 2021, Swin-T).
SWIN_T = {"embed_dim": 96, "depths": (2, 2, 6, 2), "num_heads": (3, 6, 12, 24), "window_size": 7}
# The ImageNet statistics Swin's inputs are normalised with (torchvision's swin_t transforms).
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class MSSTConfig:
    crop_size: int = 224  # px, square (swin_t's input; seed 001 states no MS-ST input size)
    margin: float = 0.15  # the window: the box's longer side grown by this on each side
    jitter_shift: float = 0.1  # training box noise (crops.Jitter); 0 and 0 = off
    jitter_scale: float = 0.15
    embed_dim: int = 96
    depths: tuple[int, ...] = (2, 2, 6, 2)
    num_heads: tuple[int, ...] = (3, 6, 12, 24)
    window_size: int = 7
    drop_path: float = 0.2  # stochastic depth of the Swin blocks (swin_t: 0.2)
    decoder_channels: int = 512  # UPerNet channels (mmsegmentation's Swin-T UPerNet: 512)
    pool_scales: tuple[int, ...] = (1, 2, 3, 6)
    aux_channels: int = 64  # channels of each auxiliary FPN decoder
    fft_aux: bool = True
    depth_aux: bool = True
    fft_loss_weight: float = 1.0
    depth_loss_weight: float = 1.0
    occlusion_loss_weight: float = 1.0
    min_detection_score: float = 0.3  # predict: detections scoring lower are not cropped

    def __post_init__(self) -> None:
        if len(self.depths) != 4 or len(self.num_heads) != 4:
            raise ValueError("MSSTConfig: depths and num_heads need 4 entries (Swin's four stages)")
        if self.embed_dim % self.num_heads[0]:
            raise ValueError("MSSTConfig: embed_dim must divide by num_heads[0]")
        if self.crop_size < 32 or self.crop_size % 32:
            raise ValueError(f"MSSTConfig: crop_size must be a multiple of 32 (stride 32), got {self.crop_size}")

    @property
    def jitter(self) -> crops.Jitter | None:
        return crops.Jitter(self.jitter_shift, self.jitter_scale) if (self.jitter_shift or self.jitter_scale) \
            else None


# ------------------------------------------------------------------------ supervision targets -----

def grayscale(rgb: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB -> (B, 1, H, W) luma with ITU-R BT.601 weights (OpenCV's RGB2GRAY)."""
    w = rgb.new_tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    return (rgb[:, :3] * w).sum(1, keepdim=True)


def fft_spectrum(gray: torch.Tensor) -> torch.Tensor:
    """Seed 001 Fig. 6 ("FFT_Shift"): ``fftshift(log(1 + |fft2(gray)|))`` of (B, 1, H, W), min-max
    normalised per image to [0, 1] (a constant image: 1 at the centre (H // 2, W // 2), 0 elsewhere;
    an all-zero image: all 0)."""
    mag = torch.fft.fft2(gray.float(), dim=(-2, -1)).abs()
    s = torch.fft.fftshift(torch.log1p(mag), dim=(-2, -1))
    lo = s.amin((-2, -1), keepdim=True)
    hi = s.amax((-2, -1), keepdim=True)
    return (s - lo) / (hi - lo).clamp(min=1e-6)


def normalise_depth(depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A (H, W) depth crop in metres -> (min-max scaled to [0, 1] over its valid readings, valid mask)."""
    valid = np.isfinite(depth_m) & (depth_m > 0)
    out = np.zeros(depth_m.shape, np.float32)
    if valid.any():
        lo, hi = float(depth_m[valid].min()), float(depth_m[valid].max())
        out[valid] = (depth_m[valid] - lo) / max(hi - lo, 1e-6)
    return out, valid


# ----------------------------------------------------------------------------- building blocks -----

class ConvNormAct(nn.Sequential):
    def __init__(self, c1: int, c2: int, k: int = 1, norm: bool = True):
        super().__init__(nn.Conv2d(c1, c2, k, padding=k // 2, bias=not norm),
                         *([nn.BatchNorm2d(c2)] if norm else []), nn.ReLU(inplace=True))


def adaptive_avg_pool(x: torch.Tensor, s: int) -> torch.Tensor:
    """``F.adaptive_avg_pool2d(x, s)`` (cell i spans floor(i H / s) to ceil((i + 1) H / s)) written with
    slices of static sizes: the ONNX exporter cannot size the adaptive pool of Swin's permuted maps."""
    h, w = int(x.shape[2]), int(x.shape[3])
    rows = []
    for i in range(s):
        r0, r1 = (i * h) // s, -((-(i + 1) * h) // s)
        rows.append(torch.cat([x[:, :, r0:r1, (j * w) // s:-((-(j + 1) * w) // s)].mean((2, 3), keepdim=True)
                               for j in range(s)], 3))
    return torch.cat(rows, 2)


class PPM(nn.Module):
    """Pyramid pooling (PSPNet): average-pool to each scale, 1x1 conv, upsample, concatenate with the
    input. The pooled branches have no BatchNorm: at scale 1 a batch of one crop gives one value per
    channel, which BatchNorm cannot normalise in training."""

    def __init__(self, c_in: int, c: int, scales: tuple[int, ...]):
        super().__init__()
        self.scales = tuple(scales)
        self.branches = nn.ModuleList(ConvNormAct(c_in, c, 1, norm=False) for _ in self.scales)
        self.bottleneck = ConvNormAct(c_in + len(self.scales) * c, c, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[2:]
        outs = [x] + [F.interpolate(b(adaptive_avg_pool(x, s)), size=size, mode="bilinear", align_corners=False)
                      for s, b in zip(self.scales, self.branches)]
        return self.bottleneck(torch.cat(outs, 1))


class FPNDecoder(nn.Module):
    """UPerNet's decoder (with ``pool_scales``) or a plain FPN (without): lateral 1x1 convs, a top-down
    pathway, a 3x3 conv per level, all levels upsampled to stride 4, concatenated, fused and classified
    into ``num_out`` maps at stride 4."""

    def __init__(self, dims: list[int], c: int, num_out: int, pool_scales: tuple[int, ...] = ()):
        super().__init__()
        self.ppm = PPM(dims[-1], c, pool_scales) if pool_scales else ConvNormAct(dims[-1], c, 1)
        self.lateral = nn.ModuleList(ConvNormAct(d, c, 1) for d in dims[:-1])
        self.smooth = nn.ModuleList(ConvNormAct(c, c, 3) for _ in dims[:-1])
        self.fuse = ConvNormAct(len(dims) * c, c, 3)
        self.out = nn.Conv2d(c, num_out, 1)

    def forward(self, feats: list[torch.Tensor], *, with_features: bool = False
                ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        top = self.ppm(feats[-1])
        lat = [lateral(f) for lateral, f in zip(self.lateral, feats[:-1])] + [top]
        for i in range(len(lat) - 1, 0, -1):
            lat[i - 1] = lat[i - 1] + F.interpolate(lat[i], size=lat[i - 1].shape[2:], mode="bilinear",
                                                    align_corners=False)
        outs = [s(x) for s, x in zip(self.smooth, lat[:-1])] + [lat[-1]]
        size = outs[0].shape[2:]
        outs = [outs[0]] + [F.interpolate(x, size=size, mode="bilinear", align_corners=False) for x in outs[1:]]
        fused = self.fuse(torch.cat(outs, 1))
        return (self.out(fused), fused) if with_features else self.out(fused)


def _swin(cfg: MSSTConfig) -> nn.Module:
    from torchvision.models import swin_t
    from torchvision.models.swin_transformer import SwinTransformer

    arch = {"embed_dim": cfg.embed_dim, "depths": tuple(cfg.depths), "num_heads": tuple(cfg.num_heads),
            "window_size": cfg.window_size}
    if arch == SWIN_T and cfg.drop_path == 0.2:  # swin_t fixes stochastic depth at 0.2
        return swin_t(weights=None)
    return SwinTransformer(patch_size=[4, 4], embed_dim=cfg.embed_dim, depths=list(cfg.depths),
                           num_heads=list(cfg.num_heads), window_size=[cfg.window_size] * 2,
                           stochastic_depth_prob=cfg.drop_path)


class MSST(nn.Module):
    """Input: (B, 3, S, S) RGB crops in [0, 1] (a 4th, depth, channel is ignored). Training:
    ``model(crops, targets)`` -> dict of losses (``seg``, ``occlusion``, ``fft``, ``depth``); eval:
    ``model(crops)`` -> ``{"probs": (B, 3, S, S) class probabilities, "occlusion": (B,)}``."""

    STAGES = (1, 3, 5, 7)  # indices of the four stage outputs in torchvision's Swin ``features``

    def __init__(self, cfg: MSSTConfig):
        super().__init__()
        self.cfg = cfg
        self.features = _swin(cfg).features
        dims = [cfg.embed_dim * 2 ** i for i in range(4)]
        self.out_norms = nn.ModuleList(nn.LayerNorm(d) for d in dims)
        self.decode = FPNDecoder(dims, cfg.decoder_channels, 3, cfg.pool_scales)
        c_occ = dims[-1] + 2 * cfg.decoder_channels + 2
        self.occlusion_head = nn.Sequential(nn.Linear(c_occ, c_occ // 2), nn.GELU(), nn.Linear(c_occ // 2, 1))
        self.fft_head = FPNDecoder(dims, cfg.aux_channels, 1) if cfg.fft_aux else None
        self.depth_head = FPNDecoder(dims, cfg.aux_channels, 1) if cfg.depth_aux else None
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)

    def encode(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        """The four stage maps (B, C_i, S / 4 / 2^i, ...), NCHW."""
        x = (rgb - self.mean) / self.std
        feats = []
        for i, layer in enumerate(self.features):
            x = layer(x)  # NHWC inside torchvision's Swin
            if i in self.STAGES:
                feats.append(self.out_norms[len(feats)](x).permute(0, 3, 1, 2).contiguous())
        return feats

    def heads(self, rgb: torch.Tensor) -> dict[str, torch.Tensor]:
        size = rgb.shape[2:]
        feats = self.encode(rgb)
        up = lambda t: F.interpolate(t, size=size, mode="bilinear", align_corners=False)  # noqa: E731
        logits, fused = self.decode(feats, with_features=True)
        out = {"logits": up(logits)}
        # Occlusion head input: the stride-32 map's mean, and the decoder's stride-4 features averaged
        # over the predicted sorting face and over the predicted parcel (their probabilities, detached,
        # as weights), with the two areas as fractions of the crop.
        p = logits.detach().softmax(1)
        face, parcel = p[:, 1:2], p[:, 1:2] + p[:, 2:3]
        pool = lambda w: (fused * w).sum((2, 3)) / w.sum((2, 3)).clamp(min=1e-3)  # noqa: E731
        z = torch.cat([feats[-1].mean((2, 3)), pool(face), pool(parcel), face.mean((2, 3)), parcel.mean((2, 3))], 1)
        out["occlusion_raw"] = self.occlusion_head(z).squeeze(1)
        out["occlusion"] = out["occlusion_raw"].clamp(0.0, 1.0)
        if self.training:
            if self.fft_head is not None:
                out["fft"] = torch.sigmoid(up(self.fft_head(feats)))
            if self.depth_head is not None:
                out["depth"] = torch.sigmoid(up(self.depth_head(feats)))
        return out

    def forward(self, images: torch.Tensor | list[torch.Tensor], targets: dict[str, torch.Tensor] | None = None
                ) -> dict[str, torch.Tensor]:
        x = torch.stack(list(images)) if isinstance(images, (list, tuple)) else images
        rgb = x[:, :3]
        out = self.heads(rgb)
        if not self.training:
            return {"probs": out["logits"].softmax(1), "occlusion": out["occlusion"]}
        if targets is None:
            raise ValueError("MS-ST in training mode needs targets (regions, occlusion, ...)")
        cfg = self.cfg
        losses = {"seg": F.cross_entropy(out["logits"], targets["regions"])}
        # L1 on the unclamped output: the metric is the MAE, and its gradient never vanishes (an L1 on
        # a sigmoid output collapsed to 1.0, the median, where the sigmoid saturates).
        ov = targets["occlusion_valid"].float()
        err = (out["occlusion_raw"] - targets["occlusion"]).abs() * ov
        losses["occlusion"] = cfg.occlusion_loss_weight * err.sum() / ov.sum().clamp(min=1)
        if "fft" in out:
            losses["fft"] = cfg.fft_loss_weight * (out["fft"] - fft_spectrum(grayscale(rgb))).abs().mean()
        if "depth" in out:
            if "depth" not in targets:
                raise ValueError("MS-ST with depth_aux trains from RGB-D scenes (targets['depth'])")
            dv = targets["depth_valid"].float()
            derr = (out["depth"] - targets["depth"]).abs() * dv
            losses["depth"] = cfg.depth_loss_weight * derr.sum() / dv.sum().clamp(min=1)
        return losses

    def export_module(self) -> tuple[nn.Module, tuple[int, ...]]:
        return _Raw(self), (1, 3, self.cfg.crop_size, self.cfg.crop_size)


class _Raw(nn.Module):
    """ONNX: one crop (1, 3, S, S) -> (class probabilities (1, 3, S, S), occlusion degree (1,))."""

    def __init__(self, m: MSST):
        super().__init__()
        self.m = m

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.m.heads(x)
        return out["logits"].softmax(1), out["occlusion"]


# --------------------------------------------------------------------------------- the dataset -----

class RegionCropDataset(ParcelCropDataset):
    """One item per visible parcel (area > 0): its crop and its own regions target.

    Item: ``(rgb (3, S, S) float32 in [0, 1], target)`` with ``regions`` (S, S) int64 (1 on this
    parcel's visible sorting face, 2 on its other visible pixels, 0 elsewhere), ``occlusion`` () float32
    and ``occlusion_valid`` () bool (the label may be null), ``crop_matrix`` (2, 3) float64 (image pixel
    centres -> crop pixel centres), ``image_id`` and ``instance_id``; with ``modality`` ``rgbd`` also
    ``depth`` (1, S, S) float32, min-max normalised over the crop's valid readings, and ``depth_valid``.

    Training (``train=True``) jitters the box (``jitter``, drawn from (seed, epoch, item)) and applies
    ``augment`` (flips, brightness/contrast: :func:`parceldata.transforms.build_pipeline`) to the crop.
    """

    def __init__(self, root: str | Path, split: str | None = None, *, modality: str = "rgb", crop_size: int = 96,
                 margin: float = 0.15, jitter: crops.Jitter | None = None,
                 augment: transforms.AugmentConfig | None = None, train: bool = False, seed: int = 0) -> None:
        super().__init__(root, split, modality=modality, crop_size=crop_size, margin=margin,
                         jitter=jitter if train else None, seed=seed)
        self.train = train
        self.pipeline = None
        if augment is not None and train:
            with warnings.catch_warnings():  # an empty Compose warns that its box processor is idle
                warnings.simplefilter("ignore", UserWarning)
                pipeline = transforms.build_pipeline(augment, train=True)
            self.pipeline = pipeline if pipeline.transforms else None

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        c = self.crop(i)
        p, M, a, S = c.parcel, c.M, c.arrays, self.crop_size
        own = np.where(a.instances == p.instance_id, a.regions, 0).astype(np.uint8)
        rgb = crops.warp(a.rgb, M, S)
        region = crops.warp(own, M, S, nearest=True)
        depth = crops.warp(c.depth_m.astype(np.float32), M, S, nearest=True) if c.depth_m is not None else None
        if self.pipeline is not None:
            out = transforms.apply(self.pipeline, c.seed, image=rgb, depth=depth, regions=region)
            rgb, region, depth = out["image"], out["regions"], out.get("depth")
        target = {"regions": torch.as_tensor(np.ascontiguousarray(region), dtype=torch.int64),
                  "occlusion": torch.tensor(float(p.occlusion_degree or 0.0), dtype=torch.float32),
                  "occlusion_valid": torch.tensor(p.occlusion_degree is not None),
                  "crop_matrix": torch.as_tensor(M, dtype=torch.float64),
                  "image_id": torch.tensor(self.image_ids[c.scene.scene_id]),
                  "instance_id": torch.tensor(p.instance_id)}
        if depth is not None:
            d, valid = normalise_depth(np.ascontiguousarray(depth))
            target["depth"] = torch.from_numpy(d)[None]
            target["depth_valid"] = torch.from_numpy(valid)[None]
        return _to_tensor(rgb), target


def _to_tensor(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0


def collate(batch: list) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    images, targets = zip(*batch)
    return torch.stack(images), {k: torch.stack([t[k] for t in targets]) for k in targets[0]}


# -------------------------------------------------------------------- crops in, regions back out -----

@torch.no_grad()
def segment_crops(model: MSST, rgb: np.ndarray, bboxes: list, *, device: str | torch.device = "cpu",
                  batch_size: int = 16) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Run ``model`` on the crop of each COCO box (pixel edges) of one (H, W, 3) uint8 image.

    Returns (class probabilities (N, 3, S, S) float32, occlusion degrees (N,), crop matrices)."""
    cfg = model.cfg
    S = cfg.crop_size
    mats = [crops.crop_matrix(b, S, margin=cfg.margin) for b in bboxes]
    probs, occ = [], []
    for k in range(0, len(mats), max(1, batch_size)):
        x = torch.stack([_to_tensor(crops.warp(rgb, M, S)) for M in mats[k:k + batch_size]]).to(device)
        out = model(x)
        probs.append(out["probs"].float().cpu().numpy())
        occ.append(out["occlusion"].float().cpu().numpy())
    if not mats:
        return np.zeros((0, 3, S, S), np.float32), np.zeros(0, np.float32), []
    return np.concatenate(probs), np.concatenate(occ), mats


def paste_regions(probs: np.ndarray, mats: list[np.ndarray], scores: np.ndarray | list[float],
                  shape: tuple[int, int]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Crops' class probabilities (N, 3, S, S) back into one (H, W) uint8 0/1/2 regions map.

    Each crop's probabilities are warped back bilinearly (:func:`parceldata.crops.paste_back`). A pixel
    takes crop k's class c in {1, 2} where the crop covers it, c is its most probable class there, and
    ``scores[k] * p_c`` beats every earlier crop's claim; background never overwrites. Also returns
    each crop's own full-size 0/1/2 map.
    """
    h, w = shape
    regions = np.zeros((h, w), np.uint8)
    best = np.zeros((h, w), np.float32)
    own_maps = []
    for P, M, s in zip(probs, mats, scores):
        back = crops.paste_back(np.ascontiguousarray(P.transpose(1, 2, 0), dtype=np.float32), M, shape,
                                nearest=False).reshape(h, w, 3)
        inside = back.sum(-1) > 0.5  # bilinear blending with the zeros outside the window
        cls = back.argmax(-1).astype(np.uint8)
        fg = inside & (cls > 0)
        own = np.where(fg, cls, 0).astype(np.uint8)
        conf = back.max(-1) * float(s)
        win = fg & (conf > best)
        regions[win] = cls[win]
        best[win] = conf[win]
        own_maps.append(own)
    return regions, own_maps


def _centroid(own: np.ndarray) -> list[float] | None:
    """The centre (u, v) of a map's pickable pixels (seed 001 §2.3: the sorting position), or None."""
    rr, cc = np.nonzero(own == 1)
    return [round(float(cc.mean()), 3), round(float(rr.mean()), 3)] if len(rr) else None


def _gt_boxes(scene: Any) -> list[dict[str, Any]]:
    return [{"bbox": list(p.bbox), "category_id": CATEGORIES.index(p.category) + 1, "score": 1.0}
            for p in scene.parcels if p.area > 0]


def _image(model: MSST, rgb: np.ndarray, dets: list[dict[str, Any]], device: str | torch.device,
           batch_size: int) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    probs, occ, mats = segment_crops(model, rgb, [d["bbox"] for d in dets], device=device, batch_size=batch_size)
    regions, own = paste_regions(probs, mats, [float(d.get("score", 1.0)) for d in dets], rgb.shape[:2])
    return regions, own, occ


# ------------------------------------------------------------------------------------- the task -----

def _dataset(root: str | Path, split: str, *, model_config: MSSTConfig, modality: str, train: bool, seed: int,
             augment: Any) -> RegionCropDataset:
    # Depth is only a target: loaded when the depth decoder trains.
    mod = "rgbd" if (model_config.depth_aux and modality != "rgb") else "rgb"
    return RegionCropDataset(root, split, modality=mod, crop_size=model_config.crop_size, margin=model_config.margin,
                             jitter=model_config.jitter, augment=augment, train=train, seed=seed)


def _scene_outputs(model: MSST, data: io.Dataset, scene_ids: list[str], dets_of: Callable[[Any, int], list],
                   device: str, batch_size: int, progress: Callable = lambda it, total: it):
    image_ids = {sid: k + 1 for k, sid in enumerate(data.scene_ids)}
    was = model.training
    model.eval()
    try:
        for sid in progress(scene_ids, len(scene_ids)):
            scene = data.scene(sid)
            arr = data.arrays(scene, need=("rgb", "regions", "instances"))
            dets = dets_of(scene, image_ids[sid])
            regions, own, occ = _image(model, arr.rgb, dets, device, batch_size)
            yield scene, image_ids[sid], arr, dets, regions, own, occ
    finally:
        model.train(was)


def _val_outputs(model: MSST, ds: RegionCropDataset, device: str, batch_size: int
                 ) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
    """The val scenes cropped at their ground-truth boxes and pasted back: ``(pairs of (true, predicted)
    (H, W) regions maps, predicted occlusion degrees, true ones)`` for parcels with a true degree."""
    pairs, op, og = [], [], []
    for scene, _iid, arr, _dets, regions, _own, occ in _scene_outputs(model, ds.data, list(ds.ids),
                                                                      lambda s, i: _gt_boxes(s), device, batch_size):
        pairs.append((arr.regions, regions))
        visible = [p for p in scene.parcels if p.area > 0]
        for p, o in zip(visible, occ):
            if p.occlusion_degree is not None:
                op.append(float(o))
                og.append(float(p.occlusion_degree))
    return pairs, np.asarray(op, np.float64), np.asarray(og, np.float64)


def _predict(model: MSST, root: str | Path, split: str | None, *, modality: str = "rgb", device: str = "cpu",
             batch_size: int = 16, detections: list[dict] | None = None,
             progress: Callable = lambda it, total: it) -> tuple[list[dict], dict[int, np.ndarray]]:
    """Results (one per cropped box: ``image_id``, ``category_id``, ``score``, ``bbox``,
    ``occlusion_degree`` and, where its region has pickable pixels, their centre as
    ``sorting_position_px``) and the pasted regions map of every image of ``split``.

    ``detections`` (a detector's results) give the boxes, those scoring below
    ``min_detection_score`` left out; without them, the ground-truth boxes of the visible parcels
    (score 1). ``modality`` is ignored: MS-ST predicts from RGB."""
    data = io.Dataset(root)
    ids = data.split(split) if split else data.scene_ids
    by_image: dict[int, list[dict]] = {}
    if detections is not None:
        for d in detections:
            if float(d["score"]) >= model.cfg.min_detection_score:
                by_image.setdefault(int(d["image_id"]), []).append(d)

    def dets_of(scene: Any, image_id: int) -> list[dict]:
        return _gt_boxes(scene) if detections is None else by_image.get(image_id, [])

    results: list[dict] = []
    maps: dict[int, np.ndarray] = {}
    for _scene, image_id, _arr, dets, regions, own, occ in _scene_outputs(model, data, ids, dets_of, device,
                                                                           batch_size, progress):
        maps[image_id] = regions
        for d, o, m in zip(dets, occ, own):
            r = {"image_id": image_id, "category_id": int(d["category_id"]), "score": round(float(d["score"]), 6),
                 "bbox": [round(float(v), 3) for v in d["bbox"]],
                 "occlusion_degree": round(float(np.clip(o, 0.0, 1.0)), 6)}
            c = _centroid(m)
            if c is not None:
                r["sorting_position_px"] = c
            results.append(r)
    return results, maps


def _predict_image(model: MSST, rgb: np.ndarray, depth_m: np.ndarray | None, K: np.ndarray | None,
                   detections: list[dict]) -> dict[str, Any]:
    """One (H, W, 3) uint8 image: the pasted ``regions`` map and, per input detection, its own
    ``region`` (H, W) uint8 0/1/2 and ``occlusion_degree``."""
    device = next(model.parameters()).device
    was = model.training
    model.eval()
    try:
        regions, own, occ = _image(model, rgb, list(detections), device, 16)
    finally:
        model.train(was)
    return {"regions": regions,
            "per_detection": [{"region": m, "occlusion_degree": float(np.clip(o, 0.0, 1.0))} for m, o in zip(own, occ)]}


REGIONS_CROPS = Task("regions", "MIoU", _dataset, collate, _val_outputs, _predict, _predict_image,
                     needs_detections=True)


# ---------------------------------------------------------------------------------- registration -----

def _create_msst(cfg: MSSTConfig) -> MSST:
    return MSST(cfg)


_SMOKE = MSSTConfig(crop_size=64, embed_dim=16, depths=(1, 1, 1, 1), num_heads=(1, 1, 2, 2), window_size=4,
                    drop_path=0.0, decoder_channels=16, pool_scales=(1, 2), aux_channels=8)
# Quick (2-core CPU): 96 px crops (stage maps 24, 12, 6, 3), a quarter of Swin-T's width, 2 blocks per
# stage, 6 x 6 windows.
_QUICK = MSSTConfig(crop_size=96, embed_dim=24, depths=(2, 2, 2, 2), num_heads=(1, 2, 4, 8), window_size=6,
                    drop_path=0.1, decoder_channels=64, pool_scales=(1, 2, 3), aux_channels=24)
_QUICK_TRAIN = TrainConfig(epochs=10, batch_size=16, optimizer="adamw", lr=1e-3, weight_decay=0.01,
                           schedule="cosine", warmup_iters=50, brightness_contrast=0.3, metric="MIoU")
# Paper: torchvision's swin_t at its 224 px input with mmsegmentation's Swin UPerNet recipe (AdamW, lr
# 6e-5, weight decay 0.01, 1500 warm-up iterations, batch 16): seed 001 gives no MS-ST schedule (its
# Table 1 is OD-MF's).
_PAPER_TRAIN = TrainConfig(epochs=100, batch_size=16, optimizer="adamw", lr=6e-5, weight_decay=0.01,
                           schedule="cosine", warmup_iters=1500, brightness_contrast=0.5, metric="MIoU")


@register_model("msst", config=MSSTConfig, modality="rgbd", predict_modality="rgb", task=REGIONS_CROPS,
                description="MS-ST: Swin-T crop segmentation (pickable/unpickable) + occlusion head, FFT and depth "
                            "supervision (seed 001)",
                profiles={"smoke": Profile(_SMOKE, TrainConfig(epochs=2, batch_size=4, optimizer="adamw", lr=1e-3,
                                                               weight_decay=0.0, metric="MIoU")),
                          "quick": Profile(_QUICK, _QUICK_TRAIN),
                          "paper": Profile(MSSTConfig(), _PAPER_TRAIN)})
def msst(cfg: MSSTConfig) -> MSST:
    return _create_msst(cfg)
