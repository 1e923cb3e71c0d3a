"""The multi-task sorting-position and pose network of seed 000 §2.3 (Fig. 7, eqs. 5-10, Table 5).

The net looks at one detected parcel at a time: the square crop of ``parceldata.crops.crop_matrix``
around its box (training jitters the box with ``crops.Jitter`` so that the net tolerates a detector's
boxes; prediction uses the same crop without jitter). It predicts

- the 4 keypoints P1..P4 of the picking rectangle (datasets/README.md, "Keypoint order"), as crop
  coordinates normalised to [0, 1]: ``q = (u + 0.5) / S`` for a crop pixel centre ``u`` of an S x S
  crop (0 and 1 are the crop's outer pixel edges);
- and, in the multi-task structures, the pose (alpha, beta, theta): the extrinsic x-y-z Euler angles of
  the grasp frame ``R_cam_grasp`` (the labels' ``grasp.euler_deg``: x along P1->P2 on the face plane,
  z = -normal), in radians.

The sorting position is the crossing of the predicted diagonals (``parceldata.labels.diagonal_intersection``).
The 3-D normal of eq. 11 comes from the keypoints lifted with depth (:func:`keypoint_normal_cam`).
The loss is eqs. 5-10 (:func:`kpnet_loss`) on the normalised coordinates and the angles in radians.

Structures (Table 5), the config field ``structure``:

- ``e2e_multi`` (the paper's): one stage; a shared trunk, a pose branch and a keypoint branch that
  also reads the pose branch's features ("pose information is exploited to constrain the positions of
  the key points"). Loss = eq. 5, E_pose + E_position.
- ``e2e_single``: the same without the pose branch (the paper's baseline "removes the pose estimation
  branch and keeps only the key point position bias"). Loss = E_position.
- ``cascaded_multi`` / ``cascaded_single``: a second stage in the manner of RSDNN (seed 000 ref. [20]):
  the stage-1 crop is re-cropped (``grid_sample``) around the stage-1 keypoints (their square box grown
  by ``refine_margin`` on each side) and a second trunk predicts the keypoints again in that window
  (and a correction of the pose). The window and the stage-1 estimate are detached, so stage 2 learns
  to refine a given estimate, as a separately trained cascade would; both stages are trained with the
  same loss, summed.

Keypoint head (``head``): the paper does not describe its layers (Fig. 7 is a block diagram).
``softargmax`` (default) predicts one heatmap per keypoint and takes its soft-argmax (integral
regression): on 1-2k generated crops it learned the keypoints faster than ``fc``, a direct regression
of the 8 coordinates from pooled features (val NME 0.075 against 0.088 after 8 epochs; the constant
mean rectangle scores 0.120; docs/models.md). Both feed eqs. 5-10 with coordinates.

Backbones: ``convnet`` (a small VGG-style net with a width multiplier, for the smoke and quick profiles;
written here because torchvision has no width-multiplied ResNet/VGG), ``resnet18`` (torchvision, width
fixed) and ``mobilenet_v3_small`` (torchvision, ``width_mult``). All are built with ``weights=None``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from parceldata.models.registry import Profile, TrainConfig, register_model
from parceldata.models.tasks import Detections, Task
from torch import nn

from parceldata.errors import ConfigError

STRUCTURES = ("e2e_multi", "e2e_single", "cascaded_multi", "cascaded_single")
BACKBONES = ("convnet", "resnet18", "mobilenet_v3_small")
HEADS = ("softargmax", "fc")


@dataclass(frozen=True)
class KpNetConfig:
    structure: str = "e2e_multi"  # e2e_multi | e2e_single | cascaded_multi | cascaded_single (Table 5)
    backbone: str = "convnet"  # convnet | resnet18 | mobilenet_v3_small
    head: str = "softargmax"  # softargmax (heatmaps, integral regression) | fc (direct regression)
    width: float = 1.0  # channel multiplier (convnet, mobilenet_v3_small; resnet18 takes 1.0 only)
    input_size: int = 64  # the square crop's side in pixels
    hidden: int = 256  # the shared fully connected layer
    pool: int = 4  # the trunk's map is average-pooled to pool x pool before the FC layers
    margin: float = 0.15  # crop window = the box's longer side grown by this on each side (crops.crop_matrix)
    jitter_shift: float = 0.1  # training box noise (crops.Jitter): centre shift, share of the window side
    jitter_scale: float = 0.15  # and side scale in [1 - s, 1 + s]
    lambda_l: float = 0.1  # lambda_L of eq. 7 (the paper gives no value)
    slope_max: float = 4.0  # |slope| bound of eqs. 9-10 (labels stay <= ~2.1; see bounded_slope)
    slope_eps: float = 1e-3  # the smallest du (normalised units) a slope divides by
    # cascaded: the stage-2 window is the stage-1 keypoints' square box grown by this on each side (0.75: about
    # the whole face; 0.35 cut its edges off and scored worse, docs/models.md)
    refine_margin: float = 0.75


# ------------------------------------------------------------------------- losses (eqs. 5-10) -----

def bounded_slope(p_from: torch.Tensor, p_to: torch.Tensor, *, eps: float = 1e-3, s_max: float = 4.0
                  ) -> torch.Tensor:
    """The image slope dv/du of ``p_from -> p_to`` (..., 2), made finite: ``clamp(dv / max(du, eps), ±s_max)``.

    In the labels (v2) du >= |dv| > 0 for P1->P2 and P4->P3, so the slope is the plain dv/du, at most
    ~2.1 in magnitude, and this function returns it unchanged. Only a prediction can have a vertical
    (du = 0) or a flipped (du < 0: P2 left of P1) edge. There du is floored at ``eps`` and the slope is
    clamped to ``±s_max``: the value is continuous everywhere (a vertical or flipped edge reads as the
    steepest slope, with the sign of dv; dv = 0 reads as 0) and its gradient is 0 in the clamped zone,
    so the slope terms stop pulling there and the point terms L_i of eq. 8 bring the corners back.
    """
    d = p_to - p_from
    return torch.clamp(d[..., 1] / torch.clamp(d[..., 0], min=eps), -s_max, s_max)


def slope_loss(pred: torch.Tensor, gt: torch.Tensor, *, eps: float = 1e-3, s_max: float = 4.0) -> torch.Tensor:
    """Eq. 9, L_Slope = |slope(P1->P2 true) - slope(P1->P2 predicted)| per sample: (B, 4, 2) -> (B,).

    Slopes are :func:`bounded_slope`'s, so the loss is finite (at most 2 s_max) at vertical and flipped
    predicted edges."""
    s_t = bounded_slope(gt[:, 0], gt[:, 1], eps=eps, s_max=s_max)
    s_p = bounded_slope(pred[:, 0], pred[:, 1], eps=eps, s_max=s_max)
    return (s_t - s_p).abs()


def parallel_loss(pred: torch.Tensor, *, eps: float = 1e-3, s_max: float = 4.0) -> torch.Tensor:
    """Eq. 10, L_Parallel = |slope(P1->P2) - slope(P4->P3)| of the predicted keypoints: (B, 4, 2) -> (B,).

    Bounded slopes (:func:`bounded_slope`): finite at vertical and flipped edges."""
    s12 = bounded_slope(pred[:, 0], pred[:, 1], eps=eps, s_max=s_max)
    s43 = bounded_slope(pred[:, 3], pred[:, 2], eps=eps, s_max=s_max)
    return (s12 - s43).abs()


def position_loss(pred: torch.Tensor, gt: torch.Tensor, *, lambda_l: float, eps: float = 1e-3,
                  s_max: float = 4.0) -> torch.Tensor:
    """Eqs. 7-8, E_position = sqrt(mean_i L_i + lambda_L (L_Slope² + L_Parallel²)), averaged over the batch.

    ``pred``, ``gt`` (B, 4, 2) keypoints (normalised crop units here). L_i = ||p_i^T - p_i^P|| (eq. 8)
    over all 4 corners: a corner hidden or outside the image is still a defined point of the picking
    rectangle. A 1e-12 under each square root keeps the gradient finite at a perfect prediction.
    """
    li = torch.sqrt(((gt - pred) ** 2).sum(-1) + 1e-12)  # (B, 4)
    ls = slope_loss(pred, gt, eps=eps, s_max=s_max)
    lp = parallel_loss(pred, eps=eps, s_max=s_max)
    return torch.sqrt(li.mean(-1) + lambda_l * (ls ** 2 + lp ** 2) + 1e-12).mean()


def pose_loss(pred_rad: torch.Tensor, gt_rad: torch.Tensor) -> torch.Tensor:
    """Eq. 6, E_pose = sqrt(((alpha^T - alpha^P)² + (beta^T - beta^P)² + (theta^T - theta^P)²) / 3), averaged
    over the batch. (B, 3) radians; each difference is wrapped to (-pi, pi] first."""
    d = pred_rad - gt_rad
    d = torch.atan2(torch.sin(d), torch.cos(d))
    return torch.sqrt((d ** 2).mean(-1) + 1e-12).mean()


def kpnet_loss(pred_kp: torch.Tensor, gt_kp: torch.Tensor, pred_pose: torch.Tensor | None,
               gt_pose: torch.Tensor | None, *, lambda_l: float, eps: float = 1e-3, s_max: float = 4.0
               ) -> dict[str, torch.Tensor]:
    """Eq. 5, LOSS = E_pose + E_position, as a dict {"position": ..., "pose": ...} (no pose without a
    pose branch: the single-task structures)."""
    out = {"position": position_loss(pred_kp, gt_kp, lambda_l=lambda_l, eps=eps, s_max=s_max)}
    if pred_pose is not None and gt_pose is not None:
        out["pose"] = pose_loss(pred_pose, gt_pose)
    return out


# ---------------------------------------------------------------------------- building blocks -----

def _c(x: float, w: float) -> int:
    return max(8, int(math.ceil(x * w / 8) * 8))


class ConvBNReLU(nn.Sequential):
    def __init__(self, c1: int, c2: int, stride: int = 1):
        super().__init__(nn.Conv2d(c1, c2, 3, stride, 1, bias=False), nn.BatchNorm2d(c2), nn.ReLU(inplace=True))


class SmallConvNet(nn.Module):
    """Four stages of two 3x3 Conv-BN-ReLU each, widths (32, 64, 128, 256) x ``width``; the first three
    halve the resolution, the last by ``last_stride`` (2: output stride 16; 1: output stride 8)."""

    def __init__(self, in_channels: int, width: float, last_stride: int = 2):
        super().__init__()
        chans = [_c(c, width) for c in (32, 64, 128, 256)]
        layers, c0 = [], in_channels
        for k, c in enumerate(chans):
            layers += [ConvBNReLU(c0, c, last_stride if k == 3 else 2), ConvBNReLU(c, c)]
            c0 = c
        self.body = nn.Sequential(*layers)
        self.out_channels = c0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


def make_trunk(cfg: KpNetConfig) -> tuple[nn.Module, int]:
    """(feature extractor, its output channels) for ``cfg.backbone`` on RGB (torchvision ones with weights=None).

    The heatmap head (``head = "softargmax"``) takes a finer map: output stride 8 for ``convnet``, 16
    for the torchvision nets (their last stride-32 stage is left out); the ``fc`` head the full nets."""
    fine = cfg.head == "softargmax"
    if cfg.backbone == "convnet":
        net = SmallConvNet(3, cfg.width, last_stride=1 if fine else 2)
        return net, net.out_channels
    import torchvision

    if cfg.backbone == "resnet18":
        r = torchvision.models.resnet18(weights=None)
        layers = [r.conv1, r.bn1, r.relu, r.maxpool, r.layer1, r.layer2, r.layer3] + ([] if fine else [r.layer4])
        return nn.Sequential(*layers), 256 if fine else 512
    m = torchvision.models.mobilenet_v3_small(weights=None, width_mult=cfg.width)
    feats = m.features[:9] if fine else m.features  # features[9] is the first stride-32 block
    last = feats[-1]
    return feats, (last.out_channels if hasattr(last, "out_channels") else last[0].out_channels)


def canonical_rectangle(half: float) -> torch.Tensor:
    """(4, 2) P1..P4 of an axis-aligned square of half-side ``half`` centred in the unit crop."""
    return torch.tensor([[0.5 - half, 0.5 - half], [0.5 + half, 0.5 - half], [0.5 + half, 0.5 + half],
                         [0.5 - half, 0.5 + half]])


# The mean picking rectangle in a crop: the face fills the box, the window is its longer side + 2 x 15 %,
# and the rectangle spans the central half of the face, so its corners sit ~0.15-0.19 from the centre.
_CANONICAL = canonical_rectangle(0.15)


def soft_argmax(logits: torch.Tensor) -> torch.Tensor:
    """(B, K, h, w) logits -> (B, K, 2) expected (x, y) of their spatial softmax, in normalised units
    (cell j's centre at (j + 0.5) / w), as in integral regression (Sun et al., ECCV 2018)."""
    b, k, h, w = logits.shape
    p = torch.softmax(logits.flatten(2), dim=-1).view(b, k, h, w)
    xs = (torch.arange(w, dtype=logits.dtype, device=logits.device) + 0.5) / w
    ys = (torch.arange(h, dtype=logits.dtype, device=logits.device) + 0.5) / h
    return torch.stack([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], dim=-1)


class Stage(nn.Module):
    """One stage: trunk -> keypoints P1..P4 (B, 4, 2) in its input's normalised coordinates [+ pose (B, 3)].

    Heads (``cfg.head``):
    - ``softargmax``: a 3x3 conv block on the trunk's map and one heatmap per keypoint; the keypoint is
      the heatmap's soft-argmax. A fixed Gaussian prior (sigma 0.15) at ``prior``'s corners is added to
      the logits, so a fresh stage predicts about the mean rectangle.
    - ``fc``: the map average-pooled to ``pool`` x ``pool``, a shared fully connected layer and a linear
      regression of the 8 coordinates, whose bias starts at ``prior``.

    Multi-task: a pose branch (pooled map -> FC -> FC -> 3) whose hidden features also enter the
    keypoint branch (added per channel to the heatmap block; concatenated before the ``fc`` regression).
    Its output layer starts at zero.
    """

    def __init__(self, cfg: KpNetConfig, multi_task: bool, prior: torch.Tensor):
        super().__init__()
        self.trunk, c = make_trunk(cfg)
        self.head = cfg.head
        self.multi_task = multi_task
        self.register_buffer("prior", prior.clone().float(), persistent=False)
        self.pool = nn.AdaptiveAvgPool2d(cfg.pool)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(c * cfg.pool * cfg.pool, cfg.hidden), nn.ReLU(inplace=True))
        hp = max(16, cfg.hidden // 2)
        if multi_task:
            self.pose_fc = nn.Sequential(nn.Linear(cfg.hidden, hp), nn.ReLU(inplace=True))
            self.pose_head = nn.Linear(hp, 3)
            nn.init.normal_(self.pose_head.weight, std=1e-3)
            nn.init.zeros_(self.pose_head.bias)
        if cfg.head == "softargmax":
            hc = max(16, c // 2)
            self.kp_conv = nn.Sequential(nn.Conv2d(c, hc, 3, 1, 1, bias=False), nn.BatchNorm2d(hc))
            self.pose_to_kp = nn.Linear(hp, hc) if multi_task else None
            self.kp_out = nn.Conv2d(hc, 4, 1)
            nn.init.normal_(self.kp_out.weight, std=1e-3)
            nn.init.zeros_(self.kp_out.bias)
        else:
            self.kp_head = nn.Linear(cfg.hidden + (hp if multi_task else 0), 8)
            nn.init.normal_(self.kp_head.weight, std=1e-3)
            with torch.no_grad():
                self.kp_head.bias.copy_(self.prior.reshape(8))

    def _prior_logits(self, h: int, w: int, like: torch.Tensor) -> torch.Tensor:
        xs = (torch.arange(w, dtype=like.dtype, device=like.device) + 0.5) / w
        ys = (torch.arange(h, dtype=like.dtype, device=like.device) + 0.5) / h
        pr = self.prior.to(like.dtype)
        d2 = (xs[None, None, :] - pr[:, 0, None, None]) ** 2 + (ys[None, :, None] - pr[:, 1, None, None]) ** 2
        return -d2 / (2 * 0.15 ** 2)  # (4, h, w)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        f = self.trunk(x)
        g = self.fc(self.pool(f))
        hp = self.pose_fc(g) if self.multi_task else None
        pose = self.pose_head(hp) if hp is not None else None
        if self.head == "softargmax":
            z = self.kp_conv(f)
            if hp is not None:
                z = z + self.pose_to_kp(hp)[:, :, None, None]
            logits = self.kp_out(F.relu(z)) + self._prior_logits(f.shape[2], f.shape[3], f)[None]
            return soft_argmax(logits), pose
        kp_in = g if hp is None else torch.cat([g, hp], 1)
        return self.kp_head(kp_in).view(-1, 4, 2), pose


def refine_window(kp: torch.Tensor, margin: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The stage-2 window around (B, 4, 2) normalised keypoints: (centre (B, 2), side (B,)), the
    keypoints' square box grown by ``margin`` of its side on each side, side clamped to [0.15, 1.5]."""
    lo, hi = kp.min(1).values, kp.max(1).values
    side = ((hi - lo).max(1).values * (1.0 + 2.0 * margin)).clamp(0.15, 1.5)
    return (lo + hi) / 2.0, side


def recrop(x: torch.Tensor, centre: torch.Tensor, side: torch.Tensor) -> torch.Tensor:
    """The window (centre (B, 2), side (B,), normalised crop units) of ``x`` (B, C, S, S), resampled to
    S x S (bilinear, zeros outside).

    Output pixel centre j sits at q = centre - side / 2 + side (j + 0.5) / S of the input, i.e. at
    ``grid_sample``'s 2q - 1 (align_corners=False). The grid is built here rather than by
    ``affine_grid``, which ONNX has only from opset 20."""
    b, _, h, w = x.shape

    def axis(n: int, c: torch.Tensor) -> torch.Tensor:
        t = (torch.arange(n, dtype=x.dtype, device=x.device) + 0.5) / n - 0.5  # (n,) in (-1/2, 1/2)
        return 2.0 * (c[:, None] + side[:, None] * t[None]) - 1.0  # (B, n)

    gx, gy = axis(w, centre[:, 0]), axis(h, centre[:, 1])
    grid = torch.stack([gx[:, None, :].expand(b, h, w), gy[:, :, None].expand(b, h, w)], dim=-1)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class KpNet(nn.Module):
    """Keypoints P1..P4 (and pose) of one parcel crop; the four structures of seed 000 Table 5.

    ``model(images, targets)`` in training mode: a dict of scalar losses (eq. 5 per stage).
    ``model(images)`` in eval mode: ``{"keypoints": (B, 4, 2) crop pixel centres, "euler_deg": (B, 3)
    or None}`` for ``images`` (B, C, S, S) float in [0, 1], S = ``cfg.input_size``.
    ``targets``: ``keypoints`` (B, 4, 2) crop pixels and ``euler_deg`` (B, 3) (KeypointPoseDataset).
    """

    def __init__(self, cfg: KpNetConfig, stage1: Stage, stage2: Stage | None):
        super().__init__()
        self.cfg = cfg
        self.stage1 = stage1
        self.stage2 = stage2
        self.multi_task = stage1.multi_task

    def _norm(self, x: torch.Tensor) -> torch.Tensor:
        return (x - 0.45) / 0.25

    def raw(self, x: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
        """Per stage: (keypoints (B, 4, 2) normalised to the input crop, pose (B, 3) radians or None)."""
        xn = self._norm(x)
        kp1, pose1 = self.stage1(xn)
        outs = [(kp1, pose1)]
        if self.stage2 is not None:
            centre, side = refine_window(kp1.detach(), self.cfg.refine_margin)
            kw, dpose = self.stage2(recrop(xn, centre, side))  # keypoints in the window's coordinates
            kp2 = (centre - side[:, None] / 2.0)[:, None, :] + side[:, None, None] * kw
            pose2 = pose1.detach() + dpose if pose1 is not None and dpose is not None else None
            outs.append((kp2, pose2))
        return outs

    def forward(self, images: torch.Tensor | list[torch.Tensor], targets: dict[str, torch.Tensor] | None = None
                ) -> dict[str, Any]:
        x = torch.stack(list(images)) if isinstance(images, (list, tuple)) else images
        outs = self.raw(x)
        s = float(self.cfg.input_size)
        if self.training and targets is not None:
            gt_kp = (targets["keypoints"].to(x.dtype) + 0.5) / s
            gt_pose = torch.deg2rad(targets["euler_deg"].to(x.dtype)) if self.multi_task else None
            losses: dict[str, torch.Tensor] = {}
            for k, (kp, pose) in enumerate(outs):
                suffix = "" if k == len(outs) - 1 else f"_s{k + 1}"
                for name, v in kpnet_loss(kp, gt_kp, pose, gt_pose, lambda_l=self.cfg.lambda_l,
                                          eps=self.cfg.slope_eps, s_max=self.cfg.slope_max).items():
                    losses[name + suffix] = v
            return losses
        kp, pose = outs[-1]
        return {"keypoints": kp * s - 0.5, "euler_deg": torch.rad2deg(pose) if pose is not None else None}

    def export_module(self) -> tuple[nn.Module, tuple[int, ...]]:
        return _Dense(self), (1, 3, self.cfg.input_size, self.cfg.input_size)


class _Dense(nn.Module):
    """The exported network: crop (1, C, S, S) -> keypoints (1, 8) normalised [, pose (1, 3) radians]."""

    def __init__(self, net: KpNet):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        kp, pose = self.net.raw(x)[-1]
        return kp.flatten(1) if pose is None else (kp.flatten(1), pose)


def _create_kpnet(cfg: KpNetConfig) -> KpNet:
    if cfg.structure not in STRUCTURES:
        raise ConfigError(f"unknown structure {cfg.structure!r}; one of {', '.join(STRUCTURES)}",
                          field="model.config.structure", hint="seed 000 Table 5: e2e_multi is the paper's net")
    if cfg.backbone not in BACKBONES:
        raise ConfigError(f"unknown backbone {cfg.backbone!r}; one of {', '.join(BACKBONES)}",
                          field="model.config.backbone")
    if cfg.backbone == "resnet18" and cfg.width != 1.0:
        raise ConfigError("torchvision's resnet18 has no width multiplier: set width 1.0",
                          field="model.config.width", hint="or use backbone convnet / mobilenet_v3_small")
    if cfg.input_size < 16:
        raise ConfigError(f"input_size must be >= 16, got {cfg.input_size}", field="model.config.input_size")
    if cfg.head not in HEADS:
        raise ConfigError(f"unknown head {cfg.head!r}; one of {', '.join(HEADS)}", field="model.config.head")
    multi = cfg.structure.endswith("_multi")
    stage1 = Stage(cfg, multi, _CANONICAL)
    stage2 = None
    if cfg.structure.startswith("cascaded"):  # the window holds the stage-1 rectangle at 1 / (1 + 2 m) of its side
        stage2 = Stage(cfg, multi, canonical_rectangle(0.5 / (1.0 + 2.0 * cfg.refine_margin)))
    return KpNet(cfg, stage1, stage2)


# ------------------------------------------------------------------------------ the task -----

def _jitter(cfg: KpNetConfig):
    from parceldata import crops

    return crops.Jitter(cfg.jitter_shift, cfg.jitter_scale) if cfg.jitter_shift or cfg.jitter_scale else None


CACHE_SCENES = 1024  # decoded scenes kept in memory by the training dataset (~0.3 MB each at 256x192)


def _kp_dataset(root: str | Path, split: str, *, model_config: KpNetConfig, modality: str, train: bool, seed: int,
                augment: Any) -> Any:
    """KeypointPoseDataset crops at the model's input size; training jitters the boxes. The whole-image
    augmentations of ``augment`` (flips) do not apply: a mirror would change the Euler angles.

    Every crop of a scene reads the same scene, and parsing scene.json and decoding its PNGs costs
    ~15-25 ms against ~2 ms for the crop, so the decoded scenes of the first ``CACHE_SCENES`` scene
    indices are kept (the values are those a re-read gives, so results do not change)."""
    from parceldata.datasets import KeypointPoseDataset

    class _Cached(KeypointPoseDataset):
        def _load(self, i: int) -> Any:
            cache = self.__dict__.setdefault("_scene_cache", {})
            if i in cache:
                return cache[i]
            out = super()._load(i)
            if len(cache) < CACHE_SCENES:
                cache[i] = out
            return out

    return _Cached(root, split, modality=modality, crop_size=model_config.input_size, margin=model_config.margin,
                   jitter=_jitter(model_config) if train else None, seed=seed)


def _kp_collate(batch: list) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    images, targets = zip(*batch)
    return torch.stack(images), {k: torch.stack([t[k] for t in targets]) for k in targets[0]}


def _run_crops(model: KpNet, crops_x: torch.Tensor, device: str | torch.device, batch_size: int
               ) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, C, S, S) crops -> (keypoints (N, 4, 2) crop pixels, euler (N, 3) degrees or None)."""
    kps, eul = [], []
    with torch.no_grad():
        for i in range(0, len(crops_x), max(1, batch_size)):
            o = model(crops_x[i:i + batch_size].to(device))
            kps.append(o["keypoints"].double().cpu().numpy())
            if o["euler_deg"] is not None:
                eul.append(o["euler_deg"].double().cpu().numpy())
    kp = np.concatenate(kps) if kps else np.zeros((0, 4, 2))
    return kp, (np.concatenate(eul) if eul else None)


def _kp_val_outputs(model: KpNet, ds: Any, device: str, batch_size: int) -> tuple[dict[str, Any]]:
    """The payload of ``parceldata.eval.task_metrics`` "keypoints": predictions and truth in image pixels.

    Keys: ``keypoints`` / ``gt_keypoints`` (N, 4, 2) image pixels, ``visibility`` (N, 4),
    ``gt_sorting_px`` (N, 2), ``euler_deg`` (N, 3) or None (single-task), ``gt_euler_deg`` (N, 3),
    ``gt_normal_cam`` (N, 3), ``face_complete`` / ``face_visible``: per item the sorting face's RLE
    (``parceldata.schema.Rle``; complete may be None).
    """
    from parceldata import crops
    from parceldata.datasets import make_loader

    was = model.training
    model.eval()
    loader = make_loader(ds, batch_size=batch_size, seed=0, shuffle=False, collate_fn=_kp_collate)
    kp_img, gt_img, vis, sp, eul, gt_eul, gt_n, mats = [], [], [], [], [], [], [], []
    with torch.no_grad():
        for images, t in loader:
            o = model(images.to(device))
            kp = o["keypoints"].double().cpu().numpy()
            for j in range(len(kp)):
                M = t["crop_matrix"][j].numpy()
                mats.append(M)
                kp_img.append(crops.from_crop(kp[j], M))
                gt_img.append(crops.from_crop(t["keypoints"][j].double().numpy(), M))
                sp.append(crops.from_crop(t["sorting_px"][j].double().numpy(), M)[0])
            vis.append(t["visibility"].numpy())
            gt_eul.append(t["euler_deg"].double().numpy())
            gt_n.append(t["normal_cam"].double().numpy())
            if o["euler_deg"] is not None:
                eul.append(o["euler_deg"].double().cpu().numpy())
    model.train(was)
    faces_c, faces_v, cache = [], [], {}
    for ref in ds.items:
        if ref.scene_index not in cache:
            cache[ref.scene_index] = {p.instance_id: p for p in ds.scene(ref.scene_index).parcels}
        face = cache[ref.scene_index][ref.instance_id].sorting_face
        faces_c.append(face.complete if face is not None else None)
        faces_v.append(face.visible if face is not None else None)
    n = len(kp_img)
    payload = {
        "keypoints": np.array(kp_img).reshape(n, 4, 2), "gt_keypoints": np.array(gt_img).reshape(n, 4, 2),
        "visibility": np.concatenate(vis) if vis else np.zeros((0, 4), int),
        "gt_sorting_px": np.array(sp).reshape(n, 2),
        "euler_deg": np.concatenate(eul) if eul else None,
        "gt_euler_deg": np.concatenate(gt_eul) if gt_eul else np.zeros((0, 3)),
        "gt_normal_cam": np.concatenate(gt_n) if gt_n else np.zeros((0, 3)),
        "face_complete": faces_c, "face_visible": faces_v,
    }
    return (payload,)


def keypoint_normal_cam(keypoints_uv: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """Seed 000 eq. 11: n = P1P2 x P1P3 of P1, P2, P3 lifted with depth (camera frame), oriented outward
    (towards the camera), from the core's ``parceldata.geometry.keypoint_normal``; None when a point
    has no depth or the three are collinear. ``keypoints_uv`` (4, 2) image pixels, ``depth_m`` (H, W)
    metres (0 = no reading). ``parceldata.eval.grasp.grasp_pose_from_keypoints`` is the same rule."""
    from parceldata import geometry, labels
    from parceldata.camera import lift_pixel

    kp = np.asarray(keypoints_uv, np.float64).reshape(4, 2)
    pts = [lift_pixel(kp[i], depth_m, K) for i in range(3)]
    if any(p is None for p in pts):
        return None
    try:
        n = geometry.keypoint_normal(*pts)
    except ValueError:
        return None
    centre = lift_pixel(labels.diagonal_intersection(kp), depth_m, K)
    return geometry.orient_towards(n, -(centre if centre is not None else np.mean(pts, axis=0)))


def _crop_batch(model: KpNet, rgb: np.ndarray, boxes: list[Any]) -> tuple[torch.Tensor, list[np.ndarray]]:
    from parceldata import crops

    s = model.cfg.input_size
    mats = [crops.crop_matrix(b, s, margin=model.cfg.margin) for b in boxes]
    if rgb.dtype != np.uint8:
        rgb = np.clip(np.asarray(rgb, np.float32) * 255.0, 0, 255).astype(np.uint8)
    xs = [torch.from_numpy(np.ascontiguousarray(crops.warp(rgb, M, s))).permute(2, 0, 1).float() / 255.0
          for M in mats]
    return (torch.stack(xs) if xs else torch.zeros(0, 3, s, s)), mats


def _image_keypoints(model: KpNet, rgb: np.ndarray, boxes: list[Any], device: Any, batch_size: int
                     ) -> tuple[list[np.ndarray], np.ndarray | None]:
    from parceldata import crops

    x, mats = _crop_batch(model, rgb, boxes)
    if not mats:
        return [], None
    kp, eul = _run_crops(model, x, device, batch_size)
    return [crops.from_crop(kp[j], M) for j, M in enumerate(mats)], eul


def _kp_predict(model: KpNet, root: str | Path, split: str | None, *, modality: str = "rgb", device: str = "cpu",
                batch_size: int = 4, detections: Detections | None = None,
                progress: Callable = lambda it, total: it) -> tuple[list[dict], None]:
    """Results entries (datasets/README.md, "Predictions format") for every detection, or, with no
    ``detections``, every ground-truth box (parcels with visible pixels, score 1): ``keypoints``
    [u, v, s] x 4 in image pixels (s = 2 inside the image, 0 outside), ``sorting_position_px`` (the
    predicted diagonals' crossing) and ``grasp`` with ``point_px`` = the sorting position and, where
    the scene has (sensor) depth, ``normal_cam`` from eq. 11 (:func:`keypoint_normal_cam`)."""
    from parceldata import camera, io, labels
    from parceldata.schema import CATEGORIES

    data = io.Dataset(root)
    ids = data.split(split) if split else data.scene_ids
    image_ids = {sid: k + 1 for k, sid in enumerate(data.scene_ids)}
    by_image: dict[int, list[dict]] = {}
    for d in detections or []:
        by_image.setdefault(int(d["image_id"]), []).append(d)
    was = model.training
    model.eval()
    results: list[dict] = []
    for sid in progress(ids, len(ids)):
        scene = data.scene(sid)
        iid = image_ids[sid]
        if detections is None:
            dets = [{"bbox": list(p.bbox), "category_id": CATEGORIES.index(p.category) + 1, "score": 1.0}
                    for p in scene.parcels if p.area > 0]
        else:
            dets = by_image.get(iid, [])
        if not dets:
            continue
        a = data.arrays(scene, need=("rgb", "depth"))
        depth_m = camera.depth_png_to_metres(a.depth, scene.camera.depth_scale) if a.depth is not None else None
        K = np.asarray(scene.camera.K, np.float64)
        h, w = a.rgb.shape[:2]
        kps, _ = _image_keypoints(model, a.rgb, [d["bbox"] for d in dets], device, batch_size)
        for d, kp in zip(dets, kps):
            if not np.isfinite(kp).all():
                continue
            sp = labels.diagonal_intersection(kp)
            inside = (kp[:, 0] >= -0.5) & (kp[:, 0] <= w - 0.5) & (kp[:, 1] >= -0.5) & (kp[:, 1] <= h - 0.5)
            r: dict[str, Any] = {
                "image_id": iid, "category_id": int(d["category_id"]), "score": float(d["score"]),
                "bbox": [round(float(v), 3) for v in d["bbox"]],
                "keypoints": [x for (u, v), s in zip(kp, inside) for x in (round(float(u), 3), round(float(v), 3),
                                                                          2 if s else 0)],
                "sorting_position_px": [round(float(sp[0]), 3), round(float(sp[1]), 3)],
                "grasp": {"point_px": [round(float(sp[0]), 3), round(float(sp[1]), 3)]},
            }
            if depth_m is not None:
                n = keypoint_normal_cam(kp, depth_m, K)
                if n is not None:
                    r["grasp"]["normal_cam"] = [round(float(v), 6) for v in n]
            results.append(r)
    model.train(was)
    return results, None


def _kp_predict_image(model: KpNet, rgb: np.ndarray, depth_m: np.ndarray | None, K: np.ndarray,
                      detections: Detections) -> dict[str, Any]:
    """One image: ``per_detection`` with ``keypoints`` (4, 2) image pixels and, multi-task, ``euler_deg``
    (3,) degrees. ``rgb`` (H, W, 3) uint8 (or float in [0, 1]); depth and K are not used here (the
    pipeline lifts the keypoints with ``parceldata.eval.grasp.grasp_pose_from_keypoints``)."""
    was = model.training
    model.eval()
    device = next(model.parameters()).device
    kps, eul = _image_keypoints(model, rgb, [d["bbox"] for d in detections], device, 32)
    model.train(was)
    per = []
    for j, kp in enumerate(kps):
        e: dict[str, Any] = {"keypoints": kp}
        if eul is not None:
            e["euler_deg"] = eul[j]
        per.append(e)
    return {"per_detection": per}


KEYPOINTS_TASK = Task("keypoints", "accuracy", _kp_dataset, _kp_collate, _kp_val_outputs, _kp_predict,
                      _kp_predict_image, needs_detections=True)


# ----------------------------------------------------------------------------- registration -----

def _train(**kw: Any) -> TrainConfig:
    # No flips: a mirror changes the pose (Euler angles); the crops jitter instead (KpNetConfig).
    return TrainConfig(hflip=0.0, metric="accuracy", **kw)


_SMOKE = KpNetConfig(width=0.25, input_size=32, hidden=32, pool=2)
_QUICK = KpNetConfig(width=0.5, input_size=64, hidden=256)
# Seed 000 gives no input size or backbone for this net; a ResNet-18 at 224 px is our reading of a
# "paper" setting. The schedule is the shape of Table 2 (the paper's only one): SGD 0.01, momentum 0.9,
# weight decay 0.0005, batch 8, /10 at 1/4 and 1/2 of the run.
_PAPER = KpNetConfig(backbone="resnet18", input_size=224, hidden=512)


@register_model("vsmt_kpnet", config=KpNetConfig, modality="rgb", task=KEYPOINTS_TASK,
                description="keypoint + pose net on parcel crops, E2E/cascaded x multi/single-task (seed 000 §2.3)",
                profiles={"smoke": Profile(_SMOKE, _train(epochs=2, batch_size=8, optimizer="adamw", lr=2e-3,
                                                          weight_decay=0.0)),
                          "quick": Profile(_QUICK, _train(epochs=10, batch_size=32, optimizer="adamw", lr=2e-3,
                                                          weight_decay=1e-4, schedule="cosine", warmup_iters=50)),
                          "paper": Profile(_PAPER, _train(epochs=30, batch_size=8, optimizer="sgd", lr=0.01,
                                                          momentum=0.9, weight_decay=5e-4, milestones=(0.25, 0.5),
                                                          warmup_iters=100))})
def vsmt_kpnet(cfg: KpNetConfig) -> KpNet:
    return _create_kpnet(cfg)
