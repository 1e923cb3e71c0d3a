"""prelabel: predictions (COCO results) -> Labelme files that `import labelme` reads back."""

from __future__ import annotations

import json

from parceldata import io, masks
from parceldata.cli import main
from parceldata.exporters.coco import image_id_map


def test_prelabel_ground_truth_as_predictions(toy_dataset, tmp_path, capsys):
    ds = io.Dataset(toy_dataset)
    ids = image_id_map(ds)
    preds = []
    for sid in ds.scene_ids:
        for p in ds.scene(sid).parcels:
            if p.area == 0:
                continue
            preds.append({"image_id": ids[sid], "category_id": 1, "score": 0.9,
                          "segmentation": masks.to_json(p.visible_mask), "bbox": list(p.bbox),
                          "keypoints": [x for k in p.keypoints for x in (k.u, k.v, 2)]})
    preds.append({"image_id": 1, "category_id": 1, "score": 0.1, "bbox": [1, 1, 5, 5]})  # below --min-score
    preds.append({"image_id": 2, "category_id": 1, "score": 0.8, "bbox": [2.0, 3.0, 10.0, 6.0]})  # box only
    f = tmp_path / "pred.json"
    f.write_text(json.dumps(preds))
    out = tmp_path / "pre"
    assert main(["prelabel", "--pred", str(f), "--data", str(toy_dataset), "--out", str(out)]) == 0
    assert "1 below --min-score" in capsys.readouterr().out
    back = tmp_path / "back"
    assert main(["import", "labelme", str(out), "--out", str(back)]) == 0
    b = io.Dataset(back)
    for sid in ds.scene_ids:
        n_gt = sum(p.area > 0 for p in ds.scene(sid).parcels)
        n_box = 1 if ids[sid] == 2 else 0
        assert len(b.scene(sid).parcels) == n_gt + n_box
    doc = json.loads((out / f"{ds.scene_ids[1]}.json").read_text())
    rect = [s for s in doc["shapes"] if s["shape_type"] == "rectangle"][0]
    assert rect["points"] == [[2.0, 3.0], [11.0, 8.0]] and rect["description"] == "score 0.800"
    assert sum(s["shape_type"] == "point" for s in doc["shapes"]) > 0


def test_prelabel_bad_image_id(toy_dataset, tmp_path, capsys):
    f = tmp_path / "pred.json"
    f.write_text(json.dumps([{"image_id": 99, "category_id": 1, "score": 0.9, "bbox": [1, 1, 2, 2]}]))
    assert main(["prelabel", "--pred", str(f), "--data", str(toy_dataset), "--out", str(tmp_path / "o")]) == 1
    assert "image_id 99" in capsys.readouterr().err
