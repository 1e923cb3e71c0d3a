"""MS-ST (seed 001 §2.3): the Swin crop segmenter, its FFT target, the crop dataset, pasting crops back,
overfitting 4 scenes, and train -> predict --regions -> evaluate --regions through the CLI."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
import torch
from parceldata.eval.task_metrics import EVALUATORS
from parceldata.models import msst, trainer
from parceldata.models.registry import count_parameters, get_model

from parceldata import crops, io
from parceldata.cli import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _smoke(**kw) -> msst.MSSTConfig:
    return dataclasses.replace(get_model("msst").profile("smoke").model, **kw)


def _batch(cfg: msst.MSSTConfig, n: int = 2, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    S = cfg.crop_size
    x = torch.rand(n, 3, S, S, generator=g)
    t = {"regions": torch.randint(0, 3, (n, S, S), generator=g), "occlusion": torch.rand(n, generator=g),
         "occlusion_valid": torch.tensor([True] + [False] * (n - 1)),
         "depth": torch.rand(n, 1, S, S, generator=g), "depth_valid": torch.rand(n, 1, S, S, generator=g) > 0.3}
    return x, t


@pytest.mark.parametrize("fft_aux,depth_aux", [(False, False), (True, False), (False, True), (True, True)])
def test_table4_ablations_build_train_and_predict(fft_aux, depth_aux):
    """Seed 001 Table 4's rows: each flag adds its decoder and its loss, nothing else changes."""
    cfg = _smoke(fft_aux=fft_aux, depth_aux=depth_aux)
    x, t = _batch(cfg)

    def step():
        torch.manual_seed(0)
        m = get_model("msst").build(cfg).train()
        losses = m(x, t)
        sum(losses.values()).backward()
        return m, losses, [p.grad.clone() for p in m.parameters() if p.grad is not None]

    m, losses, grads = step()
    assert set(losses) == {"seg", "occlusion"} | ({"fft"} if fft_aux else set()) | ({"depth"} if depth_aux else set())
    assert all(torch.isfinite(v) for v in losses.values()) and all(torch.isfinite(g).all() for g in grads)
    assert (m.fft_head is not None) == fft_aux and (m.depth_head is not None) == depth_aux
    _, losses2, grads2 = step()
    assert all(torch.equal(losses[k], losses2[k]) for k in losses)
    assert all(torch.equal(a, b) for a, b in zip(grads, grads2))
    m.eval()
    with torch.no_grad():
        out = m(x)
    assert out["probs"].shape == (2, 3, cfg.crop_size, cfg.crop_size)
    assert torch.allclose(out["probs"].sum(1), torch.ones(2, cfg.crop_size, cfg.crop_size), atol=1e-5)
    assert ((out["occlusion"] >= 0) & (out["occlusion"] <= 1)).all()
    # The auxiliary decoders are training-only: the same weights predict alike without them.
    base = get_model("msst").build(_smoke())
    assert count_parameters(m) <= count_parameters(base)


def test_paper_profile_is_torchvision_swin_t():
    import torchvision

    cfg = get_model("msst").profile("paper").model
    m = get_model("msst").build(cfg)
    ref = torchvision.models.swin_t(weights=None).features.state_dict()
    own = m.features.state_dict()
    # Same tensor names and shapes, so a local swin_t ImageNet state dict loads as it is (--init-weights).
    assert {k: v.shape for k, v in own.items()} == {k: v.shape for k, v in ref.items()}
    assert cfg.crop_size == 224


def test_fft_target_matches_numpy():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (20, 24, 3)).astype(np.uint8)
    x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
    gray = msst.grayscale(x)
    ref_gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64) / 255.0
    assert np.abs(gray[0, 0].numpy() - ref_gray).max() < 1.0 / 255.0 + 1e-6  # OpenCV rounds to uint8
    g = gray[0, 0].double().numpy()
    s = np.fft.fftshift(np.log(1.0 + np.abs(np.fft.fft2(g))))
    ref = (s - s.min()) / (s.max() - s.min())
    assert np.allclose(msst.fft_spectrum(gray)[0, 0].numpy(), ref, atol=1e-4)


def test_fft_of_a_constant_image_is_all_at_the_centre():
    x = torch.full((1, 1, 16, 10), 0.6)
    spec = msst.fft_spectrum(x)[0, 0]
    assert spec[8, 5] == pytest.approx(1.0)
    rest = spec.clone()
    rest[8, 5] = 0.0
    assert rest.abs().max() < 1e-5
    assert msst.fft_spectrum(torch.zeros(1, 1, 8, 8)).abs().max() == 0.0


def test_crop_target_is_this_parcels_regions(toy_dataset):
    """Pasted back with the inverse crop map, each crop's target covers its own parcel's pixels and
    carries their region labels; other parcels in the window are background."""
    ds = msst.RegionCropDataset(toy_dataset, "train", modality="rgbd", crop_size=64)
    data = io.Dataset(toy_dataset)
    assert len(ds) == sum(p.area > 0 for s in data.scenes("train") for p in s.parcels)
    for i in range(len(ds)):
        _, t = ds[i]
        ref = ds.items[i]
        scene = data.scene(ds.ids[ref.scene_index])
        a = data.arrays(scene)
        own = np.where(a.instances == ref.instance_id, a.regions, 0)
        M = t["crop_matrix"].numpy()
        back = crops.paste_back(t["regions"].numpy().astype(np.uint8), M, own.shape)
        win = crops.window_xyxy(M, 64)
        rr, cc = np.mgrid[0:own.shape[0], 0:own.shape[1]]
        inside = (cc >= win[0] + 1) & (cc < win[2] - 1) & (rr >= win[1] + 1) & (rr < win[3] - 1)
        # Resampling moves label edges by up to about a pixel of the coarser grid.
        agree = (back == own)[inside].mean()
        assert agree > 0.97, (i, agree)
        assert set(np.unique(t["regions"].numpy())) <= {0, 1, 2}
        assert t["depth"].shape == (1, 64, 64) and 0.0 <= float(t["depth"].min()) <= float(t["depth"].max()) <= 1.0
        assert bool(t["depth_valid"].any())


def test_jittered_crops_are_seeded_per_epoch(toy_dataset):
    ds = msst.RegionCropDataset(toy_dataset, "train", crop_size=64, jitter=crops.Jitter(), train=True, seed=3)
    a = ds[0][1]["crop_matrix"]
    assert torch.equal(a, ds[0][1]["crop_matrix"])
    ds.set_epoch(1)
    assert not torch.equal(a, ds[0][1]["crop_matrix"])


def test_paste_never_overwrites_with_background_and_the_more_confident_crop_wins():
    S = 8
    M = np.array([[1.0, 0, 0], [0, 1.0, 0]])  # crop == image window [0, 8) x [0, 8)
    first = np.zeros((3, S, S), np.float32)
    first[0] = 1.0
    first[:, 2:6, 2:6] = np.array([0.0, 0.9, 0.1], np.float32)[:, None, None]  # pickable, confident
    second = np.zeros((3, S, S), np.float32)
    second[0] = 1.0  # background everywhere ...
    second[:, 4:8, 4:8] = np.array([0.0, 0.3, 0.7], np.float32)[:, None, None]  # ... but unpickable here
    regions, own = msst.paste_regions(np.stack([first, second]), [M, M], [1.0, 1.0], (S, S))
    assert (regions[2:6, 2:6] == 1).all()  # crop 2's background did not erase crop 1
    assert regions[5, 5] == 1  # 0.9 beats 0.7 where both claim it
    assert regions[6, 6] == 2 and regions[0, 0] == 0
    assert own[1][5, 5] == 2 and own[0][6, 6] == 0
    # A low detection score lowers a crop's claim: 0.9 * 0.5 < 0.7.
    regions, _ = msst.paste_regions(np.stack([first, second]), [M, M], [0.5, 1.0], (S, S))
    assert regions[5, 5] == 2


def test_ground_truth_crops_paste_back_to_the_regions_map(toy_dataset):
    """One-hot crops of the true per-parcel targets pasted back rebuild the dataset's regions map."""
    ds = msst.RegionCropDataset(toy_dataset, "val", crop_size=96)
    data = io.Dataset(toy_dataset)
    scene = data.scene(ds.ids[0])
    a = data.arrays(scene)
    probs, mats = [], []
    for i in range(len(ds)):
        _, t = ds[i]
        probs.append(np.eye(3, dtype=np.float32)[t["regions"].numpy()].transpose(2, 0, 1))
        mats.append(t["crop_matrix"].numpy())
    regions, _ = msst.paste_regions(np.stack(probs), mats, [1.0] * len(mats), a.regions.shape)
    m = EVALUATORS["regions"]([(a.regions, regions)])
    assert m["PA"] > 0.97 and m["MIoU"] > 0.8


def test_regions_evaluator_hand_computed():
    gt = np.array([[0, 1], [2, 2]])
    pred = np.array([[0, 1], [1, 2]])
    m = EVALUATORS["regions"]([(gt, pred)], [0.5, 1.0], [0.75, 1.0])
    assert m["PA"] == pytest.approx(0.75)
    assert m["IoU_background"] == 1.0 and m["IoU_pickable"] == pytest.approx(0.5)
    assert m["IoU_unpickable"] == pytest.approx(0.5) and m["MIoU"] == pytest.approx(2.0 / 3.0)
    assert m["PA_unpickable"] == pytest.approx(0.5) and m["occlusion_mae"] == pytest.approx(0.125)


@pytest.fixture(scope="module")
def tiny5(tmp_path_factory):
    out = tmp_path_factory.mktemp("msst") / "tiny5"
    assert main(["generate", "--out", str(out), "--scenes", "5", "--preset", "tiny", "--no-pick-labels"]) == 0
    return out


def test_overfits_four_scenes(tiny5, tmp_path):
    """On the 4 training scenes of a generated tiny set, MIoU closes more than half of its gap to 1."""
    entry, cfg, tc = trainer.resolve("msst", "smoke", epochs=30)
    cfg = dataclasses.replace(cfg, jitter_shift=0.0, jitter_scale=0.0)
    tc = dataclasses.replace(tc, hflip=0.0, brightness_contrast=0.0, batch_size=16, lr=3e-3, patience=None)
    ds = msst.RegionCropDataset(tiny5, "train", crop_size=cfg.crop_size)
    assert len(io.Dataset(tiny5).split("train")) == 4 and len(ds) >= 8
    score = EVALUATORS["regions"]
    torch.manual_seed(0)
    before = score(*msst.REGIONS_CROPS.val_outputs(entry.build(cfg), ds, "cpu", 16))["MIoU"]
    trainer.train(trainer.RunSpec("msst", "smoke", cfg, tc, 0, "cpu"), tiny5, tmp_path / "run", show_progress=False)
    _, _, model = trainer.load_run_model(tmp_path / "run")
    after = score(*msst.REGIONS_CROPS.val_outputs(model, ds, "cpu", 16))["MIoU"]
    assert after - before > 0.5 * (1.0 - before), (before, after)


def test_train_predict_regions_evaluate_through_the_cli(toy_dataset, tmp_path, capsys):
    import pandas as pd

    run, pred, regdir = tmp_path / "run", tmp_path / "pred.json", tmp_path / "regions"
    assert main(["train", "msst", "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                 "--epochs", "2", "--threads", "1"]) == 0
    csv = pd.read_csv(run / "metrics.csv")
    assert {"loss_seg", "loss_occlusion", "loss_fft", "loss_depth", "val_MIoU", "val_PA",
            "val_occlusion_mae"} <= set(csv)
    assert main(["predict", str(run), "--data", str(toy_dataset), "--split", "val", "--out", str(pred),
                 "--regions", str(regdir)]) == 0
    data = io.Dataset(toy_dataset)
    image_ids = {sid: k + 1 for k, sid in enumerate(data.scene_ids)}
    val = data.split("val")
    results = json.loads(pred.read_text())
    visible = [p for s in val for p in data.scene(s).parcels if p.area > 0]
    assert len(results) == len(visible)
    assert {r["image_id"] for r in results} == {image_ids[s] for s in val}
    assert all(0.0 <= r["occlusion_degree"] <= 1.0 and r["score"] == 1.0 for r in results)
    for s in val:
        png = cv2.imread(str(regdir / f"{image_ids[s]}.png"), cv2.IMREAD_UNCHANGED)
        cam = data.scene(s).camera
        assert png.shape == (cam.height, cam.width) and png.dtype == np.uint8 and set(np.unique(png)) <= {0, 1, 2}
    capsys.readouterr()
    out_json = tmp_path / "metrics.json"
    assert main(["evaluate", "--data", str(toy_dataset), "--pred", str(pred), "--split", "val", "--regions",
                 str(regdir), "--ransac-grasp", "--out", str(out_json)]) == 0
    metrics = json.loads(out_json.read_text())
    # The trainer's validation (ground-truth boxes, best.pt's epoch) scores exactly as evaluate does.
    best = csv.loc[csv["val_MIoU"].idxmax()]
    assert metrics["MIoU"] == pytest.approx(best["val_MIoU"], abs=1e-9)
    assert metrics["occlusion_mae"] == pytest.approx(best["val_occlusion_mae"], abs=1e-5)
    assert "ransac_parcels" in metrics["counts"] or "ransac_*" in metrics["skipped"]
    # --detections: a detector's boxes (here the truth, as a results file) crop the same parcels.
    from parceldata.exporters.coco import build_coco
    from parceldata.testing import results_from_coco

    dets = tmp_path / "dets.json"
    dets.write_text(json.dumps(results_from_coco(build_coco(data, "val"))))
    assert main(["predict", str(run), "--data", str(toy_dataset), "--split", "val", "--out", str(tmp_path / "p2.json"),
                 "--regions", str(tmp_path / "r2"), "--detections", str(dets)]) == 0
    for s in val:
        a = cv2.imread(str(regdir / f"{image_ids[s]}.png"), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(str(tmp_path / "r2" / f"{image_ids[s]}.png"), cv2.IMREAD_UNCHANGED)
        assert (a == b).mean() > 0.999  # same boxes, score 0.9 instead of 1: the same winners
    # predict_image (the perception pipeline) gives the same map and one entry per detection.
    _, _, model = trainer.load_run_model(run)
    scene = data.scene(val[0])
    arr = data.arrays(scene)
    dets0 = msst._gt_boxes(scene)
    out = msst.REGIONS_CROPS.predict_image(model, arr.rgb, None, None, dets0)
    png = cv2.imread(str(regdir / f"{image_ids[val[0]]}.png"), cv2.IMREAD_UNCHANGED)
    assert (out["regions"] == png).mean() > 0.999  # batch 16 here, 4 in predict: float sums may differ
    assert len(out["per_detection"]) == len(dets0)
    for d in out["per_detection"]:
        assert d["region"].shape == arr.regions.shape and 0.0 <= d["occlusion_degree"] <= 1.0
        assert not ((d["region"] > 0) & (out["regions"] == 0)).any()  # a crop's claim is never erased


@pytest.mark.parametrize("h,w", [(3, 3), (7, 5), (2, 2), (14, 14)])
def test_static_adaptive_pool_matches_torch(h, w):
    x = torch.rand(2, 4, h, w, generator=torch.Generator().manual_seed(h * w))
    for s in (1, 2, 3, 6):
        assert torch.allclose(msst.adaptive_avg_pool(x, s), torch.nn.functional.adaptive_avg_pool2d(x, s), atol=1e-6)
