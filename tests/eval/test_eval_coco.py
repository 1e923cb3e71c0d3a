"""COCO metrics and detection P/R/F1/AUC against the references: the official fixture numbers and
pycocotools' own per-image matching."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from parceldata.eval import coco as ecoco
from parceldata.eval import detection
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from parceldata.cli import main

FIXTURE = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "coco_val2014_100"
needs_fixture = pytest.mark.skipif(
    not (FIXTURE / "instances_val2014_100.json").is_file(),
    reason=f"COCO fixture not found at {FIXTURE} (CI keeps ../shared beside the clone)",
)
RESULTS = {
    "bbox": "instances_val2014_fakebbox100_results.json",
    "segm": "instances_val2014_fakesegm100_results.json",
}


def official_numbers(kind: str) -> list[float]:
    """The 12 numbers printed for ``type=kind`` in val2014_fake_eval_res.txt."""
    text = (FIXTURE / "val2014_fake_eval_res.txt").read_text()
    block = text.split(f"type={kind}")[1].split("-----")[0]
    nums = [float(x) for x in re.findall(r"\] = (-?[0-9.]+)", block)]
    assert len(nums) == 12
    return nums


@needs_fixture
@pytest.mark.parametrize("kind", ["bbox", "segm"])
def test_cli_reproduces_official_fixture_numbers(kind, tmp_path, capsys):
    out = tmp_path / "m.json"
    rc = main(
        [
            "evaluate",
            "--coco-gt",
            str(FIXTURE / "instances_val2014_100.json"),
            "--pred",
            str(FIXTURE / RESULTS[kind]),
            "--iou-type",
            kind,
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    got = json.loads(out.read_text())
    for key, want in zip(ecoco.COCO_KEYS, official_numbers(kind), strict=True):
        assert abs(got[key] - want) < 5e-4 + 1e-9, (key, got[key], want)  # to the third decimal
    printed = capsys.readouterr().out
    assert "AP50" in printed and "precision" in printed


def _coco_counts(gt: COCO, dets: list[dict], score_threshold: float) -> tuple[int, int, int]:
    """TP, FP, FN at IoU 0.5, area all, read off pycocotools' own evaluateImg matching."""
    kept = [d for d in dets if d["score"] >= score_threshold]
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes([dict(d) for d in kept])
        ev = COCOeval(gt, dt, "bbox")
        ev.params.maxDets = [1, 10, 10_000]  # no cap, as ours
        ev.evaluate()
    tp = fp = fn = 0
    for e in ev.evalImgs:
        if e is None or e["aRng"] != ev.params.areaRng[0]:
            continue
        dm, dig = e["dtMatches"][0], e["dtIgnore"][0]
        tp += int(((dm > 0) & ~dig).sum())
        fp += int(((dm == 0) & ~dig).sum())
        fn += int(((e["gtMatches"][0] == 0) & ~np.asarray(e["gtIgnore"], bool)).sum())
    return tp, fp, fn


@needs_fixture
@pytest.mark.parametrize("thr", [0.0, 0.5])
def test_matching_counts_agree_with_pycocotools(thr):
    gt_dict = json.loads((FIXTURE / "instances_val2014_100.json").read_text())
    dets = json.loads((FIXTURE / RESULTS["bbox"]).read_text())
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(FIXTURE / "instances_val2014_100.json"))
    tp, fp, fn = _coco_counts(gt, dets, thr)
    m = detection.match_coco(gt_dict, dets, iou_threshold=0.5, score_threshold=thr)
    ours_tp = int(m.dt_matched.sum())
    assert (ours_tp, int((~m.dt_matched).sum()), m.n_gt - ours_tp) == (tp, fp, fn)
    assert tp > 50 and fp > 0  # the case is not trivial


def test_greedy_match_prefers_higher_score_and_best_iou():
    # Two detections compete for one gt; the higher score wins even though the other overlaps more.
    iou = np.array([[0.6, 0.0], [0.9, 0.55]])
    to_gt, ign = detection.greedy_match(iou, np.array([0.9, 0.8]), 0.5)
    assert to_gt.tolist() == [0, 1] and not ign.any()
    to_gt, _ = detection.greedy_match(iou, np.array([0.7, 0.8]), 0.5)
    assert to_gt.tolist() == [-1, 0]  # det 1 goes first and takes gt 0 (its best); det 0 has nothing left
    # A detection on a crowd region only is ignored, not a false positive.
    to_gt, ign = detection.greedy_match(np.array([[0.8]]), np.array([0.5]), 0.5, np.array([True]))
    assert to_gt.tolist() == [-1] and ign.tolist() == [True]


def test_precision_recall_f1_hand_case():
    r = detection.precision_recall_f1(tp=6, fp=2, fn=4)
    assert r["precision"] == pytest.approx(0.75) and r["recall"] == pytest.approx(0.6)
    assert r["F1"] == pytest.approx(2 * 0.75 * 0.6 / 1.35)
    assert detection.precision_recall_f1(0, 0, 0) == {"precision": None, "recall": None, "F1": None}


def test_roc_auc_against_pairwise_definition():
    rng = np.random.default_rng(3)
    y = rng.random(200) < 0.4
    s = np.round(rng.random(200) + 0.3 * y, 2)  # rounding makes ties
    pos, neg = s[y], s[~y]
    brute = ((pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()) / (
        len(pos) * len(neg)
    )
    assert detection.roc_auc(y, s) == pytest.approx(brute, abs=1e-12)
    assert detection.roc_auc(np.array([1, 1, 0, 0]), np.array([0.9, 0.8, 0.2, 0.1])) == 1.0
    assert detection.roc_auc(np.array([1, 1]), np.array([0.9, 0.8])) is None


def test_empty_predictions_score_zero():
    gt = {
        "images": [{"id": 1, "width": 50, "height": 40}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [5, 5, 40, 30], "area": 1200, "iscrowd": 0}
        ],
        "categories": [{"id": 1, "name": "box"}],
    }
    m = ecoco.coco_metrics(ecoco.coco_from_dict(gt), [], "bbox")
    assert m["AP"] == 0.0 and m["AR100"] == 0.0
    assert m["APs"] is None  # no small ground truth: absent, not zero
    perfect = ecoco.coco_metrics(
        ecoco.coco_from_dict(gt),
        [{"image_id": 1, "category_id": 1, "score": 1.0, "bbox": [5, 5, 40, 30]}],
        "bbox",
    )
    assert perfect["AP"] == pytest.approx(1.0)
