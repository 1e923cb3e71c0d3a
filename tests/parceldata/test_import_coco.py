"""import coco: the lead's COCO export read back (boxes match), and a plain standard COCO file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from parceldata import io, masks
from parceldata.errors import AnnotationError
from parceldata.exporters import coco as coco_export
from parceldata.importers import coco
from parceldata.testing_captures import PARCELS, H, W, capture, poly_mask
from parceldata.validate import validate_dataset


def test_coco_export_import_round_trip_boxes(toy_dataset, tmp_path):
    f = tmp_path / "coco.json"
    coco_export.export(toy_dataset, f)
    s = coco.import_file(f, tmp_path / "back", images=toy_dataset)
    r = validate_dataset(tmp_path / "back")
    assert r.ok, [str(p) for p in r.problems]
    a, b = io.Dataset(toy_dataset), io.Dataset(tmp_path / "back")
    assert sorted(b.scene_ids) == sorted(a.scene_ids) and s["scenes"] == len(a.scene_ids)
    for sid in a.scene_ids:
        pa = {p.instance_id: p for p in a.scene(sid).parcels if p.area > 0}
        pb = {p.instance_id: p for p in b.scene(sid).parcels}
        assert set(pa) == set(pb)
        for iid in pa:
            assert pb[iid].bbox == pa[iid].bbox and pb[iid].category == pa[iid].category
            assert pb[iid].visible_mask == pa[iid].visible_mask
            assert pb[iid].sorting_face.source == "annotated"  # complete face from the export
        sb = b.scene(sid)
        assert sb.camera.K == a.scene(sid).camera.K and sb.files.depth is not None
    # And the re-exported COCO boxes equal the first export's (through pycocotools).
    f2 = tmp_path / "coco2.json"
    coco_export.export(tmp_path / "back", f2)
    g1, g2 = COCO(str(f)), COCO(str(f2))
    key = {im["id"]: im["scene_id"] for im in g1.dataset["images"]}
    key2 = {im["id"]: im["scene_id"] for im in g2.dataset["images"]}
    boxes1 = sorted((key[x["image_id"]], x["instance_id"], tuple(x["bbox"])) for x in g1.dataset["annotations"])
    boxes2 = sorted((key2[x["image_id"]], x["instance_id"], tuple(x["bbox"])) for x in g2.dataset["annotations"])
    assert boxes1 == boxes2


def _standard_coco(tmp_path, segs):
    rgb, _, _ = capture()
    (tmp_path / "images").mkdir()
    io.write_png(tmp_path / "images" / "a.png", rgb)
    doc = {"images": [{"id": 7, "file_name": "a.png", "width": W, "height": H}],
           "categories": [{"id": 1, "name": "box"}, {"id": 2, "name": "parcel bag"}],
           "annotations": [{"id": i + 1, "image_id": 7, "category_id": 1 + (i % 2), "iscrowd": 0, **seg}
                           for i, seg in enumerate(segs)]}
    f = tmp_path / "instances.json"
    f.write_text(json.dumps(doc))
    return f


def test_standard_coco_polygons_rle_and_bbox(tmp_path):
    poly0 = PARCELS[0][1]
    # COCO polygons measure pixel edges: a pixel-centre polygon shifted by +0.5 covers the same pixels.
    seg0 = {"segmentation": [(poly0 + 0.5).ravel().tolist()]}
    m1 = poly_mask(PARCELS[1][1])
    rle = mask_utils.encode(np.asfortranarray(m1.astype(np.uint8)))
    seg1 = {"segmentation": {"size": [H, W], "counts": rle["counts"].decode()}}
    seg2 = {"segmentation": [], "bbox": [10.0, 30.0, 20.0, 10.0]}
    f = _standard_coco(tmp_path, [seg0, seg1, seg2])
    s = coco.import_file(f, tmp_path / "out", images=tmp_path / "images", label_map={"parcel bag": "pouch"})
    assert s["parcels"] == 3
    assert validate_dataset(tmp_path / "out").ok
    scene = io.Dataset(tmp_path / "out").scene("a")
    got = {p.instance_id: p for p in scene.parcels}
    ref0 = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(seg0["segmentation"], H, W))).astype(bool)
    assert (masks.decode(got[1].visible_mask) == ref0).all()
    assert (masks.decode(got[2].visible_mask) == m1).all()
    assert got[3].bbox == (10.0, 30.0, 20.0, 10.0)


def test_corrupt_rle_is_refused_before_pycocotools(tmp_path):
    f = _standard_coco(tmp_path, [{"segmentation": {"size": [H, W], "counts": "zzzzzzzzzz"}}])
    with pytest.raises(AnnotationError, match="corrupt RLE") as e:
        coco.import_file(f, tmp_path / "out", images=tmp_path / "images", label_map={"parcel bag": "pouch"})
    assert "instances.json" in str(e.value) and "annotations[0].segmentation" in str(e.value)


def test_rle_string_decoder_matches_pycocotools():
    rng = np.random.default_rng(0)
    for _ in range(20):
        m = rng.random((17, 23)) < rng.random()
        rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        runs = coco._rle_string_counts(rle["counts"].decode())
        assert sum(runs) == m.size
        # Re-encode the runs with pycocotools' uncompressed form and compare masks.
        back = mask_utils.decode(mask_utils.frPyObjects({"size": [17, 23], "counts": runs}, 17, 23))
        assert (back.astype(bool) == m).all()
