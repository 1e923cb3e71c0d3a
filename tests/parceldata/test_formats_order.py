"""The ``order`` field of the predictions format (the perception pipeline's pick order), the pipeline's
extension of the latency record, and the pipeline file: strict readers naming the file and the field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from parceldata.errors import FormatError
from parceldata.formats import latency
from parceldata.formats.pipelinefile import read_pipeline_file
from parceldata.formats.predictions import read_predictions

IMAGES = {1: (8, 6), 2: (8, 6)}


def _entry(image_id: int, order, **kw) -> dict:
    return {"image_id": image_id, "category_id": 1, "score": 0.9, "bbox": [0, 0, 2, 2], "order": order, **kw}


def _read(tmp_path, entries):
    path = tmp_path / "pred.json"
    path.write_text(json.dumps(entries))
    return read_predictions(path, images=IMAGES, category_ids={1, 2, 3, 4})


def test_order_is_read_and_may_repeat_across_images(tmp_path):
    no_order = {k: v for k, v in _entry(1, 0).items() if k != "order"}
    preds = _read(tmp_path, [_entry(1, 0), _entry(1, 1), _entry(2, 0), _entry(2, 3), no_order])
    assert [p.get("order") for p in preds] == [0, 1, 0, 3, None]  # gaps allowed; absent = not in the order


@pytest.mark.parametrize("order, match", [
    (-1, "integer >= 0"), (1.0, "integer >= 0"), (True, "integer >= 0"), ("0", "integer >= 0"), (None, "integer >= 0"),
])
def test_bad_order_names_the_entry_and_field(tmp_path, order, match):
    with pytest.raises(FormatError, match=match) as e:
        _read(tmp_path, [_entry(1, 0), _entry(2, order)])
    assert e.value.field == "order" and "[1] (image_id 2)" in str(e.value) and "pred.json" in str(e.value)


def test_a_place_in_an_image_order_is_held_once(tmp_path):
    with pytest.raises(FormatError, match=r"already taken by prediction \[0\]") as e:
        _read(tmp_path, [_entry(1, 0), _entry(2, 0), _entry(1, 0)])
    assert "[2] (image_id 1)" in str(e.value)


BASE = {"median_ms": 10.0, "fps": 100.0, "runs": 3, "warmup": 1, "batch_size": 1, "threads": 1, "device": "cpu",
        "input_size": [6, 8]}


def test_latency_record_with_stages(tmp_path):
    rec = {**BASE, "stages": {"detection": {**BASE, "median_ms": 4}, "order": BASE},
           "per_image": [{"image_id": 1, "detections": 2, "detection_ms": 4.0, "total_ms": 10.0}]}
    out = latency.parse_latency_record(rec, file="lat.json")
    assert out["stages"]["detection"]["median_ms"] == 4.0 and isinstance(out["stages"]["detection"]["median_ms"], float)
    for bad, field in [({"stages": {"detection": {"median_ms": 1}}}, "stages.detection.fps"),
                       ({"stages": []}, "stages"),
                       ({"per_image": [{"image_id": 1, "total_ms": -1}]}, "per_image[0].total_ms"),
                       ({"per_image": [{"total_ms": 1}]}, "per_image[0].image_id")]:
        with pytest.raises(FormatError) as e:
            latency.parse_latency_record({**BASE, **bad}, file="lat.json")
        assert e.value.field == field


def test_pipeline_file(tmp_path):
    (tmp_path / "cfg").mkdir()
    p = tmp_path / "cfg" / "pipe.yaml"
    p.write_text("detector: ../runs/yolo\ngrasp: /abs/msst\norder: vsmt\nk: [1, 1, 1]\n")
    runs, settings = read_pipeline_file(p)
    assert runs == {"detector": tmp_path.resolve() / "cfg" / ".." / "runs" / "yolo", "grasp": Path("/abs/msst")}
    assert settings == {"order": "vsmt", "k": (1, 1, 1)}
    p.write_text("detector: runs/yolo\ngrasp: box_centre\n")  # no grasp model: seed 003's box centre
    assert read_pipeline_file(p)[0]["grasp"] == "box_centre"
    for text, field in [("grasp: x\n", "detector"), ("detector: a\ngrasp: 3\n", "grasp"), ("- a\n", None)]:
        p.write_text(text)
        with pytest.raises(FormatError) as e:
            read_pipeline_file(p)
        assert e.value.field == field
    with pytest.raises(FormatError, match="does not exist"):
        read_pipeline_file(tmp_path / "missing.yaml")
