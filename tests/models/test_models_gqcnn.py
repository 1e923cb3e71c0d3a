"""gqcnn_suction (seed 002 §3.3): candidate geometry, aligned crops, the evaluator, overfitting, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from parceldata.eval.task_metrics import EVALUATORS, average_precision, grasp_rates, suction_metrics
from parceldata.models import gqcnn, trainer
from parceldata.models.registry import get_model

from parceldata import camera, crops, io, suction
from parceldata.cli import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")


K = camera.intrinsics(300.0, 300.0, 79.5, 59.5)
H, W = 120, 160


def plane_depth(normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(H, W) depth of the plane through ``point`` with ``normal`` seen through K (exact ray-plane)."""
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    r = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    return ((normal @ point) / (r @ normal)).astype(np.float32)


# ------------------------------------------------------------------------- geometry ---

def test_centre_candidates_lie_within_delta_of_the_box_centre():
    depth = np.full((H, W), 1.0, np.float32)
    bbox = (40.0, 30.0, 60.0, 40.0)  # centre (69.5, 49.5); delta = 0.5 * 40 / 2 = 10 px
    cfg = suction.CandidateConfig(grid=5, delta_frac=0.5)
    cands = suction.sample_candidates(depth, K, bbox, "box", cfg)
    assert cands[0].kind == "centre" and (cands[0].u, cands[0].v) == (70, 50)  # half up
    assert [c.kind for c in cands[1:]] == ["grid"] * 24  # the lattice's centre is the centre, kept once
    for c in cands:
        assert abs(c.u - 69.5) <= 10.5 and abs(c.v - 49.5) <= 10.5
    assert {c.u for c in cands} == {60, 65, 70, 75, 80} and {c.v for c in cands} == {40, 45, 50, 55, 60}
    for c in cands:  # a fronto-parallel plane: the normal faces the camera, depth is the plane's
        assert c.depth_m == pytest.approx(1.0, abs=1e-6)
        ray = -c.point_cam(K) / np.linalg.norm(c.point_cam(K))
        assert np.degrees(np.arccos(np.clip(np.dot(c.normal_cam, [0, 0, -1.0]), -1, 1))) < 0.1
        assert c.tilt_rad == pytest.approx(0.0, abs=2e-3) and np.dot(c.normal_cam, ray) > 0.9
    # A box gets no contour candidates; a soft parcel does, and a hole in the depth drops a candidate.
    assert not [c for c in cands if c.kind == "contour"]
    holed = depth.copy()
    holed[39:42, 59:62] = 0
    assert (60, 40) not in {(c.u, c.v) for c in suction.sample_candidates(holed, K, bbox, "box", cfg)}


def test_soft_parcels_get_candidates_along_their_contour_pointing_inwards():
    import cv2

    depth = np.full((H, W), 1.0, np.float32)
    region = np.zeros((H, W), bool)
    cv2.ellipse(region.view(np.uint8), (80, 60), (40, 25), 20.0, 0, 360, 1, -1)
    x, y, w, h = cv2.boundingRect(region.astype(np.uint8))
    cfg = suction.CandidateConfig(contour_points=12, contour_inset=1.0)
    inset = 0.015 * 300.0 / 1.0  # one cup radius in pixels at 1 m
    cands = suction.sample_candidates(depth, K, (x, y, w, h), "pouch", cfg, region=region)
    cont = [c for c in cands if c.kind == "contour"]
    assert len(cont) == 12
    # Distance of each pixel to the region's border, by brute force over the outside pixels.
    out_v, out_u = np.nonzero(~region)
    for c in cont:
        assert region[c.v, c.u]
        d = np.sqrt(((out_u - c.u) ** 2 + (out_v - c.v) ** 2).min())
        assert inset - 0.5 <= d <= inset + 2.0, (c, d)  # on the eroded region's contour
        # The crop's +y, (-sin, cos), points into the parcel: farther from the border 3 px that way.
        iy = (-math.sin(c.angle_rad), math.cos(c.angle_rad))
        pin = (round(c.u + 3 * iy[0]), round(c.v + 3 * iy[1]))
        pout = (round(c.u - 3 * iy[0]), round(c.v - 3 * iy[1]))
        assert region[pin[1], pin[0]]
        d_in = np.sqrt(((out_u - pin[0]) ** 2 + (out_v - pin[1]) ** 2).min())
        d_out = np.sqrt(((out_u - pout[0]) ** 2 + (out_v - pout[1]) ** 2).min()) if region[pout[1], pout[0]] else 0
        assert d_in > d_out
    # Spread round the ellipse: consecutive candidates are far apart (the perimeter is ~ 190 px).
    pts = np.array([(c.u, c.v) for c in cont], float)
    gaps = np.linalg.norm(np.roll(pts, -1, 0) - pts, axis=1)
    assert gaps.min() > 8


def test_region_from_depth_is_the_patch_under_the_box_centre():
    depth = np.full((H, W), 1.3, np.float32)
    depth[40:70, 50:100] = 1.0  # a box top 30 cm above the floor
    depth[55, 60] = 0  # a hole
    region = suction.region_from_depth(depth, (45.0, 35.0, 60.0, 40.0), 0.01)
    want = np.zeros((H, W), bool)
    want[40:70, 50:100] = True
    want[55, 60] = False
    # Pixels beside a depth step are edge pixels on both sides, so the patch loses its border ring.
    inner = np.zeros_like(want)
    inner[41:69, 51:99] = True
    assert not (region & ~want).any() and (region >= (inner & want)).all()


def test_crop_matrix_turns_and_centres():
    M = crops.centred_crop_matrix((50.0, 40.0), 20.0, 32, angle_rad=math.radians(30))
    c0 = 15.5
    assert crops.to_crop([[50.0, 40.0]], M)[0] == pytest.approx([c0, c0])
    d = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    assert crops.to_crop([np.array([50.0, 40.0]) + 10 * d], M)[0] == pytest.approx([c0 + 16.0, c0])  # +x
    perp = np.array([-d[1], d[0]])
    assert crops.to_crop([np.array([50.0, 40.0]) + 10 * perp], M)[0] == pytest.approx([c0, c0 + 16.0])  # +y
    assert crops.from_crop(crops.to_crop([[3.0, 7.0]], M), M)[0] == pytest.approx([3.0, 7.0])


def test_crop_follows_a_tilted_plane():
    """A plane tilted 30 degrees towards image direction 40 degrees: the candidate's normal is the
    plane's, its crop axis runs along 40 degrees, and in the crop the depth changes along x only."""
    t, phi = math.radians(30), math.radians(40)
    n = np.array([math.sin(t) * math.cos(phi), math.sin(t) * math.sin(phi), -math.cos(t)])
    depth = plane_depth(n, np.array([0.0, 0.0, 1.0]))
    cands = suction.sample_candidates(depth, K, (59.5, 39.5, 41.0, 41.0), "box", suction.CandidateConfig(grid=1))
    c = cands[0]
    assert (c.u, c.v) == (80, 60)
    assert np.degrees(np.arccos(np.clip(np.dot(c.normal_cam, n), -1, 1))) < 0.5
    assert math.degrees(c.tilt_rad) == pytest.approx(30.0, abs=0.5)
    assert math.degrees(c.angle_rad) == pytest.approx(40.0, abs=1.0)
    cfg = gqcnn.GQCNNConfig(crop_size=32, crop_window_m=0.08)
    crop = gqcnn.candidate_crop(depth, K, c, cfg)
    rel, ok = crop
    assert ok.all()
    # The candidate's depth is its 3 x 3 window's least (§3.3); the crop's centre holds the pixel's own.
    assert c.depth_m == pytest.approx(float(depth[59:62, 79:82].min()), abs=1e-6)
    assert rel[15:17, 15:17].mean() * cfg.depth_clip_m == pytest.approx(float(depth[60, 80]) - c.depth_m, abs=3e-4)
    cols = rel.mean(axis=0)
    assert (np.diff(cols) > 0).all()  # the surface recedes along +x (dz/dx = -n_x / n_z > 0)
    assert rel.std(axis=0).max() < 0.03 * (cols[-1] - cols[0])  # and stays level along y
    # Turning the crop by 90 degrees instead puts the slope along y.
    c90 = suction.Candidate(c.u, c.v, c.kind, c.angle_rad + math.pi / 2, c.depth_m, c.normal_cam, c.tilt_rad)
    rel90 = gqcnn.candidate_crop(depth, K, c90, cfg)[0]
    assert np.abs(rel90.mean(axis=1) - cols[::-1]).max() < 0.05


# ------------------------------------------------------------------------ evaluator ---

def test_average_precision_and_grasp_rates_by_hand():
    assert average_precision([0.9, 0.8, 0.7, 0.6], [1, 0, 1, 0]) == pytest.approx((1 + 2 / 3) / 2)
    # Tied scores are one threshold: (R 0.5, P 0.5) then (R 1, P 2/3).
    assert average_precision([0.9, 0.9, 0.1], [1, 0, 1]) == pytest.approx(0.5 * 0.5 + 0.5 * 2 / 3)
    assert average_precision([0.3, 0.2], [0, 0]) is None
    r = grasp_rates(scores=[0.1, 0.9, 0.3, 0.2, 0.8], labels=[0, 1, 0, 1, 0], groups=[0, 0, 0, 1, 1],
                    kinds=[0, 1, 1, 0, 2])
    assert r == {"grasp_rate": 0.5, "centre_grasp_rate": 0.5, "oracle_grasp_rate": 1.0, "parcels": 2}
    m = suction_metrics([0.1, 0.9, 0.3, 0.2, 0.8], [0, 1, 0, 1, 0], [0, 0, 0, 1, 1], [0, 1, 1, 0, 2])
    assert m["accuracy"] == pytest.approx(3 / 5) and m["positive_share"] == pytest.approx(0.4)
    assert EVALUATORS["suction"] is suction_metrics


def test_forward_backward_finite_and_deterministic():
    e = get_model("gqcnn_suction")
    assert e.task.name == "suction" and e.needs_depth
    cfg = e.profile("smoke").model
    g = torch.Generator().manual_seed(0)
    x = {"crop": torch.rand(6, 2, cfg.crop_size, cfg.crop_size, generator=g), "pose": torch.rand(6, 4, generator=g)}
    y = torch.tensor([0, 1, 1, 0, 1, 0])

    def step():
        torch.manual_seed(0)
        m = e.build(cfg).train()
        loss = m(x, y)["ce"]
        loss.backward()
        return m, loss, [p.grad.clone() for p in m.parameters()]

    m, loss, grads = step()
    _, loss2, grads2 = step()
    assert torch.isfinite(loss) and loss.item() == loss2.item()
    assert all(torch.isfinite(a).all() and torch.equal(a, b) for a, b in zip(grads, grads2))
    m.eval()
    with torch.no_grad():
        p = m(x)
    assert p.shape == (6,) and ((p >= 0) & (p <= 1)).all()


# ------------------------------------------------------------- generated data, CLI ---

@pytest.fixture(scope="module")
def scenes4(tmp_path_factory):
    """4 generated tiny scenes (3 train, 1 val), without their candidates file: the CLI test below makes
    it (it runs first), the overfit test reuses it."""
    out = tmp_path_factory.mktemp("gq") / "d4"
    assert main(["generate", "--out", str(out), "--scenes", "4", "--seed", "0", "--preset", "tiny",
                 "--no-pick-labels", "--workers", "1"]) == 0
    return out


def test_cli_train_predict_evaluate_on_a_fresh_dataset(scenes4, tmp_path, capsys):
    data = scenes4
    cfg = get_model("gqcnn_suction").profile("smoke").model
    path = suction.candidates_path(data, cfg.candidates())
    path.unlink(missing_ok=True)  # a fresh dataset (when the overfit test ran first, with -k)
    run = tmp_path / "run"
    assert main(["train", "gqcnn_suction", "--data", str(data), "--out", str(run), "--profile", "smoke",
                 "--epochs", "1", "--threads", "1"]) == 0
    assert path.is_file() and path.parent.name == "derived"
    err = capsys.readouterr().err
    assert "labelled now" in err
    header, rows = suction.read_candidates_file(path)
    assert header["counts"]["candidates"] == sum(len(v) for v in rows.values()) > 0
    # The dataset still validates with the derived folder in it.
    assert main(["validate", str(data)]) == 0
    pred = tmp_path / "pred.json"
    assert main(["predict", str(run), "--data", str(data), "--split", "val", "--out", str(pred)]) == 0
    results = json.loads(pred.read_text())
    scene = io.Dataset(data).scene(io.Dataset(data).split("val")[0])
    visible = [p for p in scene.parcels if p.area > 0]
    assert len(results) == len(visible)
    labelled = {(c.instance_id, c.candidate.u, c.candidate.v) for c in rows[scene.scene_id]}
    for r, p in zip(results, visible):
        assert r["bbox"] == list(p.bbox) and r["score"] == 1.0
        u, v = r["grasp"]["point_px"]
        assert (p.instance_id, int(u), int(v)) in labelled  # the best of the labelled candidates
    # A detector's boxes without masks: the soft parcels' contour comes from the depth.
    dets = tmp_path / "dets.json"
    dets.write_text(json.dumps([{k: r[k] for k in ("image_id", "category_id", "bbox")} | {"score": 0.9}
                                for r in results]))
    pred2 = tmp_path / "pred2.json"
    assert main(["predict", str(run), "--data", str(data), "--split", "val", "--detections", str(dets),
                 "--out", str(pred2)]) == 0
    res2 = json.loads(pred2.read_text())
    assert len(res2) == len(results) and all(r["score"] == pytest.approx(0.9) for r in res2)
    capsys.readouterr()
    assert main(["evaluate", "--data", str(data), "--pred", str(pred), "--split", "val"]) == 0
    assert "grasp_point_mae_px" in capsys.readouterr().out
    # predict_image: one entry per detection with the suction point and quality.
    entry, mcfg, model = trainer.load_run_model(run)
    depth = camera.depth_png_to_metres(io.Dataset(data).arrays(scene, need=("depth",)).depth)
    out = entry.task.predict_image(model, None, depth, np.asarray(scene.camera.K), json.loads(dets.read_text()))
    assert len(out["per_detection"]) == len(results)
    for d in out["per_detection"]:
        assert d["suction_px"].shape == (2,) and 0.0 <= d["suction_quality"] <= 1.0


def test_overfit_four_scenes(scenes4):
    """Training on the 3 train scenes' candidates closes more than half the gap to perfect accuracy,
    counted from the better of the untrained net and always answering the majority label."""
    from parceldata.synth.suction_candidates import ensure_candidates

    data = scenes4
    base = get_model("gqcnn_suction").profile("smoke").model
    ensure_candidates(data, base.candidates())  # made by the CLI test when it ran first
    cfg = gqcnn.GQCNNConfig(**{**base.__dict__, "width": 8, "fc": 32, "pose_fc": 8})
    ds = gqcnn.SuctionCandidateDataset(data, "train", cfg)
    assert len(ds) > 100 and 0 < ds.labels.mean() < 1
    torch.manual_seed(0)
    model = get_model("gqcnn_suction").build(cfg)
    before = suction_metrics(*gqcnn._val_outputs(model.eval(), ds, "cpu", 256))
    opt = torch.optim.AdamW(model.parameters(), lr=5e-3, weight_decay=0.0)
    model.train()
    for epoch in range(15):
        ds.set_epoch(epoch)
        loader = torch.utils.data.DataLoader(ds, batch_size=16, shuffle=True, collate_fn=gqcnn._collate,
                                             generator=torch.Generator().manual_seed(epoch))
        for x, y in loader:
            loss = model(x, y)["ce"]
            opt.zero_grad()
            loss.backward()
            opt.step()
    after = suction_metrics(*gqcnn._val_outputs(model.eval(), ds, "cpu", 256))
    ref = max(before["accuracy"], 1.0 - before["positive_share"], before["positive_share"])
    assert after["accuracy"] - ref > 0.5 * (1.0 - ref), (before, after)
    assert after["AP"] > before["AP"] + 0.3
