"""Security and bad input of the importers (issue 5, item 6), and hypothesis fuzzing: no exception
type other than the project's own ParcelDataError escapes an importer."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from parceldata import io
from parceldata.cli import main
from parceldata.errors import AnnotationError, ParcelDataError
from parceldata.importers import coco, labelme, voc
from parceldata.testing_captures import capture, write_labelme, write_voc
from parceldata.validate import validate_dataset


def _labelme_doc(folder: Path, **changes) -> Path:
    src = write_labelme(folder, depth=False)
    doc = json.loads((src / "img0.json").read_text())
    doc.update(changes)
    (src / "img0.json").write_text(json.dumps(doc))
    return src


@pytest.mark.parametrize("image_path, message", [
    ("/etc/passwd", "absolute path '/etc/passwd' refused"),
    ("C:\\images\\a.png", "absolute path"),
    ("../outside.png", "escapes the source folder"),
    ("sub/../../outside.png", "escapes the source folder"),
])
def test_labelme_image_path_escape_refused(tmp_path, image_path, message):
    src = _labelme_doc(tmp_path / "lm", imagePath=image_path)
    io.write_png(tmp_path / "outside.png", capture()[0])
    with pytest.raises(AnnotationError, match=message) as e:
        labelme.import_dir(src, tmp_path / "out")
    assert "img0.json" in str(e.value) and "imagePath" in str(e.value)
    assert not (tmp_path / "out" / "scenes").exists() or not any((tmp_path / "out" / "scenes").iterdir())


def test_symlink_escape_refused(tmp_path):
    io.write_png(tmp_path / "secret.png", capture()[0])
    src = _labelme_doc(tmp_path / "lm", imagePath="link.png")
    (src / "link.png").symlink_to(tmp_path / "secret.png")
    with pytest.raises(AnnotationError, match="escapes"):
        labelme.import_dir(src, tmp_path / "out")


def test_malformed_json_names_the_file(tmp_path):
    src = write_labelme(tmp_path / "lm", depth=False)
    (src / "img0.json").write_text('{"shapes": [ {"label": "box", ')
    with pytest.raises(AnnotationError, match="malformed JSON") as e:
        labelme.import_dir(src, tmp_path / "out")
    assert "img0.json" in str(e.value)


def test_polygon_with_two_points(tmp_path):
    src = write_labelme(tmp_path / "lm", depth=False)
    doc = json.loads((src / "img0.json").read_text())
    doc["shapes"][1]["points"] = [[1, 1], [5, 5]]
    (src / "img0.json").write_text(json.dumps(doc))
    with pytest.raises(AnnotationError, match="at least 3 points") as e:
        labelme.import_dir(src, tmp_path / "out")
    assert "img0.json" in str(e.value) and "shapes[1].points" in str(e.value)


def test_coco_polygon_with_two_points_and_path_escape(tmp_path):
    io.write_png(tmp_path / "a.png", capture()[0])
    (tmp_path / "images").mkdir()
    io.write_png(tmp_path / "images" / "a.png", capture()[0])
    doc = {"images": [{"id": 1, "file_name": "a.png"}], "categories": [{"id": 1, "name": "box"}],
           "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "segmentation": [[1, 1, 5, 5]]}]}
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(AnnotationError, match="at least 3 points") as e:
        coco.import_file(f, tmp_path / "out", images=tmp_path / "images")
    assert "c.json" in str(e.value)
    doc["images"][0]["file_name"] = "../a.png"
    f.write_text(json.dumps(doc))
    with pytest.raises(AnnotationError, match="escapes the source folder"):
        coco.import_file(f, tmp_path / "out", images=tmp_path / "images")


@pytest.mark.parametrize("xml, message", [
    ("<annotation><filename>img0.png</filename><object><name>box</name>", "malformed XML"),
    ('<?xml version="1.0"?><!DOCTYPE a [<!ENTITY x "y">]><annotation/>', "DOCTYPE or ENTITY"),
    ("<annotation><filename>../../etc/passwd</filename></annotation>", "escapes the source folder"),
    ("<annotation><filename>/etc/passwd</filename></annotation>", "absolute path"),
    ("<foo/>", "root element is <foo>"),
    ("<annotation><filename>img0.png</filename><object><name>box</name><bndbox><xmin>a</xmin>"
     "</bndbox></object></annotation>", "expected a number"),
])
def test_voc_bad_input(tmp_path, xml, message):
    src = write_voc(tmp_path / "voc", depth=False)
    (src / "img0.xml").write_text(xml)
    with pytest.raises(AnnotationError, match=message) as e:
        voc.import_dir(src, tmp_path / "out")
    assert "img0.xml" in str(e.value)


def test_cli_prints_the_error_without_traceback(tmp_path, capsys):
    src = _labelme_doc(tmp_path / "lm", imagePath="../x.png")
    assert main(["import", "labelme", str(src), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "img0.json" in err and "Traceback" not in err


# --------------------------------------------------------------------------------- fuzzing ----

_json = st.recursive(st.none() | st.booleans() | st.integers(-5, 100) | st.floats(-5, 100) | st.just(float("nan"))
                     | st.text(max_size=6) | st.sampled_from(["box", "face", "polygon", "rectangle", "img0.png",
                                                               "../x.png", "/abs.png", "circle", "point"]),
                     lambda kids: st.lists(kids, max_size=5) | st.dictionaries(
                         st.sampled_from(["label", "points", "shape_type", "group_id", "x"]), kids, max_size=4),
                     max_leaves=25)
_points = st.lists(st.lists(st.floats(-10, 80, allow_nan=False) | st.integers(-10, 80), min_size=0, max_size=3),
                   max_size=6)
_shape = st.fixed_dictionaries({}, optional={
    "label": st.sampled_from(["box", "pouch", "face", "amodal", "nope", 3]), "points": _points | _json,
    "shape_type": st.sampled_from(["polygon", "rectangle", "circle", "point", "mask", None, 7]),
    "group_id": st.none() | st.integers(0, 3) | st.text(max_size=2)})
_labelme = st.fixed_dictionaries({}, optional={
    "shapes": st.lists(_shape | _json, max_size=4) | _json,
    "imagePath": st.sampled_from(["img0.png", "../img0.png", "/img0.png", "nope.png", "", None]) | _json,
    "imageData": st.none() | st.text(max_size=8) | st.just("iVBORw0K"), "imageHeight": _json,
    "imageWidth": st.sampled_from([64, 65]) | _json, "parceldata": _json})

_FUZZ = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                         HealthCheck.too_slow])


def _run_importer(fn, out: Path) -> None:
    """Run an importer on fuzzed input: it either refuses with a ParcelDataError, or what it wrote is
    a dataset that `validate` accepts (a wrong import that does not raise fails here)."""
    try:
        fn()
    except ParcelDataError:
        return
    report = validate_dataset(out)
    assert report.ok, [str(p) for p in report.problems]


@_FUZZ
@given(doc=_labelme | _json)
def test_fuzz_labelme(doc):
    with tempfile.TemporaryDirectory() as d:
        src = write_labelme(Path(d) / "lm", depth=False)
        (src / "img0.json").write_text(json.dumps(doc))
        _run_importer(lambda: labelme.import_dir(src, Path(d) / "out"), Path(d) / "out")


_voc_piece = st.sampled_from(["<annotation>", "</annotation>", "<filename>img0.png</filename>", "<object>",
                              "</object>", "<name>box</name>", "<name>zzz</name>", "<bndbox>", "</bndbox>",
                              "<xmin>3</xmin>", "<ymin>4</ymin>", "<xmax>20</xmax>", "<ymax>2</ymax>",
                              "<xmax>1e9</xmax>", "<size><width>64</width><height>48</height></size>",
                              "<xmin>nan</xmin>", "&amp;", "<", "\x00", "é"])


@_FUZZ
@given(parts=st.lists(_voc_piece, max_size=14), raw=st.binary(max_size=20))
def test_fuzz_voc(parts, raw):
    with tempfile.TemporaryDirectory() as d:
        src = write_voc(Path(d) / "voc", depth=False)
        (src / "img0.xml").write_bytes("".join(parts).encode() + raw)
        _run_importer(lambda: voc.import_dir(src, Path(d) / "out"), Path(d) / "out")


_seg = (st.lists(st.lists(st.floats(-5, 70, allow_nan=False), max_size=8), max_size=2)
        | st.fixed_dictionaries({"size": st.sampled_from([[48, 64], [2, 2], ["a", 1]]),
                                 "counts": st.text(alphabet="0123456789:;<=>?@ABCO[\\]^_`abz", max_size=10)
                                 | st.lists(st.integers(-3, 3072), max_size=4)}) | _json)
_ann = st.fixed_dictionaries({"image_id": st.sampled_from([1, 2, "1"]), "category_id": st.sampled_from([1, 9])},
                             optional={"segmentation": _seg, "bbox": st.lists(st.floats(-5, 70), max_size=5) | _json,
                                       "iscrowd": st.sampled_from([0, 1, "x"]), "instance_id": _json,
                                       "sorting_face": _json})
_coco = st.fixed_dictionaries({}, optional={
    "images": st.lists(st.fixed_dictionaries({"id": st.sampled_from([1, 1, 2])}, optional={
        "file_name": st.sampled_from(["a.png", "../a.png", "/a.png", "b.png"]) | _json, "width": _json,
        "camera": _json, "depth_file": _json}), max_size=2) | _json,
    "annotations": st.lists(_ann | _json, max_size=3) | _json,
    "categories": st.just([{"id": 1, "name": "box"}]) | _json})


@_FUZZ
@given(doc=_coco | _json)
def test_fuzz_coco(doc):
    with tempfile.TemporaryDirectory() as d:
        img = Path(d) / "images"
        img.mkdir()
        io.write_png(img / "a.png", capture()[0])
        f = Path(d) / "c.json"
        f.write_text(json.dumps(doc))
        _run_importer(lambda: coco.import_file(f, Path(d) / "out", images=img), Path(d) / "out")
        shutil.rmtree(Path(d) / "out", ignore_errors=True)
