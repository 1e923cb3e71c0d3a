"""Every output gets its resolved options and package versions recorded beside it."""

import subprocess
import sys

import yaml


def _run(*args):
    r = subprocess.run([sys.executable, "-m", "parceldata", *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r


def test_export_and_stats_record_their_options(toy_dataset, tmp_path):
    _run("export", toy_dataset, "--format", "coco", "--out", tmp_path / "c.json", "--force")
    rec_path = tmp_path / "c.json.run.yaml"
    rec = yaml.safe_load(rec_path.read_text())
    assert rec["command"] == "parceldata export" and rec["options"]["format"] == "coco"
    assert rec["packages"]["parceldata"] and rec["packages"]["pycocotools"]
    first = rec_path.read_bytes()
    _run("export", toy_dataset, "--format", "coco", "--out", tmp_path / "c.json", "--force")
    assert rec_path.read_bytes() == first  # no timestamp: the same command, the same bytes
    _run("stats", toy_dataset, "--out", tmp_path / "st")
    assert yaml.safe_load((tmp_path / "st" / "run.yaml").read_text())["command"] == "parceldata stats"


def test_evaluate_records_beside_its_metrics(toy_dataset, tmp_path):
    import json

    coco = tmp_path / "gt.json"
    _run("export", toy_dataset, "--format", "coco", "--out", coco)
    anns = json.loads(coco.read_text())["annotations"]
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps([{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                                 "score": 1.0} for a in anns]))
    _run("evaluate", "--data", toy_dataset, "--pred", pred, "--out", tmp_path / "m.json")
    assert json.loads((tmp_path / "m.json").read_text())["AP"] == 1.0
    rec = yaml.safe_load((tmp_path / "m.json.run.yaml").read_text())
    assert rec["command"] == "parceldata evaluate" and rec["options"]["pred"] == [str(pred)]
