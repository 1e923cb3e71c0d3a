"""Mask R-CNN with fused depth features (seed 002 §3.2), on torchvision's ``MaskRCNN``.

The RGB channels go through a ResNet (``layer1`` .. ``layer4``) and an FPN; the depth channel goes
through a shallow encoder-decoder with skip connections (U-Net style, strides 1..8 and back to 4).
Its stride-4 output is concatenated with the RGB ``layer1`` map and fused by a 1x1 convolution
before ``layer2``. The input is RGB-D: ``image_mean`` and ``image_std`` have 4 entries (ImageNet's
for RGB, and metres for depth), and the transform normalises all four channels.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from parceldata.models.registry import Profile, TrainConfig, register_model
from torch import nn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNN, MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.resnet import BasicBlock, Bottleneck, ResNet
from torchvision.ops import FeaturePyramidNetwork
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool


@dataclass(frozen=True)
class MaskRCNNConfig:
    num_classes: int = 4
    block: str = "bottleneck"  # bottleneck (ResNet-50) | basic (ResNet-18/34)
    layers: tuple[int, ...] = (3, 4, 6, 3)
    fpn_channels: int = 256
    depth_channels: int = 32  # width of the depth encoder's first level
    min_size: int = 800
    max_size: int = 1333
    anchor_sizes: tuple[int, ...] = (32, 64, 128, 256, 512)
    image_mean: tuple[float, ...] = (0.485, 0.456, 0.406, 1.0)
    image_std: tuple[float, ...] = (0.229, 0.224, 0.225, 0.5)
    representation_size: int = 1024
    score_threshold: float = 0.05
    max_detections: int = 100
    # torchvision's RoI sampling (its defaults; the quick profile samples fewer, see _QUICK)
    rpn_pre_nms_top_n_train: int = 2000
    rpn_post_nms_top_n_train: int = 2000
    box_batch_size_per_image: int = 512


def _cbr(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class DepthEncoderDecoder(nn.Module):
    """Depth (B, 1, H, W) -> (B, out, H/4, W/4): encoder to stride 8, decoder back with skips."""

    def __init__(self, c: int, out: int):
        super().__init__()
        self.e1, self.e2, self.e3, self.e4 = _cbr(1, c), _cbr(c, c, 2), _cbr(c, 2 * c, 2), _cbr(2 * c, 4 * c, 2)
        self.d3 = _cbr(4 * c + 2 * c, 2 * c)
        self.head = nn.Conv2d(2 * c, out, 1)

    def forward(self, d: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        x1 = self.e1(d)
        x2 = self.e2(x1)
        x3 = self.e3(x2)  # stride 4
        x4 = self.e4(x3)  # stride 8
        y = self.d3(torch.cat([F.interpolate(x4, size=x3.shape[2:], mode="nearest"), x3], 1))
        return F.interpolate(self.head(y), size=size, mode="bilinear", align_corners=False)


class RGBDBackbone(nn.Module):
    def __init__(self, cfg: MaskRCNNConfig):
        super().__init__()
        block = {"bottleneck": Bottleneck, "basic": BasicBlock}[cfg.block]
        r = ResNet(block, list(cfg.layers))
        self.stem = nn.Sequential(r.conv1, r.bn1, r.relu, r.maxpool)
        self.layer1, self.layer2, self.layer3, self.layer4 = r.layer1, r.layer2, r.layer3, r.layer4
        e = block.expansion
        c1 = 64 * e
        self.depth = DepthEncoderDecoder(cfg.depth_channels, c1)
        self.fuse = nn.Conv2d(2 * c1, c1, 1)
        self.fpn = FeaturePyramidNetwork([64 * e, 128 * e, 256 * e, 512 * e], cfg.fpn_channels,
                                         extra_blocks=LastLevelMaxPool())
        self.out_channels = cfg.fpn_channels

    def forward(self, x: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
        rgb, d = x[:, :3], x[:, 3:4]
        c1 = self.layer1(self.stem(rgb))
        c1 = self.fuse(torch.cat([c1, self.depth(d, c1.shape[2:])], 1))
        c2 = self.layer2(c1)
        c3 = self.layer3(c2)
        c4 = self.layer4(c3)
        return self.fpn(OrderedDict([("0", c1), ("1", c2), ("2", c3), ("3", c4)]))


class MaskRCNNRGBD(MaskRCNN):
    def __init__(self, cfg: MaskRCNNConfig):
        if len(cfg.image_mean) != 4 or len(cfg.image_std) != 4:
            raise ValueError("image_mean and image_std need 4 entries (R, G, B, depth)")
        anchors = AnchorGenerator(tuple((s,) for s in cfg.anchor_sizes), ((0.5, 1.0, 2.0),) * len(cfg.anchor_sizes))
        backbone = RGBDBackbone(cfg)
        box_head = TwoMLPHead(cfg.fpn_channels * 7 * 7, cfg.representation_size)
        super().__init__(backbone, num_classes=None, min_size=cfg.min_size,
                         max_size=cfg.max_size, image_mean=list(cfg.image_mean), image_std=list(cfg.image_std),
                         rpn_anchor_generator=anchors, box_score_thresh=cfg.score_threshold,
                         rpn_pre_nms_top_n_train=cfg.rpn_pre_nms_top_n_train,
                         rpn_post_nms_top_n_train=cfg.rpn_post_nms_top_n_train,
                         box_batch_size_per_image=cfg.box_batch_size_per_image,
                         box_detections_per_img=cfg.max_detections, box_head=box_head,
                         box_predictor=FastRCNNPredictor(cfg.representation_size, cfg.num_classes + 1),
                         mask_head=MaskRCNNHeads(cfg.fpn_channels, (cfg.fpn_channels,) * 4, 1),
                         mask_predictor=MaskRCNNPredictor(cfg.fpn_channels, cfg.fpn_channels, cfg.num_classes + 1))
        self.cfg = cfg
        self.modality = "rgbd"

    def export_module(self) -> tuple[nn.Module, tuple[int, ...]]:
        return _Features(self), (1, 4, self.cfg.min_size, self.cfg.min_size)


class _Features(nn.Module):
    """Normalised RGB-D image -> the FPN maps (the dense part; RPN and RoI heads stay in torch)."""

    def __init__(self, m: MaskRCNNRGBD):
        super().__init__()
        self.m = m
        self.register_buffer("mean", torch.tensor(m.cfg.image_mean).view(1, 4, 1, 1))
        self.register_buffer("std", torch.tensor(m.cfg.image_std).view(1, 4, 1, 1))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(self.m.backbone((x - self.mean) / self.std).values())


_SMOKE = MaskRCNNConfig(block="basic", layers=(1, 1, 1, 1), fpn_channels=32, depth_channels=8, min_size=96,
                        max_size=128, anchor_sizes=(8, 16, 32, 64, 128), representation_size=128)
# Quick: ResNet-18 layout, FPN 64, the generated images at their own size (256x192), and fewer RoIs
# sampled in training than torchvision's defaults (the tiny preset has ~4 parcels a scene). Measured on one
# thread: 0.72 img/s at 240 px with torchvision's sampling (roi_align's backward 19 % of a step), 1.0 at
# 192 px, 1.46 with this sampling too.
_QUICK = MaskRCNNConfig(block="basic", layers=(2, 2, 2, 2), fpn_channels=64, depth_channels=16, min_size=192,
                        max_size=256, anchor_sizes=(16, 32, 64, 128, 256), representation_size=256,
                        rpn_pre_nms_top_n_train=600, rpn_post_nms_top_n_train=300, box_batch_size_per_image=128)


@register_model("maskrcnn_rgbd", config=MaskRCNNConfig, modality="rgbd",
                description="Mask R-CNN (ResNet-FPN) + depth encoder-decoder fused by 1x1 conv (seed 002 §3.2)",
                profiles={"smoke": Profile(_SMOKE, TrainConfig(epochs=2, batch_size=2, optimizer="adamw", lr=1e-3,
                                                               weight_decay=0.0)),
                          # 4 epochs, cosine: test AP50 0.426 (masks 0.397) in 70 min on one core; 8 epochs
                          # gave 0.618 (0.568) in 116 min (docs/models.md).
                          "quick": Profile(_QUICK, TrainConfig(epochs=4, batch_size=4, optimizer="adamw", lr=5e-4,
                                                               weight_decay=1e-4, schedule="cosine",
                                                               warmup_iters=100, brightness_contrast=0.3,
                                                               patience=4)),
                          "paper": Profile(MaskRCNNConfig(), TrainConfig(epochs=26, batch_size=4, optimizer="sgd",
                                                                         lr=0.02, momentum=0.9, weight_decay=1e-4,
                                                                         milestones=(16 / 26, 22 / 26),
                                                                         warmup_iters=1000))})
def maskrcnn_rgbd(cfg: MaskRCNNConfig) -> MaskRCNNRGBD:
    return MaskRCNNRGBD(cfg)
