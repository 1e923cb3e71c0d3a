"""evaluate's reporting as a new user met it (issue 14): which entries lack a mask, the operating point,
and a metrics.json that carries the counts and the reasons for each skipped metric."""
from __future__ import annotations

import json

from parceldata.eval import evaluate as ev

from parceldata import io
from parceldata.cli import main
from parceldata.exporters.coco import build_coco


def _preds(toy_dataset):
    preds = ev.gt_as_predictions(build_coco(io.Dataset(toy_dataset)))
    assert len(preds) >= 6 and all("segmentation" in p for p in preds)
    return preds


def test_one_prediction_without_a_mask_is_named(toy_dataset, tmp_path, capsys):
    preds = _preds(toy_dataset)
    k = 3
    del preds[k]["segmentation"]
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps(preds))
    out = tmp_path / "metrics.json"
    assert main(["evaluate", "--data", str(toy_dataset), "--pred", str(pred), "--out", str(out),
                 "--score-threshold", "0.7"]) == 0
    printed = capsys.readouterr().out
    line = next(x for x in printed.splitlines() if x.startswith("skipped segm_AP..segm_ARl"))
    assert f"1 of {len(preds)} predictions carry no mask" in line
    assert f"entry {k} (image_id {preds[k]['image_id']})" in line and str(pred) in line
    assert "add one to those entries" in line
    assert "carry no masks" not in printed  # the old, wrong reason
    assert "scoring >= 0.7 (--score-threshold) matched at box IoU >= 0.5" in printed

    m = json.loads(out.read_text())
    assert m["AP"] == 1.0 and "segm_AP" not in m  # metrics stay at the top level
    assert m["skipped"]["segm_AP..segm_ARl"] == line.split(": ", 1)[1]
    assert m["counts"]["predictions"] == len(preds) and m["counts"]["predictions_without_mask"] == 1
    assert m["counts"]["gt_objects"] == len(preds)
    assert m["settings"]["score_threshold"] == 0.7 and m["settings"]["match_iou"] == 0.5


def test_many_entries_without_a_mask_are_summarised(toy_dataset, tmp_path):
    preds = _preds(toy_dataset)
    for p in preds[1:]:
        del p["segmentation"]
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps(preds))
    res = ev.evaluate(data=toy_dataset, pred=pred)
    why = res.skipped["segm_AP..segm_ARl"]
    n = len(preds) - 1
    assert f"{n} of {len(preds)} predictions carry no mask" in why
    assert "entry 1 (" in why and "entry 5 (" in why and "entry 6 (" not in why
    assert why.count("entry ") == 5 and f"and {n - 5} more" in why
    for p in preds:
        p.pop("segmentation", None)
    pred.write_text(json.dumps(preds))
    assert "no prediction carries a mask" in ev.evaluate(data=toy_dataset, pred=pred).skipped["segm_AP..segm_ARl"]


def test_segm_refusal_names_the_file_and_the_entry(toy_dataset, tmp_path, capsys):
    preds = _preds(toy_dataset)
    del preds[2]["segmentation"]
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps(preds))
    assert main(["evaluate", "--data", str(toy_dataset), "--pred", str(pred), "--iou-type", "segm"]) == 1
    err = capsys.readouterr().err
    assert str(pred) in err and "[2].segmentation" in err
    assert f"prediction [2] (image_id {preds[2]['image_id']})" in err


def test_split_subset_names_the_files_own_indices(toy_dataset, tmp_path):
    ds = io.Dataset(toy_dataset)
    preds = _preds(toy_dataset)
    split = next(name for name, ids in ds.manifest.splits.items() if ids)
    gt = build_coco(ds, split)
    in_split = {im["id"] for im in gt["images"]}
    k = max(i for i, p in enumerate(preds) if p["image_id"] in in_split)
    del preds[k]["segmentation"]
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps(preds))
    res = ev.evaluate(data=toy_dataset, pred=pred, split=split)
    assert f"entry {k} (image_id {preds[k]['image_id']})" in res.skipped["segm_AP..segm_ARl"]
