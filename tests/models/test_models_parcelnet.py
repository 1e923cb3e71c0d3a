"""ParcelNet (seed 004 §3-5): parameter counts of Tables 1 and 3, the shared trunk, the depth
colourisation, the 3-level target, the regions evaluator, overfitting and the CLI end to end."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
import torch
from parceldata.models import parcelnet as pn
from parceldata.models.registry import count_parameters, get_model

from parceldata import io

# Seed 004, Table 1 and Table 3.
PAPER_COUNTS = {"ParcelNet(R50)": 25_671_747, "ParcelNet(R101)": 44_663_875, "ParcelNet(D121)": 8_068_995,
                "ParcelNet(D169)": 14_254_979, "ParcelNet(D169)+CBAM": 14_289_991}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("label", list(PAPER_COUNTS))
def test_parameter_counts_match_tables_1_and_3(label):
    entry = get_model("parcelnet")
    with torch.device("meta"):
        n = count_parameters(entry.build(entry.variants[label]))
    assert abs(n - PAPER_COUNTS[label]) <= 0.01 * PAPER_COUNTS[label]
    assert n == PAPER_COUNTS[label]  # the head is sized so that they agree exactly (module docstring)


def test_paper_profile_is_d169_with_cbam():
    cfg = get_model("parcelnet").profile("paper").model
    assert (cfg.backbone, cfg.cbam, cfg.width, cfg.output_stride) == ("d169", True, 1.0, 32)


def test_one_trunk_serves_both_streams():
    torch.manual_seed(0)
    m = pn._create_parcelnet(dataclasses.replace(pn._SMOKE, input_size=(48, 64))).eval()
    trunk_params = count_parameters(m.backbone)
    assert count_parameters(m) == trunk_params + count_parameters(m.head)
    calls, fused = [], []
    m.backbone.features.register_forward_hook(lambda mod, i, o: calls.append(i[0].shape[0]))
    m.head.register_forward_hook(lambda mod, i, o: fused.append(i[0]))
    # Depth whose colourisation equals the RGB: a shared trunk must give both halves the same features.
    g = torch.Generator().manual_seed(1)
    depth = 0.5 + 0.3 * torch.rand(1, 48, 64, generator=g)
    rgb = pn.colourise_depth(depth, m.lut)
    with torch.no_grad():
        m.logits(torch.cat([rgb, depth[:, None]], 1))
    assert calls == [2]  # one pass over RGB and depth together
    f = fused[0]
    c = f.shape[1] // 2
    assert torch.allclose(f[:, :c], f[:, c:], atol=1e-5)
    # ... and a different depth changes the depth half only.
    fused.clear()
    with torch.no_grad():
        m.logits(torch.cat([rgb, depth.flip(-1)[:, None]], 1))
    assert torch.allclose(fused[0][:, :c], f[:, :c], atol=1e-5)
    assert not torch.allclose(fused[0][:, c:], f[:, c:], atol=1e-3)


def test_depth_colourisation_is_opencv_jet():
    depth = np.linspace(0.6, 1.0, 256 * 4, dtype=np.float32).reshape(4, 256)
    depth[0, :7] = 0.0  # no reading
    lut = torch.from_numpy(pn.JET_RGB.astype(np.float32) / 255.0)
    got = (pn.colourise_depth(torch.from_numpy(depth)[None], lut)[0].permute(1, 2, 0).numpy() * 255).round()
    valid = depth > 0
    d = depth[valid]
    v = np.round((d.max() - d) / (d.max() - d.min()) * 255).astype(np.uint8)  # nearest = 255
    ref = cv2.applyColorMap(v[:, None], cv2.COLORMAP_JET)[:, 0, ::-1]  # BGR -> RGB
    assert np.array_equal(got[valid], ref.astype(np.float32))
    assert (got[~valid] == 0).all()


def test_target_is_the_grayscale_export_rule(toy_dataset):
    from parceldata.exporters.grayscale import grayscale_labels

    data = io.Dataset(toy_dataset)
    ds = pn.parcelnet_dataset(toy_dataset, None)
    seen_unpickable_face = False
    for i, sid in enumerate(ds.ids):
        scene = data.scene(sid)
        a = data.arrays(scene, need=("instances", "regions"))
        grey = grayscale_labels(scene, a.instances, a.regions)
        expect = np.select([grey == 255, grey == 128], [0, 1], 2)
        got = ds[i][1]["regions"].numpy()
        assert np.array_equal(got, expect)
        seen_unpickable_face |= bool(((a.regions == 1) & (got == 2)).any())
    assert seen_unpickable_face or all(p.pickable for s in ds.ids for p in data.scene(s).parcels)


def test_regions_metrics_by_hand():
    from parceldata.eval.task_metrics import EVALUATORS

    gt = np.array([[0, 0, 1, 1], [2, 2, 1, 1]], np.uint8)
    pred = np.array([[0, 1, 1, 1], [2, 0, 1, 0]], np.uint8)
    m = EVALUATORS["regions_top1"]([gt], [pred], [gt == 1])
    # cm[true, pred]: bg (1, 1, 0); pick (1, 3, 0); unpick (1, 0, 1)
    assert m["PA"] == pytest.approx(5 / 8)
    assert m["IoU_background"] == pytest.approx(1 / 4)  # 1 / (2 + 3 - 1)
    assert m["IoU_pickable"] == pytest.approx(3 / 5)  # 3 / (4 + 4 - 3)
    assert m["IoU_unpickable"] == pytest.approx(1 / 2)
    assert m["MIoU"] == pytest.approx((1 / 4 + 3 / 5 + 1 / 2) / 3)
    # TOP1 (seed 004 §4.2): the centre of the largest predicted graspable component is checked.
    grasp = np.zeros((5, 6), bool)
    grasp[1:4, 1:4] = True
    hit = np.zeros((5, 6), np.uint8)
    hit[1:4, 2:5] = 1  # a 3x3 block: its centre (2, 3) is graspable -> TP
    miss = np.zeros((5, 6), np.uint8)
    miss[1:4, 3:6] = 1  # centre (2, 4) is not graspable -> FP ...
    miss[0, 0] = 1  # ... and this smaller component, on a graspable pixel, is not the TOP1
    grasp_miss = grasp.copy()
    grasp_miss[0, 0] = True
    none = np.zeros((5, 6), np.uint8)  # no proposal: neither TP nor FP
    g = grasp.astype(np.uint8)
    m2 = EVALUATORS["regions_top1"]([g, g, g], [hit, miss, none], [grasp, grasp_miss, grasp])
    assert m2["TOP1"] == 0.5
    assert EVALUATORS["regions_top1"]([g], [none], [grasp])["TOP1"] is None
    with pytest.raises(ValueError, match="lengths differ"):
        EVALUATORS["regions_top1"]([gt], [pred, pred], [gt == 1])


def test_forward_backward_finite_deterministic_and_sized():
    e = get_model("parcelnet")
    g = torch.Generator().manual_seed(0)
    images = [torch.cat([torch.rand(3, 72, 96, generator=g), 0.5 + torch.rand(1, 72, 96, generator=g)])
              for _ in range(2)]
    targets = [{"regions": torch.randint(0, 3, (72, 96), generator=g)} for _ in range(2)]

    def step():
        torch.manual_seed(0)
        m = e.build(e.profile("smoke").model).train()
        loss = m(images, targets)["ce"]
        loss.backward()
        return m, loss, [p.grad.clone() for p in m.parameters() if p.grad is not None]

    m, loss, grads = step()
    assert torch.isfinite(loss) and grads and all(torch.isfinite(x).all() for x in grads)
    _, loss2, grads2 = step()
    assert loss.item() == loss2.item() and all(torch.equal(a, b) for a, b in zip(grads, grads2))
    m.eval()
    with torch.no_grad():
        out = m(images)
    assert [tuple(o["regions"].shape) for o in out] == [(72, 96)] * 2
    assert all(o["regions"].dtype == torch.uint8 and int(o["regions"].max()) <= 2 for o in out)
    assert torch.allclose(out[0]["probs"].sum(0), torch.ones(72, 96), atol=1e-5)
    with pytest.raises(ValueError, match="4, H, W"):
        m([images[0][:3]])
    with pytest.raises(ValueError, match="backbone"):
        e.build(dataclasses.replace(e.profile("smoke").model, backbone="vgg16"))


@pytest.mark.slow
def test_overfits_four_scenes(tmp_path):
    """Four analytic scenes, 60 AdamW steps of the smoke network at 64x80: the loss falls by more than
    half and the MIoU (eval mode, at the images' size) ends more than 1.5 x what it started at and
    what predicting background everywhere scores, and above 0.5 (about 1 min on the shared 2-core CPU)."""
    from parceldata.eval.task_metrics import full_regions_metrics as regions_metrics

    from parceldata.testing import make_toy_dataset

    root = make_toy_dataset(tmp_path / "toy4", n_scenes=4, seed=3)
    ds = pn.parcelnet_dataset(root, None)
    images, targets = pn._collate([ds[i] for i in range(len(ds))])
    torch.manual_seed(0)
    m = pn._create_parcelnet(dataclasses.replace(pn._SMOKE, input_size=(64, 80)))
    opt = torch.optim.AdamW(m.parameters(), lr=1e-2, weight_decay=0.0)

    def miou() -> float:
        return regions_metrics(*pn.val_outputs(m, ds, "cpu", 4))["MIoU"]

    gts = [t["regions"].numpy() for t in targets]
    all_background = regions_metrics(gts, [np.zeros_like(g) for g in gts], [g == 1 for g in gts])["MIoU"]
    before = miou()
    losses = []
    for _ in range(60):
        loss = m(images, targets)["ce"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    after = miou()
    assert losses[-1] < 0.5 * losses[0]
    assert after > 1.5 * max(before, all_background) and after > 0.5, (before, all_background, after)


def test_cli_train_predict_evaluate(toy_dataset, tmp_path, capsys):
    from parceldata.eval.task_metrics import full_regions_metrics as regions_metrics

    from parceldata.cli import main

    run, pred, regs, met = tmp_path / "run", tmp_path / "pred.json", tmp_path / "regions", tmp_path / "m.json"
    assert main(["train", "parcelnet", "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                 "--epochs", "1", "--threads", "1"]) == 0
    import pandas as pd

    row = pd.read_csv(run / "metrics.csv").iloc[-1]
    assert 0.0 <= row["val_MIoU"] <= 1.0 and 0.0 <= row["val_PA"] <= 1.0
    assert main(["predict", str(run), "--data", str(toy_dataset), "--out", str(pred), "--regions", str(regs)]) == 0
    assert json.loads(pred.read_text()) == []
    data = io.Dataset(toy_dataset)
    pngs = sorted(regs.glob("*.png"))
    assert len(pngs) == len(data.scene_ids)
    maps = {int(p.stem): cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in pngs}
    assert all(m.dtype == np.uint8 and m.shape == (120, 160) and m.max() <= 2 for m in maps.values())
    assert main(["evaluate", "--data", str(toy_dataset), "--regions", str(regs), "--out", str(met)]) == 0
    got = json.loads(met.read_text())  # the metrics at the top level
    # `evaluate` scores against the dataset's regions map; the task evaluator on the same maps agrees.
    from parceldata.eval.top1 import graspable_truth

    gts, preds, grasp = [], [], []
    for k, sid in enumerate(data.scene_ids):
        scene = data.scene(sid)
        a = data.arrays(scene, need=("instances", "regions"))
        gts.append(a.regions)
        preds.append(maps[k + 1])
        grasp.append(graspable_truth(a.regions, a.instances, [p.instance_id for p in scene.parcels if p.pickable]))
    ref = regions_metrics(gts, preds, grasp)
    assert got["MIoU"] == pytest.approx(ref["MIoU"]) and got["PA"] == pytest.approx(ref["PA"])
    assert got.get("TOP1") == (None if ref["TOP1"] is None else pytest.approx(ref["TOP1"]))
