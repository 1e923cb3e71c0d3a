"""import labelme: the hand-made fixture, faces, groups, imageData, and absent fields without depth."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from parceldata import io, masks
from parceldata.cli import main
from parceldata.errors import AnnotationError
from parceldata.importers import labelme
from parceldata.testing_captures import K_JSON, PARCELS, capture, poly_mask, write_k, write_labelme
from parceldata.validate import validate_dataset


def test_labelme_with_depth_validates_and_keeps_polygons(tmp_path):
    src = write_labelme(tmp_path / "lm", face=True)
    out = tmp_path / "out"
    assert main(["import", "labelme", str(src), "--intrinsics", str(write_k(tmp_path / "K.json")),
                 "--out", str(out)]) == 0
    report = validate_dataset(out)
    assert report.ok, [str(p) for p in report.problems]
    ds = io.Dataset(out)
    scene = ds.scene(ds.scene_ids[0])
    assert ds.manifest.source.kind == "import" and scene.conditions.layout == "real" and scene.seed is None
    assert [p.category for p in scene.parcels] == [c for c, _, _ in PARCELS]
    assert [p.instance_id for p in scene.parcels] == [1, 2, 3]  # Labelme group ids kept
    for p, (_, poly, _) in zip(scene.parcels, PARCELS):
        assert (masks.decode(p.visible_mask) == poly_mask(poly)).all()
        assert p.grasp.point_cam is not None and p.sorting_face.normal_cam is not None
    box = scene.parcels[0]
    assert box.sorting_face.source == "annotated"
    assert scene.parcels[1].sorting_face.source == "ransac_rect"
    arrays = ds.arrays(scene)
    assert arrays.depth is not None and arrays.depth.dtype == np.uint16
    assert "amodal_mask" in ds.manifest.absent_fields and "pose_world" in ds.manifest.absent_fields


def test_labelme_without_depth_marks_3d_absent(tmp_path):
    src = write_labelme(tmp_path / "lm", depth=False, n_images=2)
    summary = labelme.import_dir(src, tmp_path / "out")
    assert summary["scenes"] == 2 and summary["parcels"] == 6
    assert validate_dataset(tmp_path / "out").ok
    m = io.read_manifest(tmp_path / "out")
    for f in ("grasp.point_cam", "grasp.normal_cam", "grasp.euler_deg", "sorting_face.normal_cam"):
        assert f in m.absent_fields
    scene = io.Dataset(tmp_path / "out").scene("img0")
    assert scene.files.depth is None and scene.camera.model == "nominal"
    assert all(p.grasp.point_cam is None for p in scene.parcels)


def test_labelme_groups_rectangles_and_image_data(tmp_path):
    rgb, _, _ = capture()
    src = tmp_path / "lm"
    src.mkdir()
    png = io.encode_png(rgb)
    shapes = [
        {"label": "Box", "points": [[2, 2], [20, 2], [20, 10], [2, 10]], "group_id": 5, "shape_type": "polygon"},
        {"label": "box", "points": [[2, 14], [20, 14], [20, 20], [2, 20]], "group_id": 5, "shape_type": "polygon"},
        {"label": "carton", "points": [[30, 30], [50, 40]], "group_id": None, "shape_type": "rectangle"},
        # a point that is not a keypoint (p1..p4 are imported as keypoints, issue 14)
        {"label": "centre", "points": [[3, 3]], "group_id": 5, "shape_type": "point"},
    ]
    doc = {"shapes": shapes, "imagePath": "missing.png", "imageData": base64.b64encode(png).decode()}
    (src / "a.json").write_text(json.dumps(doc))
    write_k(src / "K.json")  # not a Labelme file: skipped
    s = labelme.import_dir(src, tmp_path / "out", label_map={"carton": "pouch"})
    assert s["parcels"] == 2 and s["skipped shapes"] == 1 and s["other json files"] == 1
    scene = io.Dataset(tmp_path / "out").scene("a")
    (grouped,) = [p for p in scene.parcels if p.category == "box"]
    assert grouped.category == "box" and grouped.area == 19 * 9 + 19 * 7
    rect = [p for p in scene.parcels if p.category == "pouch"][0]
    assert rect.bbox == (30.0, 30.0, 21.0, 11.0)
    with pytest.raises(AnnotationError, match="not a parcel category"):
        labelme.import_dir(src, tmp_path / "out2")


def test_labelme_intrinsics_size_mismatch(tmp_path):
    src = write_labelme(tmp_path / "lm")
    bad = tmp_path / "K.json"
    bad.write_text(json.dumps({**K_JSON, "width": 640}))
    with pytest.raises(AnnotationError, match="intrinsics are for 640x48"):
        labelme.import_dir(src, tmp_path / "out", intrinsics=bad)
    with pytest.raises(AnnotationError, match="no camera intrinsics"):
        labelme.import_dir(src, tmp_path / "out3")


def test_append_adds_scenes(tmp_path):
    a = write_labelme(tmp_path / "a", depth=False)
    out = tmp_path / "out"
    labelme.import_dir(a, out)
    with pytest.raises(Exception, match="already holds a dataset"):
        labelme.import_dir(a, out)
    labelme.import_dir(a, out, append=True, split="val", allow_duplicates=True)  # the same capture again
    m = io.read_manifest(out)
    assert m.splits == {"train": ["img0"], "val": ["img0_2"]} and m.counts.parcels == 6
    assert validate_dataset(out).ok
