"""What a new user found quietly wrong (issue 14): exports, validate's absent-field list, the stats plots."""
from __future__ import annotations

import json

import pytest

from parceldata import io
from parceldata.cli import main
from parceldata.validate import validate_dataset


def _scene_json(root, sid):
    return io.scene_dir(root, sid) / io.SCENE_JSON


@pytest.mark.parametrize("fmt,sub", [("coco", "inside.json"), ("yolo", "yolo"), ("labelme", "sub/lm")])
def test_export_into_a_dataset_folder_is_refused(toy_copy, fmt, sub, capsys):
    before = sorted(p.relative_to(toy_copy) for p in toy_copy.rglob("*"))
    assert main(["export", str(toy_copy), "--format", fmt, "--out", str(toy_copy / sub)]) == 1
    err = capsys.readouterr().err
    assert "inside the ParcelData dataset" in err and "--out" in err
    assert sorted(p.relative_to(toy_copy) for p in toy_copy.rglob("*")) == before


def test_export_into_another_dataset_is_refused(toy_dataset, toy_copy):
    assert main(["export", str(toy_dataset), "--format", "grayscale", "--out", str(toy_copy / "g")]) == 1
    assert not (toy_copy / "g").exists()


def test_re_export_needs_force(toy_dataset, tmp_path, capsys):
    out = tmp_path / "c.json"
    assert main(["export", str(toy_dataset), "--format", "coco", "--out", str(out)]) == 0
    out.write_text("{}")  # mark it: a refused export must leave the earlier file as it was
    assert main(["export", str(toy_dataset), "--format", "coco", "--out", str(out)]) == 1
    assert "pass --force" in capsys.readouterr().err
    assert out.read_text() == "{}"
    assert main(["export", str(toy_dataset), "--format", "coco", "--out", str(out), "--force"]) == 0
    assert json.loads(out.read_text())["images"]


def test_labelme_export_carries_the_split_in_flags(toy_dataset, tmp_path):
    from parceldata.exporters import labelme

    labelme.export(toy_dataset, tmp_path / "lm")
    ds = io.Dataset(toy_dataset)
    for name, ids in ds.manifest.splits.items():
        for sid in ids:
            doc = json.loads((tmp_path / "lm" / f"{sid}.json").read_text())
            assert doc["flags"] == {s: s == name for s in ("train", "val", "test")}


def test_validate_lists_every_null_field(toy_copy):
    """Nulling fields in one scene raises each field's 'not checked' count by exactly what was nulled."""
    base = validate_dataset(toy_copy).skipped
    p = _scene_json(toy_copy, "000000")
    d = json.loads(p.read_text())
    was_null = {"pick_order": int(d["pick_order"] is None), "files.depth_clean": int(d["files"]["depth_clean"] is None),
                "safe_to_pick": sum(q["safe_to_pick"] is None for q in d["parcels"]),
                "disturbance_if_removed": sum(q["disturbance_if_removed"] is None for q in d["parcels"])}
    d["pick_order"] = None
    d["files"]["depth_clean"] = None
    for parcel in d["parcels"]:
        parcel["safe_to_pick"] = None
        parcel["disturbance_if_removed"] = None
    p.write_text(json.dumps(d))
    rep = validate_dataset(toy_copy)
    assert rep.ok, rep.problems
    n = len(d["parcels"])
    now_null = {"pick_order": 1, "files.depth_clean": 1, "safe_to_pick": n, "disturbance_if_removed": n}
    for k, v in now_null.items():
        assert rep.skipped[k] == base.get(k, 0) - was_null[k] + v, k


def test_stats_plots_read_well(toy_dataset, tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from parceldata import stats

    figs = {}
    real_close = plt.close

    def keep(fig=None):
        if fig is not None:
            figs[fig.axes[0].get_title()] = fig

    monkeypatch.setattr(plt, "close", keep)
    parcels, scenes = stats.collect(toy_dataset)
    stats.plots(parcels, scenes, tmp_path)
    try:
        for title in ("parcels per category", "parcels per scene", "occlusion degree"):
            ticks = figs[title].axes[0].get_yticks()
            assert all(float(t).is_integer() for t in ticks), (title, ticks)  # counts: integer ticks
        per_scene = figs["parcels per scene"].axes[0]
        assert all(float(t).is_integer() for t in per_scene.get_xticks())
        bars = [r for r in per_scene.patches if r.get_height() > 0]
        assert bars and all(r.get_width() < 1.0 for r in bars)  # a gap between neighbouring bars
        assert "1 = fully visible" in figs["occlusion degree"].axes[0].get_xlabel()
        depth = figs["depth range per scene"].axes[0]
        labels = [t.get_text() for t in depth.get_xticklabels()]
        assert labels == io.Dataset(toy_dataset).scene_ids[: len(labels)] and labels
    finally:
        for f in figs.values():
            real_close(f)
