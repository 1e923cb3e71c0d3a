"""Import, append, merge and the Labelme round trip as a new user met them (issue 14, second part)."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from parceldata import io, labels, masks
from parceldata.cli import main
from parceldata.testing_captures import PARCELS, capture, write_k, write_labelme, write_masks
from parceldata.validate import validate_dataset


def _masks_cmd(src, out, *extra):
    return ["import", "masks", "--rgb", str(src / "rgb.png"), "--depth", str(src / "depth.png"),
            "--masks", str(src / "masks" / "*.png"), "--intrinsics", str(src / "K.json"), "--out", str(out), *extra]


def _tree(root):
    return sorted((p.relative_to(root), p.read_bytes() if p.is_file() else None) for p in root.rglob("*"))


# ---- 1. --append to a generated dataset ------------------------------------------------------------

def test_append_to_a_generated_dataset_is_refused(toy_copy, tmp_path, capsys):
    before = _tree(toy_copy)
    src = write_masks(tmp_path / "cap")
    assert main(_masks_cmd(src, toy_copy, "--append")) == 1
    err = capsys.readouterr().err
    assert "--append adds to imported datasets only; this is a generated dataset" in err
    assert f"parceldata merge {toy_copy} NEW --out MERGED" in err
    assert _tree(toy_copy) == before  # nothing written, manifest untouched


# ---- 3. depth in the wrong unit ----------------------------------------------------------------------

def test_centimetre_depth_is_refused_with_the_scale_that_fits(tmp_path, capsys):
    src = write_masks(tmp_path / "cap")
    _, d, _ = capture()
    cm = np.where(d > 0, np.rint(d / 10.0), 0).astype(np.uint16)  # the same depth in centimetres
    io.write_png(src / "depth.png", cm)
    med = float(np.median(cm[cm > 0]))
    assert 80 < med <= 100
    out = tmp_path / "out"
    assert main(_masks_cmd(src, out)) == 1
    err = capsys.readouterr().err
    assert "nearer than any depth camera reads (0.25 m)" in err and "depth.png" in err
    assert "pass --depth-scale 0.01" in err
    assert not out.exists()
    # With the suggested scale the same file imports, at metric depth (about 0.9 m, as in millimetres).
    assert main(_masks_cmd(src, out, "--depth-scale", "0.01")) == 0
    ds = io.Dataset(out)
    arr = ds.arrays(ds.scene(ds.scene_ids[0]))
    assert abs(np.median(arr.depth[arr.depth > 0]) - med * 10) <= 10
    assert validate_dataset(out).ok


def test_every_importer_refuses_centimetre_depth(tmp_path):
    from parceldata.errors import AnnotationError
    from parceldata.importers import labelme, voc
    from parceldata.testing_captures import write_voc

    lm = write_labelme(tmp_path / "lm")
    vc = write_voc(tmp_path / "voc")
    for folder in (lm, vc):
        d = io.read_image(folder / "depth" / "img0.png", field="depth", kind="depth")
        io.write_png(folder / "depth" / "img0.png", (d // 10).astype(np.uint16))
        write_k(folder / "K.json")
    with pytest.raises(AnnotationError, match="--depth-scale 0.01"):
        labelme.import_dir(lm, tmp_path / "o1", intrinsics=lm / "K.json")
    with pytest.raises(AnnotationError, match="--depth-scale 0.01"):
        voc.import_dir(vc, tmp_path / "o2", intrinsics=vc / "K.json")


# ---- 4. and 5. append totals, duplicates ------------------------------------------------------------

def test_append_reports_added_and_total_and_refuses_duplicates(tmp_path, capsys):
    a, b = write_masks(tmp_path / "a", seed=0), write_masks(tmp_path / "b", seed=1)
    out = tmp_path / "out"
    assert main(_masks_cmd(a, out)) == 0
    capsys.readouterr()
    assert main(_masks_cmd(b, out, "--append")) == 0
    text = capsys.readouterr().out
    assert "added scenes 1, parcels 3" in text and "(the dataset now has 2 scenes, 6 parcels)" in text
    m = io.read_manifest(out)
    assert (m.counts.scenes, m.counts.parcels) == (2, 6)

    # The same capture again, even copied elsewhere under another name: refused, nothing written.
    shutil.copytree(a, tmp_path / "a_copy")
    before = _tree(out)
    assert main(_masks_cmd(tmp_path / "a_copy", out, "--append")) == 1
    err = capsys.readouterr().err
    assert "already in the dataset as scene rgb" in err and "--allow-duplicates" in err
    assert _tree(out) == before
    assert main(_masks_cmd(tmp_path / "a_copy", out, "--append", "--allow-duplicates")) == 0
    assert io.read_manifest(out).counts.scenes == 3
    assert validate_dataset(out).ok


def test_one_import_with_the_same_capture_twice_is_refused_whole(tmp_path):
    from parceldata.errors import ParcelDataError
    from parceldata.importers import labelme

    src = write_labelme(tmp_path / "lm", depth=False)
    shutil.copy(src / "img0.json", src / "img1.json")  # a second file naming the same image
    with pytest.raises(ParcelDataError, match="already in the dataset as scene img0"):
        labelme.import_dir(src, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # the scene written before the refusal is gone


def test_scene_records_its_sources_and_hash(tmp_path):
    src = write_masks(tmp_path / "cap")
    out = tmp_path / "out"
    assert main(_masks_cmd(src, out)) == 0
    ds = io.Dataset(out)
    scene = ds.scene(ds.scene_ids[0])
    files = [src / "rgb.png", src / "depth.png"] + sorted((src / "masks").glob("*.png"))
    assert scene.source.importer == "masks"
    assert scene.source.files == tuple(str(f) for f in files)
    assert scene.source.content_hash == io.content_hash(files)


def test_merge_refuses_a_dataset_twice_and_repeated_scenes(toy_dataset, toy_copy, tmp_path, capsys):
    assert main(["merge", str(toy_dataset), str(toy_dataset), "--out", str(tmp_path / "m1")]) == 1
    assert "given twice" in capsys.readouterr().err
    assert not (tmp_path / "m1").exists()
    assert main(["merge", str(toy_dataset), str(toy_copy), "--out", str(tmp_path / "m2")]) == 1
    err = capsys.readouterr().err
    assert "repeats" in err and "same content hash" in err and "--allow-duplicates" in err
    assert main(["merge", str(toy_dataset), str(toy_copy), "--out", str(tmp_path / "m3"),
                 "--allow-duplicates"]) == 0
    assert io.read_manifest(tmp_path / "m3").counts.scenes == 2 * io.read_manifest(toy_dataset).counts.scenes


def test_merge_of_two_imports_of_one_capture_is_refused(tmp_path, capsys):
    src = write_masks(tmp_path / "cap")
    assert main(_masks_cmd(src, tmp_path / "a")) == 0
    assert main(_masks_cmd(src, tmp_path / "b")) == 0
    assert main(["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "m")]) == 1
    assert "repeats" in capsys.readouterr().err


# ---- 6. import masks: empty masks and the instance ids ------------------------------------------------

def test_empty_mask_warns_and_instance_ids_are_recorded(tmp_path, capsys):
    src = write_masks(tmp_path / "cap")
    io.write_png(src / "masks" / "003_box.png", np.zeros(capture()[2][0].shape, np.uint8))
    out = tmp_path / "out"
    assert main(_masks_cmd(src, out)) == 0
    cap = capsys.readouterr()
    assert "003_box.png: the mask is all zero" in cap.err
    assert "empty masks skipped 1" in cap.out
    ds = io.Dataset(out)
    scene = ds.scene(ds.scene_ids[0])
    inst = io.read_image(io.scene_dir(out, scene.scene_id) / scene.files.instances, field="instances",
                         kind="instances")
    mapping = scene.source.instances
    assert sorted(mapping.values()) == sorted(p.instance_id for p in scene.parcels) == [1, 2, 3]
    for k, (cat, _, _) in enumerate(PARCELS):
        name = str(src / "masks" / f"{k:03d}_{cat}.png")
        file_mask = np.asarray(capture()[2][k])
        iid = mapping[name]
        # Each file's pixels carry its recorded id (the masks do not overlap).
        assert (inst[file_mask] == iid).all()
        assert next(p for p in scene.parcels if p.instance_id == iid).category == cat
    assert scene.source.dropped == {str(src / "masks" / "003_box.png"): "the mask is all zero"}


# ---- 7. and 8. the Labelme round trip: keypoints and split ------------------------------------------------

def _pred_from(out):
    """Predictions with keypoints, from the dataset's own labels (as a keypoint model would give)."""
    from parceldata.exporters.coco import image_id_map

    ds = io.Dataset(out)
    ids = image_id_map(ds)
    preds = []
    for sid in ds.scene_ids:
        for p in ds.scene(sid).parcels:
            kp = [x for k in p.keypoints for x in (k.u, k.v, 2)]
            preds.append({"image_id": ids[sid], "category_id": 1 + ("box", "pouch", "envelope",
                                                                       "bubble_mailer").index(p.category),
                          "score": 0.9, "bbox": list(p.bbox), "keypoints": kp})
    return preds


def test_prelabel_keypoint_corrections_are_imported(tmp_path):
    src = write_labelme(tmp_path / "lm")
    write_k(src / "K.json")
    real = tmp_path / "real"
    assert main(["import", "labelme", str(src), "--intrinsics", str(src / "K.json"), "--out", str(real)]) == 0
    (tmp_path / "pred.json").write_text(json.dumps(_pred_from(real)))
    pre = tmp_path / "pre"
    assert main(["prelabel", "--pred", str(tmp_path / "pred.json"), "--data", str(real), "--out", str(pre)]) == 0
    # A person corrects the box's keypoints in Labelme: moves each 1 px right and 1 px down.
    doc_path = next(pre.glob("*.json"))
    doc = json.loads(doc_path.read_text())
    box_gid = next(s["group_id"] for s in doc["shapes"] if s["label"] == "box")
    moved = {}
    for s in doc["shapes"]:
        if s["shape_type"] == "point" and s["group_id"] == box_gid:
            s["points"] = [[s["points"][0][0] + 1.0, s["points"][0][1] + 1.0]]
            moved[s["label"]] = tuple(s["points"][0])
    assert sorted(moved) == ["p1", "p2", "p3", "p4"]
    doc_path.write_text(json.dumps(doc))
    back = tmp_path / "back"
    assert main(["import", "labelme", str(pre), "--out", str(back)]) == 0
    ds = io.Dataset(back)
    scene = ds.scene(ds.scene_ids[0])
    box = next(p for p in scene.parcels if p.category == "box")
    got = [(k.u, k.v) for k in box.keypoints]
    want = labels.order_corners(np.array([moved[n] for n in ("p1", "p2", "p3", "p4")]))
    np.testing.assert_allclose(got, want)
    face = masks.decode(box.sorting_face.visible)
    for k in box.keypoints:  # visibility from the visible face, as for derived keypoints
        assert k.visibility == (2 if face[int(round(k.v)), int(round(k.u))] else 1)
    assert scene.source.instances[f"group_id {box_gid}"] == box.instance_id
    assert validate_dataset(back).ok


def test_labelme_reimport_keeps_each_scenes_split(toy_dataset, tmp_path):
    assert main(["export", str(toy_dataset), "--format", "labelme", "--out", str(tmp_path / "lm")]) == 0
    assert main(["import", "labelme", str(tmp_path / "lm"), "--out", str(tmp_path / "back")]) == 0
    want = io.read_manifest(toy_dataset).splits
    assert len(want) > 1
    assert io.read_manifest(tmp_path / "back").splits == want
    # An explicit --split wins over the flags.
    assert main(["import", "labelme", str(tmp_path / "lm"), "--out", str(tmp_path / "val"), "--split", "val"]) == 0
    assert list(io.read_manifest(tmp_path / "val").splits) == ["val"]


def test_labelme_flags_with_two_splits_are_refused(tmp_path):
    from parceldata.errors import AnnotationError
    from parceldata.importers import labelme

    src = write_labelme(tmp_path / "lm", depth=False)
    doc = json.loads((src / "img0.json").read_text())
    doc["flags"] = {"train": True, "val": True}
    (src / "img0.json").write_text(json.dumps(doc))
    with pytest.raises(AnnotationError, match="more than one split: train, val"):
        labelme.import_dir(src, tmp_path / "out")
