"""`parceldata evaluate` end to end on a generated dataset: perfect predictions score perfectly, and
bad input gets a clear error naming the entry."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from parceldata.eval import evaluate as ev

from parceldata import io
from parceldata.cli import main
from parceldata.exporters.coco import build_coco
from parceldata.testing import make_toy_dataset


@pytest.fixture(scope="module")
def toy(tmp_path_factory) -> tuple[Path, dict]:
    root = make_toy_dataset(tmp_path_factory.mktemp("toy") / "ds", n_scenes=3, seed=0, size=(160, 120))
    return root, build_coco(io.Dataset(root))


def write_json(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


def gt_regions(root: Path, gt: dict, out: Path) -> Path:
    out.mkdir(exist_ok=True)
    for img in gt["images"]:
        png = io.read_image(root / img["regions_file"], field="regions", kind="regions")
        io.write_png(out / f"{img['id']}.png", png)
    return out


def test_ground_truth_as_predictions_scores_perfectly(toy, tmp_path, capsys):
    root, gt = toy
    preds = ev.gt_as_predictions(gt)
    assert len(preds) >= 6 and all("grasp" in p and "keypoints" in p for p in preds)
    pred = write_json(tmp_path / "pred.json", preds)
    regions = gt_regions(root, gt, tmp_path / "regions")
    out = tmp_path / "metrics.json"
    assert (
        main(
            [
                "evaluate",
                "--data",
                str(root),
                "--pred",
                str(pred),
                "--regions",
                str(regions),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    m = json.loads(out.read_text())
    for k in ("AP", "AP50", "AP75", "AR100", "precision", "recall", "F1", "PA", "MIoU", "segm_AP"):
        assert m[k] == pytest.approx(1.0), k
    for k in ("NME", "position_mae_px", "position_mae_mm", "pose_mae_deg", "occlusion_mae"):
        assert m[k] == pytest.approx(0.0, abs=1e-9), k
    assert set(m["PA_per_class"]) == {"background", "pickable", "unpickable"}
    assert all(v == pytest.approx(1.0) for v in m["IoU_per_class"].values())
    assert 0.0 <= m["TOP1"] <= 1.0
    printed = capsys.readouterr().out
    assert "MIoU" in printed and "skipped" in printed  # ROC_AUC has no negatives: said why


def test_grasp_lifted_from_depth_without_point_cam(toy, tmp_path):
    root, gt = toy
    preds = ev.gt_as_predictions(gt)
    for p in preds:
        p["grasp"].pop("point_cam")
        od = p["occlusion_degree"]
        p["occlusion_degree"] = od - 0.1 if od >= 0.1 else od + 0.1  # every one off by exactly 0.1
    res = ev.evaluate_dataset(root, write_json(tmp_path / "p.json", preds))
    # lifted with the clean depth PNG (1 mm steps): sub-millimetre, not exactly 0
    assert res.metrics["grasp_point_mae_mm"] < 0.6
    assert res.metrics["position_mae_mm"] == pytest.approx(0.0, abs=1e-9)
    assert res.metrics["occlusion_mae"] == pytest.approx(0.1)


def test_shifted_predictions_give_the_expected_errors(toy, tmp_path):
    root, gt = toy
    preds = ev.gt_as_predictions(gt)
    for p in preds:
        p["grasp"]["point_px"] = [p["grasp"]["point_px"][0] + 3, p["grasp"]["point_px"][1] + 4]
    res = ev.evaluate_dataset(root, write_json(tmp_path / "p.json", preds))
    # labels v2: the grasp point (where the cup goes) and the sorting position are scored apart
    assert res.metrics["grasp_point_mae_px"] == pytest.approx(5.0)
    assert res.metrics["position_mae_px"] == pytest.approx(0.0)
    for p in preds:
        p["sorting_position_px"] = [p["sorting_position_px"][0] - 6, p["sorting_position_px"][1] + 8]
    res = ev.evaluate_dataset(root, write_json(tmp_path / "p.json", preds))
    assert res.metrics["position_mae_px"] == pytest.approx(10.0)
    # Without sorting_position_px the crossing of the predicted keypoints' diagonals stands in.
    for p in preds:
        del p["sorting_position_px"]
        kp = np.reshape(p["keypoints"], (-1, 3))
        kp[:, 0] += 2.0
        p["keypoints"] = kp.ravel().tolist()
    res = ev.evaluate_dataset(root, write_json(tmp_path / "p.json", preds))
    assert res.metrics["position_mae_px"] == pytest.approx(2.0)
    # In mm: on the true face plane. The toy camera looks straight down at level top faces, so a
    # 2 px shift is 2 * z / fx metres at the face's depth.
    scenes = io.Dataset(root)
    expect = []
    for a in gt["annotations"]:
        z = a["grasp"]["point_cam"][2]
        fx = next(i for i in gt["images"] if i["id"] == a["image_id"])["camera"]["K"][0][0]
        expect.append(2.0 * z / fx * 1000.0)
    assert scenes.manifest.format_version == 2
    assert res.metrics["position_mae_mm"] == pytest.approx(np.mean(expect), rel=1e-6)


def test_empty_predictions_score_zero(toy, tmp_path):
    root, _ = toy
    for content in ("[]", ""):
        res = ev.evaluate_dataset(
            root, write_json(tmp_path / "e.json", []) if content else _write(tmp_path / "e0.json", content)
        )
        assert res.metrics["AP"] == 0.0 and res.metrics["AR100"] == 0.0
        assert "NME" in res.skipped and "NME" not in res.metrics


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "mutate, field, words",
    [
        (lambda p: p.__setitem__("image_id", 999), "image_id", "unknown image id 999"),
        (lambda p: p.__setitem__("category_id", 42), "category_id", "unknown category 42"),
        (lambda p: p.__setitem__("bbox", [1.0, 2.0, 3.0]), "bbox", "4 numbers, got 3 values"),
        (lambda p: p.__setitem__("score", float("nan")), "score", "finite"),
        (
            lambda p: p["grasp"].__setitem__("normal_cam", [0.0, float("inf"), 1.0]),
            "grasp.normal_cam",
            "NaN or infinity",
        ),
        (lambda p: p.__setitem__("keypoints", [1.0] * 11), "keypoints", "12 numbers"),
        (lambda p: p.__setitem__("occlusion_degree", 1.5), "occlusion_degree", "[0, 1]"),
        (lambda p: p.__setitem__("extra", 1), "extra", "unknown field"),
    ],
)
def test_bad_predictions_name_the_entry(toy, tmp_path, capsys, mutate, field, words):
    root, gt = toy
    preds = ev.gt_as_predictions(gt)
    mutate(preds[2])
    pred = tmp_path / "bad.json"
    pred.write_text(json.dumps(preds))  # json writes NaN/Infinity literals, as careless writers do
    assert main(["evaluate", "--data", str(root), "--pred", str(pred)]) == 1
    err = capsys.readouterr().err
    assert "bad.json" in err and f"field '{field}'" in err and "prediction [2]" in err and words in err
    assert "Traceback" not in err


def test_bad_region_pngs(toy, tmp_path, capsys):
    root, gt = toy
    pred = write_json(tmp_path / "pred.json", ev.gt_as_predictions(gt))
    regions = gt_regions(root, gt, tmp_path / "regions")
    first = regions / f"{gt['images'][0]['id']}.png"
    good = first.read_bytes()
    io.write_png(first, np.zeros((60, 80), np.uint8))
    assert main(["evaluate", "--data", str(root), "--pred", str(pred), "--regions", str(regions)]) == 1
    assert "does not match" in capsys.readouterr().err
    io.write_png(first, np.full((120, 160), 7, np.uint8))
    assert main(["evaluate", "--data", str(root), "--regions", str(regions)]) == 1
    err = capsys.readouterr().err
    assert "values [7]" in err and first.name in err
    first.write_bytes(good)
    io.write_png(regions / "999.png", np.zeros((120, 160), np.uint8))
    assert main(["evaluate", "--data", str(root), "--regions", str(regions)]) == 1
    assert "999.png does not name a known image id" in capsys.readouterr().err


def test_pick_log_and_runs(toy, tmp_path):
    root, gt = toy
    log = {
        "rounds": [
            {
                "n_parcels": 2,
                "picks": [
                    {
                        "picked": 1,
                        "success": True,
                        "boxes_before": {"1": [0, 0, 10, 10], "2": [20, 0, 10, 10]},
                        "boxes_after": {"2": [20, 0, 10, 10]},
                    },
                    {"picked": 2, "success": True, "boxes_before": {"2": [20, 0, 10, 10]}, "boxes_after": {}},
                ],
            },
            {
                "n_parcels": 2,
                "picks": [
                    {
                        "picked": 1,
                        "success": False,
                        "boxes_before": {"1": [0, 0, 10, 10], "2": [20, 0, 10, 10]},
                        "boxes_after": {"1": [0, 0, 10, 10], "2": [25, 0, 10, 10]},
                    }
                ],
            },
        ]
    }
    res = ev.evaluate_dataset(root, picks_path=write_json(tmp_path / "log.json", log))
    assert res.metrics["stability_map"] == pytest.approx(0.5)  # picks with others: 1.0 and 0.0
    assert res.metrics["sorting_success_pick"] == pytest.approx(2 / 3)
    assert res.metrics["sorting_success_round"] == pytest.approx(0.5)
    # Several prediction files are runs: mean and sample std.
    p1 = ev.gt_as_predictions(gt)
    p2 = ev.gt_as_predictions(gt)
    for p in p2:
        p["sorting_position_px"] = [p["sorting_position_px"][0] + 2, p["sorting_position_px"][1]]
    out = tmp_path / "m.json"
    assert (
        main(
            [
                "evaluate",
                "--data",
                str(root),
                "--pred",
                str(write_json(tmp_path / "a.json", p1)),
                str(write_json(tmp_path / "b.json", p2)),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    m = json.loads(out.read_text())
    assert m["position_mae_px"] == pytest.approx(1.0) and m["position_mae_px_std"] == pytest.approx(2**0.5)


def test_rle_parser_agrees_with_pycocotools_and_refuses_corrupt_counts():
    from parceldata.eval import predictions
    from pycocotools import mask as mask_utils

    rng = np.random.default_rng(0)
    for _ in range(30):
        h, w = int(rng.integers(1, 90)), int(rng.integers(1, 90))
        m = rng.random((h, w)) < rng.uniform(0.05, 0.95)
        if rng.random() < 0.3:
            m[:] = rng.random() < 0.5  # empty and full masks too
        rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        runs = predictions.rle_run_lengths(rle["counts"].decode())
        assert int(runs.sum()) == h * w
        flat = np.repeat(np.arange(len(runs)) % 2, runs).astype(bool)  # column-major, starts with zeros
        np.testing.assert_array_equal(flat.reshape(w, h).T, m)
    with pytest.raises(ValueError):
        predictions.rle_run_lengths("ab~")
    with pytest.raises(ValueError):
        predictions.rle_run_lengths("0P")  # continuation bit on the last character


def test_corrupt_segmentation_is_refused(toy, tmp_path, capsys):
    root, gt = toy
    preds = ev.gt_as_predictions(gt)
    for counts, words in (("123", "sum to 6"), ("abc", "truncated")):  # runs 1, 2, 3 of a 160x120 image
        preds[1]["segmentation"] = {"size": preds[1]["segmentation"]["size"], "counts": counts}
        pred = write_json(tmp_path / "bad.json", preds)
        assert main(["evaluate", "--data", str(root), "--pred", str(pred)]) == 1
        err = capsys.readouterr().err
        assert "prediction [1]" in err and "segmentation.counts" in err and words in err


def test_ransac_grasp_from_true_regions_recovers_the_true_normals(toy, tmp_path):
    root, gt = toy
    regions = gt_regions(root, gt, tmp_path / "regions")
    a = ev.evaluate_dataset(root, regions_dir=regions, ransac_seed=0)
    b = ev.evaluate_dataset(root, regions_dir=regions, ransac_seed=0)
    assert a.metrics == b.metrics  # seeded
    n_grasps = sum(1 for x in gt["annotations"] if x["grasp"] and x["grasp"]["normal_cam"])
    assert a.counts["ransac_parcels"] + a.counts["ransac_no_pose"] == n_grasps
    assert a.counts["ransac_parcels"] >= n_grasps - 2
    # sensor depth has sigma = 2 mm noise and 1 % holes: the planes come back within a degree
    assert a.metrics["ransac_pose_mae_deg"] < 1.0
    # the inlier centre lies on the face, a few pixels from the labelled sorting position
    assert a.metrics["ransac_position_mae_px"] < 6.0


def test_split_evaluation_ignores_the_other_splits(toy, tmp_path):
    root, gt = toy
    preds = ev.gt_as_predictions(gt)
    regions = gt_regions(root, gt, tmp_path / "regions")
    res = ev.evaluate_dataset(root, write_json(tmp_path / "p.json", preds), regions_dir=regions, split="val")
    val_ids = {i["id"] for i in build_coco(io.Dataset(root), "val")["images"]}
    assert res.counts["images"] == len(val_ids) == 1
    assert res.counts["predictions_outside_split"] == sum(p["image_id"] not in val_ids for p in preds) > 0
    assert res.metrics["AP"] == pytest.approx(1.0) and res.counts["region_images"] == 1
