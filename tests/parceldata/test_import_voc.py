"""import voc: LabelImg boxes, 1-based coordinates, depth paint order."""

from __future__ import annotations

import numpy as np

from parceldata import io
from parceldata.importers import voc
from parceldata.testing_captures import PARCELS, write_k, write_voc
from parceldata.validate import validate_dataset


def test_voc_boxes_with_depth(tmp_path):
    src = write_voc(tmp_path / "voc")
    s = voc.import_dir(src, tmp_path / "out", intrinsics=write_k(tmp_path / "K.json"))
    assert s == {"scenes": 1, "parcels": 3, "absent fields": s["absent fields"]}
    r = validate_dataset(tmp_path / "out")
    assert r.ok, [str(p) for p in r.problems]
    scene = io.Dataset(tmp_path / "out").scene("img0")
    by_cat = {p.category: p for p in scene.parcels}
    # The box parcel's box does not overlap the others: its visible mask is exactly its VOC box.
    (x0, y0), (x1, y1) = PARCELS[0][1].min(axis=0), PARCELS[0][1].max(axis=0)
    assert by_cat["box"].bbox == (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
    assert by_cat["box"].sorting_face.normal_cam is not None


def test_overlapping_boxes_go_to_the_nearer_parcel(tmp_path):
    from parceldata.importers.capture import Annotated, order_by_depth

    depth = np.full((20, 30), 1000, np.uint16)
    near = np.zeros((20, 30), bool)
    near[2:12, 2:14] = True
    far = np.zeros((20, 30), bool)
    far[5:18, 8:28] = True
    depth[far] = 900
    depth[near] = 800
    order = order_by_depth([Annotated("box", near), Annotated("pouch", far)], depth)
    assert [a.category for a in order] == ["pouch", "box"]  # far painted first, the near one on top
    order = order_by_depth([Annotated("box", near), Annotated("pouch", far)], None)
    assert [a.category for a in order] == ["pouch", "box"]  # without depth: larger first


def test_voc_without_depth(tmp_path):
    src = write_voc(tmp_path / "voc", depth=False)
    voc.import_dir(src, tmp_path / "out")
    assert validate_dataset(tmp_path / "out").ok
    assert "grasp.point_cam" in io.read_manifest(tmp_path / "out").absent_fields
