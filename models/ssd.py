"""SSD with a ResNet-50 backbone (seed 003 §3.4), on torchvision's ``SSD``.

Features: ResNet-50 up to ``layer3`` with its first block's stride set to 1 (stride 8, 1024 channels;
the SSD-ResNet50 layout of NVIDIA's reference implementation), then extra layers (1x1 reduce, 3x3
stride-2) giving 6 maps. Default boxes: aspect ratios 1, 2 and 0.5 (plus the extra scale of ratio 1)
on every map, from torchvision's ``DefaultBoxGenerator``. Losses: sigmoid focal classification
(``torchvision.ops.sigmoid_focal_loss``) over all default boxes, smooth-L1 localisation on the matched
ones, both normalised by the number of matches; scores are sigmoid at inference.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from parceldata.models.registry import Profile, TrainConfig, register_model
from torch import nn
from torchvision.models.detection import _utils as det_utils
from torchvision.models.detection.anchor_utils import DefaultBoxGenerator
from torchvision.models.detection.ssd import SSD
from torchvision.models.resnet import Bottleneck, ResNet
from torchvision.ops import boxes as box_ops
from torchvision.ops import sigmoid_focal_loss

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class SSDConfig:
    num_classes: int = 4
    input_size: int = 300  # 300, 400 or 500 (seed 003 Table 4.2)
    layers: tuple[int, ...] = (3, 4, 6)  # ResNet-50 blocks of layer1..layer3
    width_per_group: int = 64
    extras: tuple[int, ...] = (512, 512, 256, 256, 256)
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    score_threshold: float = 0.01
    nms_iou: float = 0.45
    max_detections: int = 100


class ResNetSSDFeatures(nn.Module):
    def __init__(self, cfg: SSDConfig):
        super().__init__()
        r = ResNet(Bottleneck, [*cfg.layers, 1], width_per_group=cfg.width_per_group)
        blk = r.layer3[0]
        blk.conv2.stride = (1, 1)
        blk.downsample[0].stride = (1, 1)
        self.body = nn.Sequential(r.conv1, r.bn1, r.relu, r.maxpool, r.layer1, r.layer2, r.layer3)
        c = 1024
        self.extras = nn.ModuleList()
        for out in cfg.extras:
            mid = max(out // 2, 16)
            self.extras.append(nn.Sequential(nn.Conv2d(c, mid, 1, bias=False), nn.BatchNorm2d(mid), nn.ReLU(True),
                                             nn.Conv2d(mid, out, 3, 2, 1, bias=False), nn.BatchNorm2d(out),
                                             nn.ReLU(True)))
            c = out
        self.out_channels = [1024, *cfg.extras]

    def forward(self, x: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
        feats = OrderedDict()
        x = self.body(x)
        feats["0"] = x
        for i, e in enumerate(self.extras):
            x = e(x)
            feats[str(i + 1)] = x
        return feats


class FocalSSD(SSD):
    """torchvision SSD with focal classification (sigmoid over the 4 parcel classes)."""

    def __init__(self, cfg: SSDConfig):
        n_maps = 1 + len(cfg.extras)
        anchors = DefaultBoxGenerator([[2]] * n_maps, min_ratio=0.1, max_ratio=0.9)
        super().__init__(ResNetSSDFeatures(cfg), anchors, (cfg.input_size, cfg.input_size), cfg.num_classes + 1,
                         image_mean=list(IMAGENET_MEAN), image_std=list(IMAGENET_STD),
                         score_thresh=cfg.score_threshold, nms_thresh=cfg.nms_iou,
                         detections_per_img=cfg.max_detections, topk_candidates=200)
        self.cfg = cfg
        self.modality = "rgb"
        prior = -math.log((1 - 0.01) / 0.01)
        for conv in self.head.classification_head.module_list:
            b = conv.bias.detach().view(-1, cfg.num_classes + 1)
            b[:, 1:] = prior
            conv.bias.data = b.reshape(-1)

    def compute_loss(self, targets, head_outputs, anchors, matched_idxs):
        reg, logits = head_outputs["bbox_regression"], head_outputs["cls_logits"]
        n_fg, box_loss, cls_loss = 0, reg.new_zeros(()), reg.new_zeros(())
        for t, r, lg, a, m in zip(targets, reg, logits, anchors, matched_idxs):
            fg = torch.where(m >= 0)[0]
            n_fg += fg.numel()
            if fg.numel():
                enc = self.box_coder.encode_single(t["boxes"][m[fg]], a[fg])
                box_loss = box_loss + F.smooth_l1_loss(r[fg], enc, reduction="sum")
            target = torch.zeros_like(lg[:, 1:])
            if fg.numel():
                target[fg, t["labels"][m[fg]] - 1] = 1.0
            cls_loss = cls_loss + sigmoid_focal_loss(lg[:, 1:], target, alpha=self.cfg.focal_alpha,
                                                     gamma=self.cfg.focal_gamma, reduction="sum")
        n = max(1, n_fg)
        return {"bbox_regression": box_loss / n, "classification": cls_loss / n}

    def postprocess_detections(self, head_outputs, image_anchors, image_shapes):
        out = []
        scores_all = torch.sigmoid(head_outputs["cls_logits"][..., 1:])
        for reg, scores, anchors, shape in zip(head_outputs["bbox_regression"], scores_all, image_anchors,
                                               image_shapes):
            boxes = box_ops.clip_boxes_to_image(self.box_coder.decode_single(reg, anchors), shape)
            bs, ss, ls = [], [], []
            for c in range(scores.shape[1]):
                s = scores[:, c]
                keep = s > self.score_thresh
                s, b = s[keep], boxes[keep]
                s, idx = s.topk(det_utils._topk_min(s, self.topk_candidates, 0))
                bs.append(b[idx])
                ss.append(s)
                ls.append(torch.full_like(s, c + 1, dtype=torch.int64))
            b, s, lab = torch.cat(bs), torch.cat(ss), torch.cat(ls)
            keep = box_ops.batched_nms(b, s, lab, self.nms_thresh)[: self.detections_per_img]
            out.append({"boxes": b[keep], "scores": s[keep], "labels": lab[keep]})
        return out

    def export_module(self) -> tuple[nn.Module, tuple[int, ...]]:
        return _Dense(self), (1, 3, self.cfg.input_size, self.cfg.input_size)


class _Dense(nn.Module):
    """Normalised image -> (box regression, class logits) over all default boxes."""

    def __init__(self, m: FocalSSD):
        super().__init__()
        self.m = m
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feats = list(self.m.backbone((x - self.mean) / self.std).values())
        h = self.m.head(feats)
        return h["bbox_regression"], h["cls_logits"]


_SMOKE = SSDConfig(input_size=64, layers=(1, 1, 1), width_per_group=8, extras=(64, 64, 32, 32, 32))
_QUICK = SSDConfig(input_size=192, layers=(1, 2, 2), width_per_group=32, extras=(256, 256, 128, 128, 128))


@register_model("ssd_r50", config=SSDConfig, modality="rgb",
                description="SSD on ResNet-50 features + extra layers, focal loss (seed 003 §3.4)",
                profiles={"smoke": Profile(_SMOKE, TrainConfig(epochs=2, batch_size=2, optimizer="adamw", lr=1e-3,
                                                               weight_decay=0.0)),
                          # The detection recipe measured above the floor (docs/models.md): cosine, 6 epochs
                          # (test AP50 0.349, 48 min on one core; 12 epochs gave 0.440 in 67 min).
                          "quick": Profile(_QUICK, TrainConfig(epochs=6, batch_size=8, optimizer="adamw", lr=1e-3,
                                                               weight_decay=5e-4, schedule="cosine",
                                                               warmup_iters=100, brightness_contrast=0.3,
                                                               patience=10)),
                          "paper": Profile(SSDConfig(), TrainConfig(epochs=120, batch_size=16, optimizer="sgd",
                                                                    lr=0.01, momentum=0.9, weight_decay=5e-4,
                                                                    milestones=(2 / 3, 5 / 6), warmup_iters=500))})
def ssd_r50(cfg: SSDConfig) -> FocalSSD:
    return FocalSSD(cfg)
