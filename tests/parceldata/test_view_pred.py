"""view --pred / --regions: predictions matched to the ground truth under pred/, with planted errors.

The predictions are the ground truth itself (an exact match: IoU 1, zero errors), except for a
planted miss (one parcel without a prediction), a planted false detection (a box on the empty
floor), and one prediction moved by known amounts, whose IoU, keypoint error and grasp angle have
closed forms: a w x h box shifted by dx along x has IoU (w - dx) / (w + dx).
"""

from __future__ import annotations

import json
import math
import warnings

import pytest

from parceldata import io, testing
from parceldata.cli import main
from parceldata.exporters.coco import build_coco

IMG = "/world/camera/image"
DX, KP_DU, TILT_DEG = 4.0, 3.0, 10.0


def rrd_columns(path, entity):
    """{column: [value per logged row]} of one entity, read back with rerun's Python API."""
    import rerun as rr

    out: dict[str, list] = {}
    for c in rr.chunk.RrdReader(path).stream():
        if c.entity_path == entity:
            b = c.to_record_batch()
            for n in b.schema.names:
                out.setdefault(n, []).extend(b.column(n).to_pylist())
    return out


@pytest.fixture(scope="module")
def pred_rrd(toy_dataset, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pred")
    res, missed, moved = testing.planted_predictions(toy_dataset, dx=DX, kp_du=KP_DU, tilt_deg=TILT_DEG)
    (tmp / "pred.json").write_text(json.dumps(res))
    rrd = tmp / "pred.rrd"
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        rc = main(["view", str(toy_dataset), "--pred", str(tmp / "pred.json"), "--rrd", str(rrd)])
    assert rc == 0
    return rrd, missed, moved, [x for x in w if "rerun" in str(x.filename) or "parceldata" in str(x.filename)]


def test_view_pred_rrd_verifies_and_shows_pred_entities(pred_rrd, rerun_cli):
    rrd, *_ = pred_rrd
    v = rerun_cli("rrd", "verify", str(rrd))
    assert v.returncode == 0, v.stderr
    out = rerun_cli("rrd", "print", str(rrd)).stdout
    for e in ("pred/boxes", "pred/missed", "pred/masks", "pred/keypoints/0", "pred/keypoint_errors",
              "pred/grasp_points", "/world/pred/grasps", "/world/pred/missed", "gt/boxes", "gt/pickable"):
        assert e in out, e
    for col in ("status", "iou", "keypoint_error_px", "grasp_angle_deg", "gt_instance_id"):
        assert col in out, col


def test_view_pred_marks_matched_missed_and_false(pred_rrd, toy_dataset):
    rrd, (miss_image, miss_id), moved, _ = pred_rrd
    ds = io.Dataset(toy_dataset)
    n_parcels = [sum(p.area > 0 for p in ds.scene(s).parcels) for s in ds.scene_ids]
    b = rrd_columns(rrd, f"{IMG}/pred/boxes")
    assert b["scene"] == list(range(len(ds.scene_ids)))
    # Scene 0: every parcel but the missed one is matched, plus one false detection; the rest are exact.
    for step, (status, gid, n) in enumerate(zip(b["status"], b["gt_instance_id"], n_parcels)):
        if step == miss_image - 1:
            assert sorted(status) == ["false positive"] + ["matched"] * (n - 1)
            assert sorted(g for g in gid if g > 0) == sorted(p.instance_id for p in ds.scene(ds.scene_ids[step])
                                                               .parcels if p.area > 0 and p.instance_id != miss_id)
        else:
            assert status == ["matched"] * n
    st, labels = b["status"][0], b["Boxes2D:labels"][0]
    assert labels[st.index("false positive")].startswith("FP 0.80")
    # The moved prediction: analytic IoU, keypoint error and grasp angle; the others exact.
    k = b["gt_instance_id"][0].index(moved["instance_id"])
    w = moved["bbox"][2]
    assert b["iou"][0][k] == pytest.approx((w - DX) / (w + DX), abs=1e-6)
    assert b["keypoint_error_px"][0][k] == pytest.approx(KP_DU, abs=1e-9)
    assert b["grasp_angle_deg"][0][k] == pytest.approx(TILT_DEG, abs=1e-6)
    assert math.isnan(b["mask_iou"][0][k])  # that prediction has no mask
    assert labels[k] == f"#{moved['instance_id']} IoU {(w - DX) / (w + DX):.2f}"
    exact = [j for j, s in enumerate(st) if s == "matched" and j != k]
    assert all(b["iou"][0][j] == pytest.approx(1.0) and b["mask_iou"][0][j] == pytest.approx(1.0) for j in exact)
    assert all(b["keypoint_error_px"][0][j] == pytest.approx(0.0, abs=1e-9) for j in exact)
    assert all(b["grasp_angle_deg"][0][j] == pytest.approx(0.0, abs=1e-6) for j in exact)
    m = rrd_columns(rrd, f"{IMG}/pred/missed")
    assert m["gt_instance_id"][0] == [miss_id] and m["status"][0] == ["missed"]
    assert m["Boxes2D:labels"][0] == [f"missed #{miss_id}"]
    # Scene 1 has no miss: the marker of scene 0 is cleared there (a flat clear, not a recursive one).
    assert sorted(m["scene"]) == [0, 1] and m["Clear:is_recursive"] == [[False]]


def test_view_pred_logs_no_deprecation_warnings(pred_rrd):
    *_, warned = pred_rrd
    assert not [str(w.message) for w in warned if issubclass(w.category, DeprecationWarning)]


def test_labels_short_by_default_long_on_request(toy_dataset, tmp_path):
    ds = io.Dataset(toy_dataset)
    scene = ds.scene(ds.scene_ids[0])
    shown = [p for p in scene.parcels if p.area > 0]
    for flag, want in (([], [f"#{p.instance_id}" for p in shown]),
                       (["--long-labels"], [f"{p.category} #{p.instance_id}" for p in shown])):
        rrd = tmp_path / f"l{len(flag)}.rrd"
        assert main(["view", str(toy_dataset), "--scene", scene.scene_id, "--rrd", str(rrd), *flag]) == 0
        b = rrd_columns(rrd, f"{IMG}/gt/boxes")
        assert [lab.split(" od ")[0] for lab in b["Boxes2D:labels"][0]] == want
        # Details are components beside the boxes, one per box; pickable boxes get the thick outline.
        assert b["instance_id"][0] == [p.instance_id for p in shown]
        assert b["pickable"][0] == [p.pickable for p in shown]
        thick = [r < -2 for r in b["Boxes2D:radii"][0]]
        assert thick == [p.pickable for p in shown] and any(thick) and not all(thick)
        dots = rrd_columns(rrd, f"{IMG}/gt/pickable")
        assert dots["instance_id"][0] == [p.instance_id for p in shown if p.pickable]


def test_view_pred_bad_file_names_entry_and_field(toy_dataset, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"image_id": 1, "category_id": 1, "score": 0.9, "bbox": [0, 0, -1, 2]}]))
    assert main(["view", str(toy_dataset), "--pred", str(bad), "--rrd", str(tmp_path / "x.rrd")]) == 1
    err = capsys.readouterr().err
    assert "bad.json" in err and "bbox" in err and "[0]" in err
    bad.write_text(json.dumps([{"image_id": 99, "category_id": 1, "score": 0.9, "bbox": [0, 0, 1, 2]}]))
    assert main(["view", str(toy_dataset), "--pred", str(bad), "--rrd", str(tmp_path / "x.rrd")]) == 1
    assert "unknown image id 99" in capsys.readouterr().err


def test_view_pred_on_imported_dataset_without_depth_with_regions(tmp_path, capsys, rerun_cli):
    from parceldata.testing_captures import write_masks

    src = write_masks(tmp_path / "cap")
    data = tmp_path / "real"
    assert main(["import", "masks", "--rgb", str(src / "rgb.png"), "--masks", str(src / "masks" / "*.png"),
                 "--intrinsics", str(src / "K.json"), "--out", str(data)]) == 0
    ds = io.Dataset(data)
    scene = ds.scene(ds.scene_ids[0])
    assert ds.arrays(scene).depth is None and all(p.amodal_mask is None for p in scene.parcels)
    res = testing.results_from_coco(build_coco(ds))
    (tmp_path / "pred.json").write_text(json.dumps(res))
    regions = tmp_path / "regions"
    regions.mkdir()
    truth = ds.arrays(scene).regions
    io.write_png(regions / "1.png", truth)
    rrd = tmp_path / "real.rrd"
    capsys.readouterr()
    assert main(["view", str(data), "--pred", str(tmp_path / "pred.json"), "--regions", str(regions),
                 "--match-iou", "segm", "--rrd", str(rrd)]) == 0
    n = len(res)
    assert f"{n} matched at IoU 0.5 (segm), 0 false detections, 0 missed" in capsys.readouterr().out
    assert rerun_cli("rrd", "verify", str(rrd)).returncode == 0
    b = rrd_columns(rrd, f"{IMG}/pred/boxes")
    assert b["status"][0] == ["matched"] * n and b["iou"][0] == pytest.approx([1.0] * n)
    r = rrd_columns(rrd, f"{IMG}/pred/regions")
    assert "SegmentationImage:buffer" in r
    assert "DepthImage:buffer" not in rrd_columns(rrd, f"{IMG}/depth")


def test_view_regions_missing_file_is_named(toy_dataset, tmp_path, capsys):
    (tmp_path / "regions").mkdir()
    assert main(["view", str(toy_dataset), "--regions", str(tmp_path / "regions"), "--rrd",
                 str(tmp_path / "x.rrd")]) == 1
    err = capsys.readouterr().err
    assert "no region prediction for image 1" in err and "1.png" in err
