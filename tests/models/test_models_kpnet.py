"""vsmt_kpnet (seed 000 §2.3): the four structures of Table 5, the losses of eqs. 5-10 against
hand-computed values (vertical and flipped edges included), an overfit, and train -> predict ->
evaluate through the CLI."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from parceldata.models import kpnet, trainer
from parceldata.models.registry import get_model

from parceldata import crops, io, labels
from parceldata.cli import main
from parceldata.errors import ConfigError

ENTRY = get_model("vsmt_kpnet")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cfg(structure: str, **kw) -> kpnet.KpNetConfig:
    return dataclasses.replace(ENTRY.profile("smoke").model, structure=structure, **kw)


# ------------------------------------------------------------------------------- structures ---

@pytest.mark.parametrize("structure", kpnet.STRUCTURES)
def test_each_structure_builds_trains_and_predicts(structure):
    cfg = _cfg(structure)
    s = cfg.input_size
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, 3, s, s, generator=g)
    t = {"keypoints": torch.tensor([[[8.0, 9.0], [22.0, 10.0], [23.0, 21.0], [9.0, 20.0]]]).repeat(3, 1, 1),
         "euler_deg": torch.tensor([[5.0, -10.0, 20.0]]).repeat(3, 1)}

    def step():
        torch.manual_seed(0)
        m = ENTRY.build(cfg).train()
        losses = m(x, t)
        sum(losses.values()).backward()
        return m, losses, [p.grad.clone() for p in m.parameters() if p.grad is not None]

    m, losses, grads = step()
    multi, cascaded = structure.endswith("multi"), structure.startswith("cascaded")
    expect = {"position"} | ({"pose"} if multi else set())
    if cascaded:
        expect |= {k + "_s1" for k in expect}
    assert set(losses) == expect
    assert all(torch.isfinite(v) for v in losses.values()) and grads and all(torch.isfinite(gr).all() for gr in grads)
    _, losses2, grads2 = step()  # seeded: the same losses and gradients
    assert all(losses[k].item() == losses2[k].item() for k in losses)
    assert all(torch.equal(a, b) for a, b in zip(grads, grads2))
    assert (m.stage2 is not None) == cascaded and m.multi_task == multi
    m.eval()
    with torch.no_grad():
        out = m(x)
    assert out["keypoints"].shape == (3, 4, 2) and torch.isfinite(out["keypoints"]).all()
    assert (out["euler_deg"] is not None) == multi
    if multi:
        assert out["euler_deg"].shape == (3, 3)
    # A fresh stage 1 starts at the canonical rectangle, and a fresh cascade's correction is ~0.
    assert torch.allclose(out["keypoints"], kpnet._CANONICAL * s - 0.5, atol=0.5)


def test_unknown_structure_and_bad_backbone_width_are_refused():
    with pytest.raises(ConfigError, match="structure.*e2e_multi"):
        ENTRY.build(_cfg("e2e"))
    with pytest.raises(ConfigError, match="width"):
        ENTRY.build(dataclasses.replace(ENTRY.profile("paper").model, width=0.5))


def test_torchvision_backbones_build():
    for backbone, width in (("resnet18", 1.0), ("mobilenet_v3_small", 0.5)):
        m = ENTRY.build(_cfg("cascaded_multi", backbone=backbone, width=width, input_size=64)).eval()
        with torch.no_grad():
            out = m(torch.rand(1, 3, 64, 64))
        assert out["keypoints"].shape == (1, 4, 2) and out["euler_deg"].shape == (1, 3)


def test_recrop_takes_the_window_it_is_given():
    # A window of side 0.5 centred at (0.25, 0.75) of an 8 x 8 ramp is its lower-left quarter, resampled.
    u = torch.arange(8.0).view(1, 1, 1, 8).expand(1, 1, 8, 8)
    out = kpnet.recrop(u, torch.tensor([[0.25, 0.75]]), torch.tensor([0.5]))
    # Output pixel centre j sits at input u = (j + 0.5) / 8 * 4 - 0.5, bilinear on a ramp = u itself.
    expect = (torch.arange(8.0) + 0.5) / 2 - 0.5
    assert torch.allclose(out[0, 0, 3, 1:], expect[1:], atol=1e-5)
    centre, side = kpnet.refine_window(torch.tensor([[[0.4, 0.4], [0.6, 0.4], [0.6, 0.5], [0.4, 0.5]]]), 0.25)
    assert torch.allclose(centre, torch.tensor([[0.5, 0.45]])) and torch.allclose(side, torch.tensor([0.3]))


# ----------------------------------------------------------------------- losses, eqs. 5-10 ---

def _kp(*pts):
    return torch.tensor([pts], dtype=torch.float64)


def test_slope_and_parallel_losses_by_hand():
    gt = _kp((0, 0), (2, 1), (2, 3), (0, 2))  # P1->P2 slope 1/2, P4->P3 slope 1/2
    pred = _kp((0, 0), (1, 1), (2, 3), (0, 2))  # P1->P2 slope 1
    assert kpnet.slope_loss(pred, gt).item() == pytest.approx(0.5)  # |1/2 - 1|
    assert kpnet.parallel_loss(pred).item() == pytest.approx(0.5)  # |1 - 1/2|
    assert kpnet.slope_loss(gt, gt).item() == 0.0 and kpnet.parallel_loss(gt).item() == 0.0
    # The labels' slope (parceldata.labels.slope) is what a label edge gives here: no bound applies.
    for a, b in ((gt[0, 0], gt[0, 1]), (gt[0, 3], gt[0, 2])):
        assert kpnet.bounded_slope(a, b).item() == pytest.approx(labels.slope(a.numpy(), b.numpy()))


def test_vertical_and_flipped_predicted_edges_give_finite_losses():
    gt = _kp((0, 0), (2, 1), (2, 3), (0, 2))
    vertical = _kp((0, 0), (0, 3), (2, 3), (0, 2))  # du = 0, dv = 3: labels.slope is +inf there
    assert labels.slope(np.zeros(2), np.array([0.0, 3.0])) == math.inf
    assert kpnet.bounded_slope(vertical[:, 0], vertical[:, 1]).item() == 4.0  # s_max
    assert kpnet.slope_loss(vertical, gt).item() == pytest.approx(3.5)  # |1/2 - 4|
    assert kpnet.parallel_loss(vertical).item() == pytest.approx(3.5)  # |4 - 1/2|
    flipped = _kp((0, 0), (-1, -2), (2, 3), (0, 2))  # P2 left of P1 (du < 0), rising: reads as -s_max
    assert kpnet.slope_loss(flipped, gt).item() == pytest.approx(4.5)  # |1/2 - (-4)|
    p4p3_vertical = _kp((0, 0), (2, 1), (1, 0), (1, 2))  # P4 -> P3 straight up: -s_max
    assert kpnet.parallel_loss(p4p3_vertical).item() == pytest.approx(4.5)  # |1/2 - (-4)|
    flat = _kp((0, 0), (0, 0), (2, 3), (0, 2))  # P1 = P2: du = dv = 0 reads as slope 0
    assert kpnet.slope_loss(flat, gt).item() == pytest.approx(0.5)
    # Bounded with custom limits: dv / max(du, eps) before the clamp.
    assert kpnet.bounded_slope(torch.tensor([0.0, 0.0]), torch.tensor([0.0, 0.002]), eps=1e-3, s_max=4.0).item() \
        == pytest.approx(2.0)
    for pred in (vertical, flipped, p4p3_vertical, flat):
        p = pred.clone().requires_grad_(True)
        loss = kpnet.position_loss(p, gt, lambda_l=0.1) + kpnet.parallel_loss(p).sum()
        loss.backward()
        assert torch.isfinite(loss) and torch.isfinite(p.grad).all()


def test_position_and_pose_losses_by_hand():
    gt = _kp((0, 0), (2, 1), (2, 3), (0, 2))
    pred = _kp((0, 0), (1, 1), (2, 3), (0, 2))  # only P2 moves, by 1: L = (0, 1, 0, 0)
    lam = 0.2
    want = math.sqrt((0 + 1 + 0 + 0) / 4 + lam * (0.5 ** 2 + 0.5 ** 2))  # eq. 7 with eqs. 8-10
    assert kpnet.position_loss(pred, gt, lambda_l=lam).item() == pytest.approx(want, abs=1e-5)
    assert kpnet.position_loss(gt, gt, lambda_l=lam).item() == pytest.approx(0.0, abs=2e-3)  # the sqrt's 1e-12
    p = torch.tensor([[0.3, -0.4, 0.0]], dtype=torch.float64)
    assert kpnet.pose_loss(p, torch.zeros(1, 3, dtype=torch.float64)).item() == pytest.approx(
        math.sqrt((0.09 + 0.16) / 3))  # eq. 6
    wrap = torch.deg2rad(torch.tensor([[179.0, 0.0, 0.0]], dtype=torch.float64))
    assert kpnet.pose_loss(wrap, -wrap).item() == pytest.approx(math.radians(2.0) / math.sqrt(3))
    both = kpnet.kpnet_loss(pred, gt, p, torch.zeros(1, 3, dtype=torch.float64), lambda_l=lam)
    assert set(both) == {"position", "pose"}
    assert set(kpnet.kpnet_loss(pred, gt, None, None, lambda_l=lam)) == {"position"}


# ----------------------------------------------------------------------- eq. 11 and metrics ---

def test_keypoint_normal_matches_eval_eq11(toy_dataset):
    from parceldata.eval.grasp import grasp_pose_from_keypoints

    from parceldata import camera

    ds = io.Dataset(toy_dataset)
    scene = ds.scene(ds.scene_ids[0])
    depth = camera.depth_png_to_metres(ds.arrays(scene).depth_clean)
    K = np.asarray(scene.camera.K)
    n_checked = n_seen = 0
    for p in scene.parcels:
        if p.keypoints is None or p.area == 0:
            continue
        kp = np.array([(k.u, k.v) for k in p.keypoints])
        try:
            ref = grasp_pose_from_keypoints(kp, depth, K).normal_cam
        except ValueError:
            assert kpnet.keypoint_normal_cam(kp, depth, K) is None
            continue
        got = kpnet.keypoint_normal_cam(kp, depth, K)
        assert np.allclose(got, ref, atol=1e-9)
        n_checked += 1
        if all(k.visibility == 2 for k in p.keypoints[:3]):  # P1..P3 on the face: the depth is the face's
            assert np.degrees(np.arccos(np.clip(got @ np.asarray(p.grasp.normal_cam), -1, 1))) < 2.0
            n_seen += 1
    assert n_checked >= 2 and n_seen >= 1


def test_keypoint_metrics_against_hand_cases():
    from parceldata.eval.task_metrics import EVALUATORS, points_in_masks, points_in_quads

    from parceldata import masks

    quad = np.array([[[10.0, 10.0], [20.0, 10.0], [20.0, 20.0], [10.0, 20.0]]])
    assert points_in_quads(np.array([[15.0, 15.0]]), quad).tolist() == [True]
    assert points_in_quads(np.array([[20.0, 15.0]]), quad).tolist() == [True]  # the boundary counts
    assert points_in_quads(np.array([[21.0, 15.0]]), quad).tolist() == [False]
    assert points_in_quads(np.array([[np.nan, 15.0]]), quad).tolist() == [False]
    face = np.zeros((30, 40), bool)
    face[5:25, 5:25] = True  # pixels (r, c) 5..24: centres at u, v in 5..24
    rle = masks.encode(face)
    assert points_in_masks(np.array([[24.4, 5.0], [24.6, 5.0], [-3.0, 5.0]]), [rle, rle, rle]).tolist() == \
        [True, False, False]
    gt = np.concatenate([quad, quad + 2.0])
    pred = gt.copy()
    pred[1] += 6.0  # the second prediction's crossing (23, 23) lies outside its rectangle, on its face
    out = {"keypoints": pred, "gt_keypoints": gt, "visibility": np.full((2, 4), 2),
           "gt_sorting_px": np.array([[15.0, 15.0], [17.0, 17.0]]), "face_complete": [rle, rle],
           "face_visible": [rle, masks.encode(np.zeros((30, 40), bool))],
           "euler_deg": np.array([[10.0, 0.0, 170.0], [0.0, 0.0, 0.0]]),
           "gt_euler_deg": np.array([[10.0, 0.0, -170.0], [0.0, 0.0, 0.0]]),
           "gt_normal_cam": np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])}
    m = EVALUATORS["keypoints"](out)
    assert m["accuracy"] == 0.5 and m["accuracy_face"] == 1.0 and m["accuracy_visible"] == 0.5
    diag = math.hypot(20, 20)  # the face's box is 20 x 20 px
    assert m["NME"] == pytest.approx((0 + math.hypot(6, 6) / diag) / 2)
    assert m["position_mae_px"] == pytest.approx(math.hypot(6, 6) / 2)
    assert m["euler_mae_deg"] == pytest.approx(20.0 / 6)  # 170 vs -170 is 20 degrees, wrapped
    # theta turns about z only, so the normals stay -z for both: alpha 10 deg tilts the first one.
    assert m["pose_normal_mae_deg"] == pytest.approx(10.0 / 2, abs=1e-6)


# ------------------------------------------------------------------------- overfit and CLI ---

def _crop_error_px(model, ds) -> float:
    payload = kpnet.KEYPOINTS_TASK.val_outputs(model, ds, "cpu", 16)[0]
    return float(np.linalg.norm(payload["keypoints"] - payload["gt_keypoints"], axis=2).mean())


def test_overfits_four_scenes(tmp_path):
    """120 AdamW steps on the jittered crops of 3 training scenes (12 parcels) more than halve the
    keypoint error of the unjittered crops (the trainer itself is tested with the CLI below)."""
    from parceldata.testing import make_toy_dataset

    data = make_toy_dataset(tmp_path / "toy4", n_scenes=4, seed=1)
    cfg = _cfg("e2e_multi", input_size=32, width=0.5, hidden=64)
    task = kpnet.KEYPOINTS_TASK
    kw = dict(model_config=cfg, modality="rgb", seed=0, augment=None)
    train, plain = task.dataset(data, "train", train=True, **kw), task.dataset(data, "train", train=False, **kw)
    assert len(plain) >= 8
    torch.manual_seed(0)
    model = ENTRY.build(cfg)
    before = _crop_error_px(model, plain)
    steps, lr = 120, 3e-3
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps)
    model.train()
    for step in range(steps):
        train.set_epoch(step)  # a new jitter every step
        x, t = task.collate([train[i] for i in range(len(train))])
        loss = sum(model(x, t).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    after = _crop_error_px(model, plain)
    assert after < 0.5 * before, (before, after)


def test_train_predict_evaluate_through_the_cli(toy_dataset, tmp_path, capsys):
    run, pred = tmp_path / "run", tmp_path / "pred.json"
    assert main(["train", "vsmt_kpnet", "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                 "--epochs", "2", "--threads", "1"]) == 0
    import pandas as pd
    import yaml

    csv = pd.read_csv(run / "metrics.csv")
    assert {"loss_position", "loss_pose", "val_accuracy", "val_NME", "val_euler_mae_deg"} <= set(csv)
    rec = yaml.safe_load((run / "run.yaml").read_text())
    assert rec["model"]["config"]["structure"] == "e2e_multi" and rec["train"]["metric"] == "accuracy"
    assert main(["predict", str(run), "--data", str(toy_dataset), "--split", "val", "--out", str(pred)]) == 0
    results = json.loads(pred.read_text())
    ds = io.Dataset(toy_dataset)
    scene = ds.scene(ds.split("val")[0])
    visible = [p for p in scene.parcels if p.area > 0]
    assert len(results) == len(visible)  # one entry per ground-truth box without --detections
    for r in results:
        kp = np.reshape(r["keypoints"], (4, 3))
        assert set(kp[:, 2]) <= {0, 2}
        assert np.allclose(r["sorting_position_px"], labels.diagonal_intersection(kp[:, :2]), atol=2e-3)
        assert r["grasp"]["point_px"] == r["sorting_position_px"]
        assert np.linalg.norm(r["grasp"]["normal_cam"]) == pytest.approx(1.0, abs=1e-5)  # eq. 11 with depth
    capsys.readouterr()
    assert main(["evaluate", "--data", str(toy_dataset), "--pred", str(pred), "--split", "val"]) == 0
    out = capsys.readouterr().out
    for key in ("NME", "position_mae_px", "pose_mae_deg"):
        assert key in out
    # Detections in: the crops follow the given boxes (here the truth shifted by 2 px), in their order.
    dets = [{"image_id": r["image_id"], "category_id": r["category_id"], "score": 0.7,
             "bbox": [r["bbox"][0] + 2.0, *r["bbox"][1:]]} for r in results]
    det_file, pred2 = tmp_path / "det.json", tmp_path / "pred2.json"
    det_file.write_text(json.dumps(dets))
    assert main(["predict", str(run), "--data", str(toy_dataset), "--split", "val", "--detections", str(det_file),
                 "--out", str(pred2)]) == 0
    res2 = json.loads(pred2.read_text())
    assert [r["bbox"] for r in res2] == [d["bbox"] for d in dets] and all(r["score"] == 0.7 for r in res2)
    # predict_image gives the same keypoints as predict for the same boxes.
    _, _, model = trainer.load_run_model(run)
    a = ds.arrays(scene)
    out_img = kpnet.KEYPOINTS_TASK.predict_image(model, a.rgb, None, scene.camera.K, dets)
    assert len(out_img["per_detection"]) == len(dets)
    for e, r in zip(out_img["per_detection"], res2):
        assert e["keypoints"].shape == (4, 2) and e["euler_deg"].shape == (3,)
        assert np.allclose(e["keypoints"], np.reshape(r["keypoints"], (4, 3))[:, :2], atol=2e-3)


def test_training_crops_are_jittered_and_prediction_crops_are_not(toy_dataset):
    cfg = ENTRY.profile("smoke").model
    kw = dict(model_config=cfg, modality="rgb", seed=0, augment=None)
    tr = kpnet.KEYPOINTS_TASK.dataset(toy_dataset, "train", train=True, **kw)
    ev = kpnet.KEYPOINTS_TASK.dataset(toy_dataset, "train", train=False, **kw)
    assert tr.jitter == crops.Jitter(cfg.jitter_shift, cfg.jitter_scale) and ev.jitter is None
    scene = ev.data.scene(ev.ids[ev.items[0].scene_index])
    p = next(q for q in scene.parcels if q.instance_id == ev.items[0].instance_id)
    assert np.allclose(ev[0][1]["crop_matrix"].numpy(), crops.crop_matrix(p.bbox, cfg.input_size, margin=cfg.margin))
    assert not np.allclose(tr[0][1]["crop_matrix"].numpy(), ev[0][1]["crop_matrix"].numpy())


@pytest.mark.parametrize("structure", ["e2e_multi", "cascaded_single"])
def test_onnx_export_matches_torch(structure, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    from parceldata.models.export import export_onnx

    torch.manual_seed(0)
    model = ENTRY.build(_cfg(structure)).eval()
    module, example = export_onnx(model, tmp_path / "m.onnx")
    got = ort.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"]).run(
        None, {"image": example.numpy()})
    with torch.no_grad():
        ref = module(example)
    ref = [ref] if isinstance(ref, torch.Tensor) else list(ref)
    assert len(got) == len(ref) == (2 if structure.endswith("multi") else 1)
    for a, b in zip(got, ref):
        assert abs(a - b.numpy()).max() < 1e-4
