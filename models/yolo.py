"""YOLOv3 with network slimming (seed 000 §2.2) and Imp-YOLOv3 (seed 002 §3.1).

Darknet-53 with a width multiplier and per-stage block counts, three detection scales (strides 32,
16, 8), YOLOv3's target assignment (each ground truth goes to the best of the 9 anchors by
width/height IoU, in the cell of its centre) and loss (BCE objectness with an ignore threshold, BCE
centre offsets, MSE log-size scaled by 2 - wh, BCE classes). Options:

- ``fusion``: the BN-ReLU-Conv fusion of seed 000 Fig. 4: the shallower backbone map is max-pooled
  to the deeper one's size, concatenated with it, and fused by BatchNorm -> ReLU -> 1x1 Conv before
  the detection head of that scale;
- ``sparsity``: the L1 penalty on the BN scale factors gamma, with the cosine dynamic weight of eq. 2,
  ``lambda_d = lambda_f + (lambda_s - lambda_f) cos(I_cur / I_max * pi / 2)``, or a fixed weight (Table 4);
- ``block = "cbam"``: Imp-YOLOv3, a CBAM (channel then spatial attention, Woo et al. 2018) on the
  residual branch of every Darknet block; ``box_loss = "giou"`` replaces the offset/size terms by
  ``torchvision.ops.generalized_box_iou_loss``.

Every conv-BN-activation unit names the channel "slot" its output belongs to; units whose outputs
are added by a shortcut share one slot. ``channels`` in the config overrides slot widths: that is how
a pruned network (``parceldata.models.prune``) is rebuilt physically smaller from data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F
from parceldata.models.registry import Profile, TrainConfig, register_model
from torch import nn
from torchvision.ops import batched_nms, box_iou, generalized_box_iou_loss

COCO_ANCHORS: tuple[tuple[float, float], ...] = (
    (10, 13), (16, 30), (33, 23), (30, 61), (62, 45), (59, 119), (116, 90), (156, 198), (373, 326))
"""Seed 000 Table 1 (YOLOv3's COCO clusters at 416 px), small to large."""

STAGE_CHANNELS = (64, 128, 256, 512, 1024)
HEAD_CHANNELS = (512, 256, 128)  # per scale, deepest first


@dataclass(frozen=True)
class YoloConfig:
    num_classes: int = 4
    in_channels: int = 3
    width: float = 1.0
    depth: tuple[int, ...] = (1, 2, 8, 8, 4)  # residual blocks per Darknet stage
    input_size: int = 416
    anchors: tuple[tuple[float, float], ...] | None = None  # 9 (w, h) at input_size; None = k-means at train time
    # (a model built without training uses Table 1's COCO anchors scaled to input_size)
    fusion: bool = True
    block: str = "residual"  # residual | cbam
    box_loss: str = "mse"  # mse | giou
    sparsity: str = "cosine"  # cosine | fixed | none
    lambda_s: float = 1e-3
    lambda_f: float = 5e-4
    lambda_fixed: float = 1e-3
    ignore_iou: float = 0.5
    score_threshold: float = 0.001  # as YOLO evaluates mAP (conf_thres 0.001)
    nms_iou: float = 0.45
    max_detections: int = 100
    channels: tuple[tuple[str, int], ...] | None = None  # slot -> width, for pruned networks


def _w(c: int, width: float) -> int:
    return max(2, int(round(c * width)))


def default_slots(cfg: YoloConfig) -> dict[str, int]:
    """Slot name -> width before any pruning."""
    w = cfg.width
    s: dict[str, int] = {"stem": _w(32, w)}
    for i, (c, n) in enumerate(zip(STAGE_CHANNELS, cfg.depth)):
        s[f"s{i}"] = _w(c, w)
        for j in range(n):
            s[f"s{i}b{j}"] = max(1, _w(c, w) // 2)
    for k, m in enumerate(HEAD_CHANNELS):
        m = _w(m, w)
        for c in range(6):
            s[f"h{k}c{c}"] = m if c % 2 == 0 else 2 * m
        if k < 2:
            s[f"l{k}"] = max(1, m // 2)
    return s


class ConvBNAct(nn.Module):
    """Conv (no bias) -> BN -> LeakyReLU(0.1); ``slot`` names its output channels, ``in_slots`` its input."""

    def __init__(self, cin: int, cout: int, k: int, stride: int = 1, *, slot: str, in_slots: tuple[str, ...]):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, stride, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(cout)
        self.act = nn.LeakyReLU(0.1)
        self.slot, self.in_slots = slot, in_slots

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class CBAM(nn.Module):
    """Convolutional Block Attention Module: channel (avg + max MLP) then spatial (7x7 conv) attention."""

    def __init__(self, c: int, reduction: int = 8, bias: bool = True):
        super().__init__()
        h = max(1, c // reduction)
        self.mlp = nn.Sequential(nn.Conv2d(c, h, 1, bias=bias), nn.ReLU(), nn.Conv2d(h, c, 1, bias=bias))
        self.spatial = nn.Conv2d(2, 1, 7, padding=3, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x * torch.sigmoid(self.mlp(F.adaptive_avg_pool2d(x, 1)) + self.mlp(F.adaptive_max_pool2d(x, 1)))
        s = torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)
        return x * torch.sigmoid(self.spatial(s))


class Residual(nn.Module):
    def __init__(self, c: int, hidden: int, *, slot: str, hidden_slot: str, cbam: bool):
        super().__init__()
        self.cv1 = ConvBNAct(c, hidden, 1, slot=hidden_slot, in_slots=(slot,))
        self.cv2 = ConvBNAct(hidden, c, 3, slot=slot, in_slots=(hidden_slot,))
        self.cbam = CBAM(c) if cbam else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        if self.cbam is not None:
            y = self.cbam(y)
        return x + y


class Fusion(nn.Module):
    """BN -> ReLU -> 1x1 Conv over [maxpool(shallow), deep] (seed 000, BN-ReLU-Conv)."""

    def __init__(self, cin: int, cout: int, *, slot: str, in_slots: tuple[str, ...]):
        super().__init__()
        self.bn = nn.BatchNorm2d(cin)
        self.conv = nn.Conv2d(cin, cout, 1, bias=True)
        self.slot, self.in_slots = slot, in_slots

    def forward(self, shallow: torch.Tensor, deep: torch.Tensor) -> torch.Tensor:
        x = torch.cat([F.max_pool2d(shallow, 2, 2, ceil_mode=True)[..., :deep.shape[2], :deep.shape[3]], deep], 1)
        return self.conv(F.relu(self.bn(x)))


class YoloBase(nn.Module):
    """Anchor-based 3-scale head logic shared by the YOLO family: resize, decode, loss, NMS.

    Subclasses set ``cfg`` (with num_classes, input_size, box_loss, ignore_iou, score_threshold,
    nms_iou, max_detections, sparsity), ``anchors`` (3, 3, 2) deepest scale first, ``strides`` and
    ``raw(x)`` -> the three head maps, deepest first.
    """

    strides: tuple[int, ...] = (32, 16, 8)

    def prunable(self) -> list[ConvBNAct]:
        return [m for m in self.modules() if isinstance(m, ConvBNAct)]

    # ------------------------------------------------------------------------- pieces -----
    def _init_biases(self) -> None:
        # YOLOv5's prior: objectness bias ~ 8 objects per 640^2 image (at most p = 0.05), classes ~ uniform.
        for k, conv in enumerate(self.outs):
            b = conv.bias.detach().view(3, -1)
            p = min(0.05, 8 / (self.cfg.input_size / self.strides[k]) ** 2)
            b[:, 4] = math.log(p / (1 - p))
            b[:, 5:] = math.log(0.6 / max(self.cfg.num_classes - 0.99, 1))
            conv.bias.data = b.reshape(-1)

    def set_progress(self, iteration: int, max_iterations: int) -> None:
        """The trainer's iteration counter, for the dynamic sparsity weight of eq. 2."""
        self._progress = (iteration, max(1, max_iterations))

    def sparsity_weight(self) -> float:
        c = self.cfg
        if getattr(c, "sparsity", "none") == "none":
            return 0.0
        if c.sparsity == "fixed":
            return c.lambda_fixed
        cur, mx = self._progress
        return c.lambda_f + (c.lambda_s - c.lambda_f) * math.cos(min(cur / mx, 1.0) * math.pi / 2)

    def export_module(self) -> tuple[nn.Module, tuple[int, ...]]:
        """The dense network for ONNX: (1, C, S, S) -> the three raw head maps."""
        return _Raw(self), (1, self.cfg.in_channels, self.cfg.input_size, self.cfg.input_size)

    def _prepare(self, images: list[torch.Tensor]) -> tuple[torch.Tensor, list[tuple[float, float]]]:
        size = self.cfg.input_size
        batch, scales = [], []
        for im in images:
            h, w = im.shape[-2:]
            batch.append(F.interpolate(im[None], size=(size, size), mode="bilinear", align_corners=False)[0])
            scales.append((size / w, size / h))
        return torch.stack(batch), scales

    def _decode(self, outs: list[torch.Tensor]) -> list[torch.Tensor]:
        """Per scale (B, 3, H, W, 5 + C) with xywh in input pixels, objectness and class as logits."""
        res = []
        for k, o in enumerate(outs):
            b, _, h, w = o.shape
            p = o.view(b, 3, 5 + self.cfg.num_classes, h, w).permute(0, 1, 3, 4, 2)
            gy, gx = torch.meshgrid(torch.arange(h, device=o.device), torch.arange(w, device=o.device), indexing="ij")
            xy = (torch.sigmoid(p[..., :2]) + torch.stack([gx, gy], -1)) * self.strides[k]
            wh = torch.exp(p[..., 2:4].clamp(max=8.0)) * self.anchors[k].view(1, 3, 1, 1, 2)
            res.append(torch.cat([xy, wh, p[..., 4:]], -1))
        return res

    def forward(self, images: list[torch.Tensor], targets: list[dict] | None = None):
        x, scales = self._prepare(images)
        outs = self.raw(x)
        if self.training:
            if targets is None:
                raise ValueError("training mode needs targets")
            return self.loss(outs, targets, scales)
        return self.postprocess(outs, scales, [im.shape[-2:] for im in images])

    # -------------------------------------------------------------------------- loss -----
    def loss(self, outs: list[torch.Tensor], targets: list[dict], scales: list[tuple[float, float]]) -> dict:
        cfg = self.cfg
        dec = self._decode(outs)
        bsz = outs[0].shape[0]
        anchors_all = self.anchors.reshape(9, 2)
        gts = []
        for t, (sx, sy) in zip(targets, scales):
            bx = t["boxes"].to(outs[0].device).float() * torch.tensor([sx, sy, sx, sy], device=outs[0].device)
            gts.append((bx, t["labels"].to(outs[0].device)))
        l_obj = outs[0].new_zeros(())
        l_box = outs[0].new_zeros(())
        l_cls = outs[0].new_zeros(())
        for k, d in enumerate(dec):
            _, _, h, w, _ = d.shape
            stride = self.strides[k]
            obj_t = torch.zeros(d.shape[:4], device=d.device)
            noobj = torch.ones(d.shape[:4], dtype=torch.bool, device=d.device)
            pos = []  # (b, a, gj, gi, gt box xyxy, label)
            for b, (bx, lab) in enumerate(gts):
                if len(bx) == 0:
                    continue
                # Ignore: predictions overlapping any ground truth enough are not negatives.
                pb = _xywh2xyxy(d[b, ..., :4].reshape(-1, 4).detach())
                best = box_iou(pb, bx).amax(1).view(3, h, w)
                noobj[b] &= best <= cfg.ignore_iou
                wh = bx[:, 2:] - bx[:, :2]
                inter = torch.minimum(wh[:, None], anchors_all[None]).prod(-1)
                iou = inter / (wh.prod(-1)[:, None] + anchors_all.prod(-1)[None] - inter)
                best_a = iou.argmax(1)
                for g in range(len(bx)):
                    a_all = int(best_a[g])
                    if a_all // 3 != 2 - k:  # anchors are stored small->large; scale 0 holds the largest
                        continue
                    a = a_all % 3
                    cx, cy = float(bx[g, 0] + bx[g, 2]) / 2, float(bx[g, 1] + bx[g, 3]) / 2
                    gi, gj = min(int(cx // stride), w - 1), min(int(cy // stride), h - 1)
                    pos.append((b, a, gj, gi, bx[g], int(lab[g])))
            for b, a, gj, gi, _, _ in pos:
                obj_t[b, a, gj, gi] = 1.0
                noobj[b, a, gj, gi] = True
            l_obj = l_obj + F.binary_cross_entropy_with_logits(d[..., 4], obj_t, reduction="none")[noobj].sum()
            if not pos:
                continue
            idx = torch.tensor([p[:4] for p in pos], device=d.device)
            pred = d[idx[:, 0], idx[:, 1], idx[:, 2], idx[:, 3]]  # (P, 5 + C)
            raw = outs[k].view(bsz, 3, 5 + cfg.num_classes, h, w).permute(0, 1, 3, 4, 2)[
                idx[:, 0], idx[:, 1], idx[:, 2], idx[:, 3]]
            gt = torch.stack([p[4] for p in pos])
            labels = torch.tensor([p[5] for p in pos], device=d.device)
            if cfg.box_loss == "giou":
                l_box = l_box + generalized_box_iou_loss(_xywh2xyxy(pred[:, :4]), gt, reduction="sum")
            else:
                gxy = (gt[:, :2] + gt[:, 2:]) / 2 / stride
                off = gxy - idx[:, [3, 2]].float()
                gwh = (gt[:, 2:] - gt[:, :2]).clamp(min=1e-3)
                anc = self.anchors[k][idx[:, 1]]
                scale = 2.0 - gwh.prod(-1) / cfg.input_size ** 2
                l_box = l_box + (scale[:, None] * F.binary_cross_entropy_with_logits(
                    raw[:, :2], off.clamp(0, 1), reduction="none")).sum()
                l_box = l_box + (scale[:, None] * (raw[:, 2:4] - torch.log(gwh / anc)) ** 2).sum() / 2
            cls_t = F.one_hot(labels - 1, cfg.num_classes).float()
            l_cls = l_cls + F.binary_cross_entropy_with_logits(pred[:, 5:], cls_t, reduction="sum")
        out = {"box": l_box / bsz, "obj": l_obj / bsz, "cls": l_cls / bsz}
        lam = self.sparsity_weight()
        if lam > 0:
            out["sparsity"] = lam * sum(m.bn.weight.abs().sum() for m in self.prunable())
        return out

    # ------------------------------------------------------------------------ predict -----
    @torch.no_grad()
    def postprocess(self, outs: list[torch.Tensor], scales: list[tuple[float, float]], sizes) -> list[dict]:
        cfg = self.cfg
        dec = torch.cat([d.reshape(d.shape[0], -1, d.shape[-1]) for d in self._decode(outs)], 1)
        results = []
        for b in range(dec.shape[0]):
            p = dec[b]
            scores = torch.sigmoid(p[:, 4:5]) * torch.sigmoid(p[:, 5:])  # (N, C)
            n_idx, c_idx = torch.nonzero(scores > cfg.score_threshold, as_tuple=True)
            boxes = _xywh2xyxy(p[n_idx, :4])
            sc = scores[n_idx, c_idx]
            keep = batched_nms(boxes, sc, c_idx, cfg.nms_iou)[: cfg.max_detections]
            sx, sy = scales[b]
            h, w = sizes[b]
            bx = boxes[keep] / torch.tensor([sx, sy, sx, sy], device=boxes.device)
            bx[:, 0::2] = bx[:, 0::2].clamp(0, float(w))
            bx[:, 1::2] = bx[:, 1::2].clamp(0, float(h))
            results.append({"boxes": bx, "scores": sc[keep], "labels": c_idx[keep] + 1})
        return results



class YOLOv3(YoloBase):
    """Darknet-53 + YOLOv3 head; torchvision-style detection interface (see the registry)."""

    def __init__(self, cfg: YoloConfig):
        super().__init__()
        anchors = cfg.anchors if cfg.anchors is not None else tuple(
            (a * cfg.input_size / 416, b * cfg.input_size / 416) for a, b in COCO_ANCHORS)
        if len(anchors) != 9:
            raise ValueError("YoloConfig.anchors needs 9 (w, h) pairs, small to large")
        if len(cfg.depth) != 5:
            raise ValueError("YoloConfig.depth needs 5 stage block counts")
        if cfg.block not in ("residual", "cbam") or cfg.box_loss not in ("mse", "giou") or \
                cfg.sparsity not in ("cosine", "fixed", "none"):
            raise ValueError(f"bad YoloConfig option in {cfg}")
        self.cfg = cfg
        self.modality = "rgb" if cfg.in_channels == 3 else "rgbd"
        s = default_slots(cfg)
        s.update(dict(cfg.channels or ()))
        self.slots = s
        self.stem = ConvBNAct(cfg.in_channels, s["stem"], 3, slot="stem", in_slots=("input",))
        self.stages = nn.ModuleList()
        prev = "stem"
        for i, n in enumerate(cfg.depth):
            layers: list[nn.Module] = [ConvBNAct(s[prev], s[f"s{i}"], 3, 2, slot=f"s{i}", in_slots=(prev,))]
            for j in range(n):
                layers.append(Residual(s[f"s{i}"], s[f"s{i}b{j}"], slot=f"s{i}", hidden_slot=f"s{i}b{j}",
                                       cbam=cfg.block == "cbam"))
            self.stages.append(nn.Sequential(*layers))
            prev = f"s{i}"
        # Scale k = 0 (stride 32, stage 4), 1 (stride 16, stage 3), 2 (stride 8, stage 2).
        self.fusions = nn.ModuleList()
        feat_slots = []
        for k in range(3):
            i = 4 - k
            if cfg.fusion:
                fixed = f"fuse{k}"
                s[fixed] = _w(STAGE_CHANNELS[i], cfg.width)
                self.fusions.append(Fusion(s[f"s{i - 1}"] + s[f"s{i}"], s[fixed], slot=fixed,
                                           in_slots=(f"s{i - 1}", f"s{i}")))
                feat_slots.append(fixed)
            else:
                feat_slots.append(f"s{i}")
        self.heads = nn.ModuleList()
        self.laterals = nn.ModuleList()
        self.outs = nn.ModuleList()
        no = 3 * (5 + cfg.num_classes)
        for k in range(3):
            in_slots = (feat_slots[k],) if k == 0 else (f"l{k - 1}", feat_slots[k])
            convs, cin_slots = [], in_slots
            for c in range(6):
                name = f"h{k}c{c}"
                cin = sum(s[x] for x in cin_slots)
                convs.append(ConvBNAct(cin, s[name], 1 if c % 2 == 0 else 3, slot=name, in_slots=cin_slots))
                cin_slots = (name,)
            self.heads.append(nn.ModuleList(convs))
            self.outs.append(nn.Conv2d(s[f"h{k}c5"], no, 1))
            if k < 2:
                self.laterals.append(ConvBNAct(s[f"h{k}c4"], s[f"l{k}"], 1, slot=f"l{k}", in_slots=(f"h{k}c4",)))
        self.register_buffer("anchors", torch.tensor(anchors, dtype=torch.float32).reshape(3, 3, 2).flip(0),
                             persistent=False)  # [scale k][anchor] with k = 0 the largest anchors
        self._progress = (0, 1)
        self._init_biases()



    def raw(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The three raw head outputs (B, 3 * (5 + C), H_k, W_k), deepest first."""
        x = self.stem(x)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        maps = [self.fusions[k](feats[3 - k], feats[4 - k]) if self.cfg.fusion else feats[4 - k] for k in range(3)]
        outs, route = [], None
        for k in range(3):
            y = maps[k] if route is None else torch.cat(
                [F.interpolate(self.laterals[k - 1](route), size=maps[k].shape[2:], mode="nearest"), maps[k]], 1)
            for c, conv in enumerate(self.heads[k]):
                y = conv(y)
                if c == 4:
                    route = y
            outs.append(self.outs[k](y))
        return outs


class _Raw(nn.Module):
    def __init__(self, model: YOLOv3):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(self.model.raw(x))


def _xywh2xyxy(b: torch.Tensor) -> torch.Tensor:
    return torch.cat([b[..., :2] - b[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2], -1)


# ---------------------------------------------------------------------------- anchors -----

def kmeans_anchors(wh: np.ndarray, k: int = 9, *, seed: int = 0, iters: int = 100) -> tuple[tuple[float, float], ...]:
    """k-means with the 1 - IoU distance of YOLOv2 over box sizes (N, 2); clusters sorted by area.

    With fewer distinct boxes than ``k``, the missing clusters are scaled copies of the found ones.
    """
    wh = np.asarray(wh, np.float64).reshape(-1, 2)
    wh = wh[(wh > 0).all(1)]
    if len(wh) == 0:
        raise ValueError("no boxes to cluster anchors from")
    rng = np.random.default_rng(seed)
    uniq = np.unique(wh, axis=0)
    kk = min(k, len(uniq))
    centres = uniq[rng.choice(len(uniq), kk, replace=False)]

    def iou(a: np.ndarray, c: np.ndarray) -> np.ndarray:
        inter = np.minimum(a[:, None], c[None]).prod(-1)
        return inter / (a.prod(-1)[:, None] + c.prod(-1)[None] - inter)

    for _ in range(iters):
        assign = iou(wh, centres).argmax(1)
        new = np.array([np.median(wh[assign == j], 0) if (assign == j).any() else centres[j] for j in range(kk)])
        if np.allclose(new, centres):
            break
        centres = new
    centres = centres[np.argsort(centres.prod(1))]
    while len(centres) < k:  # spread the few clusters over scales
        centres = np.concatenate([centres, centres[-1:] * 1.5])
    return tuple((round(float(a), 2), round(float(b), 2)) for a, b in centres[:k])


def fit_anchors(cfg: YoloConfig, dataset) -> YoloConfig:
    """Fill ``cfg.anchors`` by k-means on the training boxes of ``dataset`` at the input size."""
    if cfg.anchors is not None:
        return cfg
    wh = []
    for i in range(len(dataset.ids)):
        scene = dataset.scene(i)  # parsed once, then reused by the training epochs
        sx, sy = cfg.input_size / scene.camera.width, cfg.input_size / scene.camera.height
        wh.extend((p.bbox[2] * sx, p.bbox[3] * sy) for p in scene.parcels if p.area > 0)
    return replace(cfg, anchors=kmeans_anchors(np.array(wh), 9, seed=0))


# ---------------------------------------------------------------------------- registry ----

_YOLO_TRAIN_PAPER = TrainConfig(epochs=30, batch_size=8, optimizer="sgd", lr=0.01, momentum=0.9,
                                weight_decay=5e-4, milestones=(0.25, 0.5), gamma=0.1, warmup_iters=500)
# Seed 000 Table 2: batch 8, lr 0.01 divided by 10 at iterations 2000 and 4000 of 8000, momentum
# 0.9, weight decay 0.0005. The milestones here are those iterations as fractions of the total.

_SMOKE = dict(width=0.0625, depth=(1, 1, 1, 1, 1), input_size=64)
_QUICK = dict(width=0.25, depth=(1, 1, 2, 2, 1), input_size=224)
_SMOKE_TRAIN = TrainConfig(epochs=2, batch_size=2, optimizer="adamw", lr=1e-3, weight_decay=0.0, hflip=0.5)

# yolov3_slim's quick profile: a 160 px input (the tiny preset's parcels span ~10-40 px at 160x120),
# warm-up then a cosine schedule.
_QUICK_SLIM = dict(_QUICK, input_size=160)
_QUICK_SLIM_TRAIN = TrainConfig(epochs=12, batch_size=8, optimizer="adamw", lr=2e-3, weight_decay=5e-4,
                                schedule="cosine", warmup_iters=100, brightness_contrast=0.3, patience=10)


@register_model("yolov3_slim", config=YoloConfig, modality="rgb",
                description="YOLOv3 (Darknet-53, width multiplier) + BN-ReLU-Conv fusion, network slimming (seed 000)",
                profiles={"smoke": Profile(YoloConfig(**_SMOKE), _SMOKE_TRAIN),
                          "quick": Profile(YoloConfig(**_QUICK_SLIM), _QUICK_SLIM_TRAIN),
                          "paper": Profile(YoloConfig(), _YOLO_TRAIN_PAPER)})
def yolov3_slim(cfg: YoloConfig) -> YOLOv3:
    return YOLOv3(cfg)


_IMP = dict(block="cbam", box_loss="giou", sparsity="none", fusion=False)


@register_model("imp_yolov3", config=YoloConfig, modality="rgb",
                description="Imp-YOLOv3: CBAM on the Darknet residual blocks, GIoU box loss (seed 002 §3.1)",
                profiles={"smoke": Profile(YoloConfig(**_SMOKE, **_IMP), _SMOKE_TRAIN),
                          # The recipe that took yolov3_slim past the floor (160 px, cosine, 12 epochs).
                          "quick": Profile(YoloConfig(**_QUICK_SLIM, **_IMP), _QUICK_SLIM_TRAIN),
                          "paper": Profile(YoloConfig(**_IMP), _YOLO_TRAIN_PAPER)})
def imp_yolov3(cfg: YoloConfig) -> YOLOv3:
    return YOLOv3(cfg)
