"""Region metrics (mmsegmentation definitions) against a hand-computed confusion matrix, TOP1, NME."""

from __future__ import annotations

import numpy as np
import pytest
from parceldata.eval import keypoints, regions, top1


def test_pa_and_miou_match_hand_computed_confusion_matrix():
    gt = np.array([[0, 0, 1, 1], [0, 2, 1, 1], [2, 2, 2, 255]], np.uint8)
    pred = np.array([[0, 1, 1, 1], [0, 2, 2, 1], [2, 2, 1, 0]], np.uint8)
    cm = regions.confusion_matrix(gt, pred)
    # rows = truth, cols = prediction; the 255 pixel is ignored
    want = np.array([[2, 1, 0], [0, 3, 1], [0, 1, 3]])
    np.testing.assert_array_equal(cm, want)
    m = regions.region_metrics(cm)
    assert m["PA"] == pytest.approx(8 / 11)
    assert m["PA_per_class"] == pytest.approx({"background": 2 / 3, "pickable": 3 / 4, "unpickable": 3 / 4})
    # IoU = tp / (row + col - tp): bg 2/(3+2-2), pick 3/(4+5-3), unpick 3/(4+4-3)
    assert m["IoU_per_class"] == pytest.approx({"background": 2 / 3, "pickable": 3 / 6, "unpickable": 3 / 5})
    assert m["MIoU"] == pytest.approx((2 / 3 + 1 / 2 + 3 / 5) / 3)


def test_absent_class_is_skipped_in_miou_and_accumulation_over_images():
    gt1 = np.zeros((3, 3), np.uint8)
    gt1[0] = 1
    pred1 = gt1.copy()
    gt2 = np.ones((2, 2), np.uint8)
    pred2 = np.array([[1, 0], [1, 1]], np.uint8)
    cm = regions.confusion_matrix(gt1, pred1) + regions.confusion_matrix(gt2, pred2)
    m = regions.region_metrics(cm)
    assert m["IoU_per_class"]["unpickable"] is None and m["PA_per_class"]["unpickable"] is None
    # bg: tp 6, row 6, col 7 -> 6/7; pick: tp 6, row 7, col 6 -> 6/7
    assert m["MIoU"] == pytest.approx(6 / 7)
    assert m["PA"] == pytest.approx(12 / 13)


def test_fast_confusion_matrix_equals_naive_loop():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 3, (37, 53)).astype(np.uint8)
    gt[rng.random(gt.shape) < 0.1] = 255
    pred = rng.integers(0, 3, gt.shape).astype(np.uint8)
    np.testing.assert_array_equal(
        regions.confusion_matrix(gt, pred), regions.confusion_matrix_naive(gt, pred)
    )


def test_confusion_matrix_refuses_out_of_range_values():
    with pytest.raises(ValueError, match="pred has values"):
        regions.confusion_matrix(np.zeros((2, 2), np.uint8), np.full((2, 2), 3, np.uint8))
    with pytest.raises(ValueError, match="same shape"):
        regions.confusion_matrix(np.zeros((2, 2), np.uint8), np.zeros((2, 3), np.uint8))


def test_top1_centre_lies_inside_a_non_convex_region():
    # An L-shaped region: its centroid falls outside it, the distance-transform maximum does not.
    m = np.zeros((40, 40), bool)
    m[2:38, 2:10] = True
    m[30:38, 2:38] = True
    ys, xs = np.nonzero(m)
    assert not m[int(round(ys.mean())), int(round(xs.mean()))]  # the centroid misses
    r, c = top1.region_centre(m)
    assert m[r, c]
    # The largest component is chosen; the hit is read at its centre in the truth.
    pred = m.copy()
    pred[0:4, 30:34] = True  # a small separate region
    assert top1.top1_hit(pred, m) is True
    assert top1.top1_hit(pred, ~m) is False
    assert top1.top1_hit(np.zeros_like(m), m) is None
    assert top1.top1_precision([True, False, None, True]) == pytest.approx(2 / 3)


def test_graspable_truth_uses_the_pickable_flag():
    reg = np.array([[1, 1, 2], [1, 0, 1]], np.uint8)
    inst = np.array([[1, 1, 1], [2, 0, 3]], np.uint16)
    g = top1.graspable_truth(reg, inst, [1, 3])
    np.testing.assert_array_equal(g, [[True, True, False], [False, False, True]])


def test_nme_normalised_by_face_diagonal():
    gt = np.array([[[0, 0], [30, 0], [30, 40], [0, 40]]], float)
    pred = gt + np.array([[[3, 4], [0, 0], [0, 0], [0, 0]]])  # one keypoint off by 5 px
    diag = keypoints.face_diagonal_px([0, 0, 30, 40])  # 50 px
    assert diag == pytest.approx(50.0)
    vis = np.array([[2, 2, 1, 2]])
    assert keypoints.keypoint_nme(pred, gt, vis, np.array([diag])) == pytest.approx(5 / 50 / 4)
    vis0 = np.array([[0, 2, 2, 2]])  # the off keypoint is unlabelled: skipped
    assert keypoints.keypoint_nme(pred, gt, vis0, np.array([diag])) == 0.0
    assert keypoints.keypoint_nme(pred, gt, np.zeros((1, 4)), np.array([diag])) is None


def test_top1_on_the_cropped_component_equals_the_whole_image_rule():
    rng = np.random.default_rng(4)
    for _ in range(20):
        pred = np.zeros((48, 64), bool)
        for _ in range(4):
            y, x = rng.integers(0, 44), rng.integers(0, 60)
            pred[y : y + rng.integers(2, 20), x : x + rng.integers(2, 30)] = True
        truth = rng.random(pred.shape) < 0.5
        r, c = top1.region_centre(top1.largest_region(pred))
        assert top1.top1_hit(pred, truth) == bool(truth[r, c])
