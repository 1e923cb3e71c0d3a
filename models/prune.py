"""Channel pruning of YOLOv3 by BN scale factors (network slimming; seed 000 §2.2, Fig. 2).

1. Every conv-BN unit's |gamma| values go into one pool; the global threshold is the value below which
   ``ratio`` of them lie.
2. Units whose outputs are added by a shortcut share a slot (see ``parceldata.models.yolo``); a channel
   of a slot is kept when any of its units keeps it, so shortcuts stay consistent. A slot keeps at
   least its strongest channel.
3. The kept channel indices per slot (the *spec*, plain data saved as ``prune.json``) rebuild a
   physically smaller network: each conv takes the kept rows of its output slot and the kept columns of
   its input slots.

A removed channel is exactly the channel of the *masked* original whose BN gamma and beta are zero:
its activation is 0 everywhere, so it adds nothing downstream. The one place where a zero input still
contributes is the BN-ReLU-Conv fusion (BN before the conv): there the constant ReLU(BN(0)) of each
removed input is folded into the fusion conv's bias, which is exact for a 1x1 conv. So, before any
fine-tuning, the pruned network computes what the masked original computes.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import torch
import torch.nn.functional as F
from parceldata.models.yolo import ConvBNAct, Fusion, YOLOv3


def _units(model: YOLOv3) -> list[ConvBNAct]:
    if model.cfg.block != "residual":
        raise ValueError("channel pruning supports the residual Darknet (yolov3_slim), not the CBAM blocks")
    return model.prunable()


def compute_spec(model: YOLOv3, ratio: float) -> dict[str, Any]:
    """The kept channels per slot for a global |gamma| threshold at ``ratio`` (0 <= ratio < 1)."""
    if not 0.0 <= ratio < 1.0:
        raise ValueError(f"ratio must be in [0, 1), got {ratio}")
    units = _units(model)
    gammas = torch.cat([u.bn.weight.detach().abs().flatten() for u in units])
    k = int(ratio * len(gammas))
    thr = float(torch.sort(gammas).values[k]) if k > 0 else 0.0
    score: dict[str, torch.Tensor] = {}
    for u in units:
        g = u.bn.weight.detach().abs()
        score[u.slot] = torch.maximum(score[u.slot], g) if u.slot in score else g
    kept = {}
    for slot, s in sorted(score.items()):
        idx = torch.nonzero(s >= thr).flatten() if thr > 0 else torch.arange(len(s))
        if len(idx) == 0:
            idx = s.argmax().reshape(1)
        kept[slot] = [int(i) for i in idx]
    n_before = sum(len(s) for s in score.values())
    n_after = sum(len(v) for v in kept.values())
    return {"ratio": ratio, "threshold": thr, "kept": kept,
            "widths_before": {s: len(v) for s, v in sorted(score.items())},
            "widths_after": {s: len(v) for s, v in kept.items()},
            "channels_removed_fraction": 1 - n_after / n_before}


def _idx(model: YOLOv3, kept: dict[str, list[int]], slots: tuple[str, ...]) -> torch.Tensor:
    """Kept input-channel indices of a concatenation of ``slots``."""
    out, off = [], 0
    for s in slots:
        width = model.cfg.in_channels if s == "input" else model.slots[s]
        idx = kept.get(s, list(range(width)))
        out.extend(off + i for i in idx)
        off += width
    return torch.tensor(out, dtype=torch.long)


def apply_spec(model: YOLOv3, spec: dict[str, Any]) -> YOLOv3:
    """The physically smaller network that ``spec`` describes, with the original's kept weights."""
    kept = spec["kept"]
    _units(model)
    unknown = set(kept) - set(model.slots)
    if unknown:
        raise ValueError(f"the spec names slots the model lacks: {sorted(unknown)}")
    widths = dict(model.cfg.channels or ())
    widths.update({s: len(v) for s, v in kept.items()})
    cfg = dataclasses.replace(model.cfg, channels=tuple(sorted(widths.items())))
    new = YOLOv3(cfg).to(next(model.parameters()).device)
    old_mods = dict(model.named_modules())
    with torch.no_grad():
        for name, m in new.named_modules():
            o = old_mods[name]
            if isinstance(m, ConvBNAct):
                oi = torch.tensor(kept[m.slot]) if m.slot in kept else torch.arange(o.conv.out_channels)
                ii = _idx(model, kept, m.in_slots)
                m.conv.weight.copy_(o.conv.weight[oi][:, ii])
                for attr in ("weight", "bias", "running_mean", "running_var"):
                    getattr(m.bn, attr).copy_(getattr(o.bn, attr)[oi])
                m.bn.num_batches_tracked.copy_(o.bn.num_batches_tracked)
            elif isinstance(m, Fusion):
                ii = _idx(model, kept, m.in_slots)
                removed = torch.tensor(sorted(set(range(o.conv.in_channels)) - set(ii.tolist())), dtype=torch.long)
                for attr in ("weight", "bias", "running_mean", "running_var"):
                    getattr(m.bn, attr).copy_(getattr(o.bn, attr)[ii])
                m.bn.num_batches_tracked.copy_(o.bn.num_batches_tracked)
                m.conv.weight.copy_(o.conv.weight[:, ii])
                bias = o.conv.bias.clone()
                if len(removed):
                    bn = o.bn
                    const = F.relu(bn.bias[removed] - bn.weight[removed] * bn.running_mean[removed]
                                   / torch.sqrt(bn.running_var[removed] + bn.eps))
                    bias += o.conv.weight[:, removed, 0, 0] @ const
                m.conv.bias.copy_(bias)
        for k, out in enumerate(new.outs):
            ii = _idx(model, kept, (f"h{k}c5",))
            out.weight.copy_(model.outs[k].weight[:, ii])
            out.bias.copy_(model.outs[k].bias)
    return new


def masked(model: YOLOv3, spec: dict[str, Any]) -> YOLOv3:
    """A copy of ``model`` whose removed channels have BN gamma = beta = 0 (their outputs are 0)."""
    m = copy.deepcopy(model)
    with torch.no_grad():
        for u in _units(m):
            drop = sorted(set(range(u.bn.num_features)) - set(spec["kept"].get(u.slot, range(u.bn.num_features))))
            if drop:
                u.bn.weight[drop] = 0.0
                u.bn.bias[drop] = 0.0
    return m


def prune(model: YOLOv3, ratio: float) -> tuple[YOLOv3, dict[str, Any]]:
    spec = compute_spec(model, ratio)
    return apply_spec(model, spec), spec
