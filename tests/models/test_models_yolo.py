"""YOLOv3 pieces against analytic cases: anchors, the dynamic sparsity weight, target assignment, pruning."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from parceldata.models import prune
from parceldata.models.registry import count_parameters, get_model
from parceldata.models.yolo import YOLOv3, kmeans_anchors


def _smoke(**kw) -> YOLOv3:
    torch.manual_seed(0)
    e = get_model("yolov3_slim")
    return e.build(dataclasses.replace(e.profile("smoke").model, **kw))


def _randomise_bn(model: torch.nn.Module, seed: int = 1) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                n = m.num_features
                m.weight.copy_(torch.rand(n, generator=g))
                m.bias.copy_(torch.randn(n, generator=g) * 0.1)
                m.running_mean.copy_(torch.randn(n, generator=g) * 0.1)
                m.running_var.copy_(torch.rand(n, generator=g) + 0.5)


def test_kmeans_recovers_three_clusters_sorted_by_area():
    rng = np.random.default_rng(0)
    centres = np.array([[10, 12], [40, 30], [100, 120]], float)
    wh = np.concatenate([c * (1 + 0.02 * rng.standard_normal((50, 2))) for c in centres])
    got = np.array(kmeans_anchors(wh, 3, seed=0))
    np.testing.assert_allclose(got, centres, rtol=0.05)
    assert len(kmeans_anchors(wh[:2], 9)) == 9  # fewer boxes than clusters still gives 9 anchors


def test_dynamic_sparsity_weight_follows_eq2():
    m = _smoke(sparsity="cosine", lambda_s=1e-3, lambda_f=5e-4)
    for cur, mx in [(0, 100), (50, 100), (100, 100)]:
        m.set_progress(cur, mx)
        expect = 5e-4 + (1e-3 - 5e-4) * math.cos(cur / mx * math.pi / 2)
        assert m.sparsity_weight() == pytest.approx(expect)
    m.set_progress(0, 100)
    assert m.sparsity_weight() == pytest.approx(1e-3)
    m.set_progress(100, 100)
    assert m.sparsity_weight() == pytest.approx(5e-4)
    assert _smoke(sparsity="fixed", lambda_fixed=5e-4).sparsity_weight() == 5e-4
    assert _smoke(sparsity="none").sparsity_weight() == 0.0


def test_sparsity_loss_is_lambda_times_l1_of_gammas():
    m = _smoke(sparsity="fixed", lambda_fixed=1e-3)
    m.train()
    losses = m([torch.rand(3, 64, 64)], [{"boxes": torch.tensor([[4.0, 4, 30, 30]]), "labels": torch.tensor([1])}])
    l1 = sum(u.bn.weight.abs().sum() for u in m.prunable())
    assert losses["sparsity"].item() == pytest.approx(1e-3 * l1.item())


def test_a_box_goes_to_its_best_anchor_scale_and_cell():
    # Anchors small..large; a 40x40 box at the centre matches anchor (40, 40) exactly: scale k = 1
    # (stride 16), anchor 1, cell (2, 2) of the 4x4 grid at 64 px. Only that cell gets a positive.
    anchors = ((4, 4), (6, 6), (8, 8), (30, 30), (40, 40), (50, 50), (60, 60), (62, 62), (64, 64))
    m = _smoke(anchors=anchors, sparsity="none", ignore_iou=1.0)
    m.train()
    box = torch.tensor([[12.0, 12.0, 52.0, 52.0]])
    x, scales = m._prepare([torch.rand(3, 64, 64)])
    outs = m.raw(x)
    # Make every prediction confidently negative, then the objectness loss is ~ one positive's.
    with torch.no_grad():
        for o in outs:
            o.view(1, 3, 9, o.shape[2], o.shape[3])[:, :, 4] = -20.0
    losses = m.loss(outs, [{"boxes": box, "labels": torch.tensor([2])}], scales)
    assert losses["obj"].item() == pytest.approx(20.0, abs=1e-3)  # BCE(-20 logit, target 1)
    # The positive's class target: class 2 of 4; three BCE negatives and one positive on its logits.
    o = outs[1].view(1, 3, 9, 4, 4)[0, 1, :, 2, 2]
    cls = torch.nn.functional.binary_cross_entropy_with_logits(o[5:], torch.tensor([0.0, 1, 0, 0]), reduction="sum")
    assert losses["cls"].item() == pytest.approx(cls.item(), rel=1e-5)


def test_40_percent_pruned_net_is_smaller_and_equals_the_masked_original():
    m = _smoke()
    _randomise_bn(m)
    m.eval()
    small, spec = prune.prune(m, 0.4)
    small.eval()
    assert count_parameters(small) < count_parameters(m)
    assert spec["channels_removed_fraction"] > 0.2
    ref = prune.masked(m, spec).eval()
    x = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        for a, b in zip(ref.raw(x), small.raw(x)):
            assert a.shape == b.shape
            assert (a - b).abs().max().item() < 1e-5
        assert max((a - b).abs().max().item() for a, b in zip(m.raw(x), small.raw(x))) > 1e-3  # masking mattered
    # Shortcut consistency: a stage's down-sampling conv and every block's second conv keep one set.
    for stage in small.stages:
        widths = {stage[0].conv.out_channels} | {blk.cv2.conv.out_channels for blk in stage[1:]}
        assert len(widths) == 1
    # The spec is plain data that rebuilds the same network.
    again = prune.apply_spec(m, {"kept": {k: list(v) for k, v in spec["kept"].items()}})
    assert all(torch.equal(a, b) for a, b in zip(again.state_dict().values(), small.state_dict().values()))


def test_pruning_without_fusion_and_zero_ratio():
    m = _smoke(fusion=False)
    _randomise_bn(m, 5)
    m.eval()
    same, spec = prune.prune(m, 0.0)
    assert count_parameters(same) == count_parameters(m)
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(m.raw(x), same.eval().raw(x)))
        small, spec = prune.prune(m, 0.4)
        for a, b in zip(prune.masked(m, spec).eval().raw(x), small.eval().raw(x)):
            assert (a - b).abs().max().item() < 1e-5
    with pytest.raises(ValueError, match="ratio"):
        prune.prune(m, 1.0)
