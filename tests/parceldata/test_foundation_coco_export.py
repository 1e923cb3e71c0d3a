"""COCO export: loads in pycocotools, carries the extension fields, and GT-as-predictions gives AP = 1."""

import contextlib
import io as _io
import json
import subprocess
import sys

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from parceldata import io, masks


@pytest.fixture(scope="module")
def coco_file(toy_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("coco") / "toy.json"
    r = subprocess.run([sys.executable, "-m", "parceldata", "export", str(toy_dataset), "--format", "coco",
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


def _quiet(fn):
    with contextlib.redirect_stdout(_io.StringIO()):
        return fn()


def test_loads_in_pycocotools_with_extension_fields(coco_file, toy_dataset):
    gt = _quiet(lambda: COCO(str(coco_file)))
    d = gt.dataset
    assert [c["name"] for c in d["categories"]] == ["box", "pouch", "envelope", "bubble_mailer"]
    assert d["categories"][0]["keypoints"] == ["p1", "p2", "p3", "p4"]
    assert d["categories"][0]["skeleton"] == [[1, 2], [2, 3], [3, 4], [4, 1]]
    img = d["images"][0]
    for k in ("file_name", "width", "height", "depth_file", "regions_file", "scene_id", "camera"):
        assert k in img
    assert (toy_dataset / img["file_name"]).is_file() and (toy_dataset / img["depth_file"]).is_file()
    assert np.asarray(img["camera"]["K"]).shape == (3, 3) and np.asarray(img["camera"]["T_world_cam"]).shape == (4, 4)
    ann = d["annotations"][0]
    for k in ("bbox", "area", "segmentation", "iscrowd", "instance_id", "amodal_segmentation", "sorting_face",
              "occlusion_degree", "pickable", "keypoints", "num_keypoints", "grasp", "pose_world", "size_m"):
        assert k in ann, k
    assert set(ann["sorting_face"]) == {"visible", "complete", "complete_area_px"}  # labels v2
    assert len(ann["sorting_position_px"]) == 2
    assert set(ann["grasp"]) == {"point_px", "point_cam", "normal_cam", "euler_deg"}
    assert set(ann["pose_world"]) == {"position", "quaternion_xyzw"}
    assert len(ann["keypoints"]) == 12


def test_annotations_agree_with_the_scene(coco_file, toy_dataset):
    gt = _quiet(lambda: COCO(str(coco_file)))
    ds = io.Dataset(toy_dataset)
    for img in gt.dataset["images"]:
        scene = ds.scene(img["scene_id"])
        inst = ds.arrays(scene, need=("instances",)).instances
        for ann in gt.loadAnns(gt.getAnnIds(imgIds=[img["id"]])):
            m = gt.annToMask(ann).astype(bool)
            np.testing.assert_array_equal(m, inst == ann["instance_id"])
            assert ann["area"] == m.sum()
            assert ann["bbox"] == list(masks.bbox_of_mask(m))
            q = np.asarray(ann["pose_world"]["quaternion_xyzw"])
            assert np.linalg.norm(q) == pytest.approx(1.0)


@pytest.mark.parametrize("iou_type", ["bbox", "segm", "keypoints"])
def test_ground_truth_as_predictions_scores_ap_1(coco_file, iou_type):
    gt = _quiet(lambda: COCO(str(coco_file)))
    res = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
            "segmentation": a["segmentation"], "keypoints": a["keypoints"], "score": 1.0}
           for a in gt.dataset["annotations"]]
    dt = _quiet(lambda: gt.loadRes(res))
    ev = COCOeval(gt, dt, iou_type)
    if iou_type == "keypoints":
        ev.params.kpt_oks_sigmas = np.full(4, 0.05)
    _quiet(lambda: (ev.evaluate(), ev.accumulate(), ev.summarize()))
    assert ev.stats[0] == pytest.approx(1.0) and ev.stats[1] == pytest.approx(1.0)


def test_split_export_keeps_image_ids(toy_dataset, tmp_path):
    from parceldata.exporters import coco

    full = coco.build_coco(io.Dataset(toy_dataset))
    val = coco.build_coco(io.Dataset(toy_dataset), "val")
    by_scene = {i["scene_id"]: i["id"] for i in full["images"]}
    assert val["images"] and all(by_scene[i["scene_id"]] == i["id"] for i in val["images"])
    assert json.loads(json.dumps(val)) == val


def test_export_of_a_missing_dataset_is_a_clear_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "parceldata", "export", str(tmp_path / "nope"), "--format", "coco",
                        "--out", str(tmp_path / "x.json")], capture_output=True, text=True)
    assert r.returncode == 1 and "no such folder" in r.stderr and "Traceback" not in r.stderr
