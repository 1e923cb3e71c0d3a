"""export --format labelme, then import labelme: the same polygons and masks come back."""

from __future__ import annotations

import json

from parceldata import io, masks
from parceldata.exporters import labelme as lm_export
from parceldata.importers import labelme as lm_import
from parceldata.validate import validate_dataset


def _polys(doc, label_filter):
    return sorted((s["group_id"], json.dumps(s["points"])) for s in doc["shapes"] if label_filter(s["label"]))


def test_labelme_round_trip(toy_dataset, tmp_path):
    s = lm_export.export(toy_dataset, tmp_path / "lm")
    assert s["images"] == 3
    back = tmp_path / "back"
    lm_import.import_dir(tmp_path / "lm", back)
    r = validate_dataset(back)
    assert r.ok, [str(p) for p in r.problems]
    lm_export.export(back, tmp_path / "lm2")
    a, b = io.Dataset(toy_dataset), io.Dataset(back)
    for sid in a.scene_ids:
        d1 = json.loads((tmp_path / "lm" / f"{sid}.json").read_text())
        d2 = json.loads((tmp_path / "lm2" / f"{sid}.json").read_text())
        assert _polys(d1, lambda x: x != "face") == _polys(d2, lambda x: x != "face")
        assert d1["parceldata"]["K"] == d2["parceldata"]["K"]
        pa = {p.instance_id: p for p in a.scene(sid).parcels if p.area > 0}
        pb = {p.instance_id: p for p in b.scene(sid).parcels}
        assert set(pa) == set(pb)
        for iid, p in pa.items():
            ma, mb = masks.decode(p.visible_mask), masks.decode(pb[iid].visible_mask)
            assert (ma & mb).sum() / (ma | mb).sum() > 0.98
            assert pb[iid].category == p.category and pb[iid].sorting_face.source == "annotated"
        assert b.scene(sid).files.depth is not None  # depth travelled with the export
