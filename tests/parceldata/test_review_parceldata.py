"""Regression tests for defects found in review of parceldata/ and eval/."""

import json

import numpy as np
import pytest

from parceldata import io, masks, transforms, validate
from parceldata.errors import FormatError
from parceldata.formats.predictions import rle_run_lengths
from parceldata.schema import Rle

# ------------------------------------------------------------------ RLE counts are checked first --


def _short_rle() -> Rle:
    """A 4x4 RLE whose counts cover 8 of the 16 pixels (0 zeros, then 8 ones)."""
    full = masks.encode(np.ones((4, 4), bool))
    short = masks.encode(np.ones((2, 4), bool))  # [0, 8]: the same string a 2x4 all-ones mask gives
    assert rle_run_lengths(short.counts).sum() == 8
    return Rle(size=full.size, counts=short.counts)


def test_decode_refuses_counts_that_do_not_cover_the_mask():
    # pycocotools leaves the uncovered pixels uninitialised: the mask would hold random values.
    with pytest.raises(ValueError, match="cover 8 pixels"):
        masks.decode(_short_rle())
    with pytest.raises(ValueError):
        masks.decode(Rle(size=(4, 4), counts=""))


def test_decode_round_trips_valid_masks():
    rng = np.random.default_rng(0)
    m = rng.random((7, 9)) > 0.5
    assert np.array_equal(masks.decode(masks.encode(m)), m)
    assert not masks.decode(masks.encode(np.zeros((3, 5), bool))).any()


def test_validate_names_short_rle_counts_as_corrupt(toy_copy):
    sid = io.Dataset(toy_copy).scene_ids[0]
    path = io.scene_dir(toy_copy, sid) / io.SCENE_JSON
    data = json.loads(path.read_text())
    h, w = data["camera"]["height"], data["camera"]["width"]
    short = masks.encode(np.ones((h // 2, w), bool))  # counts for half the image
    data["parcels"][0]["visible_mask"]["counts"] = short.counts
    path.write_text(json.dumps(data))
    report = validate.validate_dataset(toy_copy)
    msgs = [p.message for p in report.problems if p.field == "parcels[0].visible_mask"]
    assert any("corrupt RLE" in m and f"cover {(h // 2) * w} pixels" in m for m in msgs), report.problems


def test_prediction_with_empty_rle_counts_is_refused():
    from parceldata.eval import predictions

    entry = {"image_id": 1, "category_id": 1, "score": 0.9, "segmentation": {"size": [4, 4], "counts": ""}}
    with pytest.raises(FormatError, match="segmentation.counts"):
        predictions.validate_predictions([entry], images={1: (4, 4)}, category_ids={1}, file="pred.json")


# ------------------------------------------------------------------------------ pick log input --


@pytest.mark.parametrize("picked", ["x", None, [1], 1.5, True])
def test_pick_log_refuses_a_non_integer_picked_id(tmp_path, picked):
    from parceldata.eval import evaluate as ev

    log = {"rounds": [{"n_parcels": 2, "picks": [{
        "picked": picked, "success": True,
        "boxes_before": {"1": [0, 0, 2, 2], "2": [5, 5, 2, 2]}, "boxes_after": {"2": [5, 5, 2, 2]}}]}]}
    path = tmp_path / "log.json"
    path.write_text(json.dumps(log))
    with pytest.raises(FormatError) as e:
        ev.read_pick_log(path)
    assert e.value.field == "rounds[0].picks[0].picked"
    assert str(path) in str(e.value)


# ----------------------------------------------------------------- resize keeps pixel centres --


@pytest.mark.parametrize("size", [(20, 12), (5, 3)])
def test_resize_moves_keypoints_with_the_pixels(size):
    # A Gaussian blob centred on pixel centre (u0, v0): after a resize its intensity centroid and the
    # keypoint must agree (pixel (r, c) centred at (c, r): u' = s (u + 0.5) - 0.5).
    h, w = 6, 10
    yy, xx = np.mgrid[0:h, 0:w]
    u0, v0 = 3.0, 2.0
    blob = np.exp(-((xx - u0) ** 2 + (yy - v0) ** 2) / 2.0)
    img = np.repeat((blob * 255).astype(np.uint8)[..., None], 3, axis=2)
    cfg = transforms.AugmentConfig(hflip=0.0, brightness_contrast=0.0, size=size)
    out = transforms.apply(transforms.build_pipeline(cfg, train=True), 0, image=img,
                           keypoints=np.array([[[u0, v0]]]))
    sx, sy = size[0] / w, size[1] / h
    np.testing.assert_allclose(out["keypoints"][0, 0], [sx * (u0 + 0.5) - 0.5, sy * (v0 + 0.5) - 0.5], atol=1e-4)


def test_resize_then_flip_keypoint_lands_on_its_pixel():
    h, w = 6, 10
    img = np.zeros((h, w, 3), np.uint8)
    img[2, 3] = 255
    cfg = transforms.AugmentConfig(hflip=1.0, brightness_contrast=0.0, size=(20, 12))
    out = transforms.apply(transforms.build_pipeline(cfg, train=True), 0, image=img,
                           keypoints=np.array([[[3.0, 2.0]]]))
    rows, cols = np.nonzero(out["image"][..., 0] > 0)
    np.testing.assert_allclose(out["keypoints"][0, 0], [cols.mean(), rows.mean()], atol=1e-4)


# ------------------------------------------------------------------- manifest config hash rule --


def test_validate_checks_the_config_hash(toy_copy):
    path = toy_copy / io.MANIFEST
    data = json.loads(path.read_text())
    assert validate.validate_dataset(toy_copy).ok
    data["source"]["config"]["edited_by_hand"] = True
    path.write_text(json.dumps(data))
    report = validate.validate_dataset(toy_copy)
    assert [p.field for p in report.problems] == ["source.config_hash"]


# ------------------------------------------------------------- --coco-gt input is checked first --

_GT = {"images": [{"id": 1, "width": 10, "height": 10}],
       "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 4, 4], "area": 16, "iscrowd": 0}],
       "categories": [{"id": 1, "name": "box"}]}


@pytest.mark.parametrize("change, field", [
    ({"categories": [{"name": "box"}]}, "categories[0].id"),
    ({"annotations": [dict(_GT["annotations"][0], bbox=[0, 0, 4])]}, "annotations[0].bbox"),
    ({"annotations": [dict(_GT["annotations"][0], bbox="0 0 4 4")]}, "annotations[0].bbox"),
    ({"annotations": [dict(_GT["annotations"][0], category_id="1")]}, "annotations[0].category_id"),
])
def test_malformed_coco_ground_truth_is_a_format_error(tmp_path, change, field):
    from parceldata.eval import evaluate as ev

    gt, pred = tmp_path / "gt.json", tmp_path / "pred.json"
    gt.write_text(json.dumps({**_GT, **change}))
    pred.write_text(json.dumps([{"image_id": 1, "category_id": 1, "score": 0.9, "bbox": [0, 0, 4, 4]}]))
    with pytest.raises(FormatError) as e:
        ev.evaluate_coco_file(gt, pred)
    assert e.value.field == field and str(gt) in str(e.value)


def test_wellformed_coco_ground_truth_still_scores(tmp_path):
    from parceldata.eval import evaluate as ev

    gt, pred = tmp_path / "gt.json", tmp_path / "pred.json"
    gt.write_text(json.dumps(_GT))
    pred.write_text(json.dumps([{"image_id": 1, "category_id": 1, "score": 0.9, "bbox": [0, 0, 4, 4]}]))
    assert ev.evaluate_coco_file(gt, pred).metrics["AP50"] == pytest.approx(1.0)
