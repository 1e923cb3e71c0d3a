"""export --format yolo: detect/segment/pose layouts; YOLO boxes read back match the COCO boxes."""

from __future__ import annotations

import numpy as np
import yaml

from parceldata import io, masks
from parceldata.cli import main
from parceldata.schema import CATEGORIES


def _read(path):
    return [list(map(float, line.split())) for line in path.read_text().splitlines() if line.strip()]


def test_yolo_round_trip(toy_dataset, tmp_path):
    out = tmp_path / "yolo"
    assert main(["export", str(toy_dataset), "--format", "yolo", "--out", str(out)]) == 0
    ds = io.Dataset(toy_dataset)
    for task in ("detect", "segment", "pose"):
        data = yaml.safe_load((out / task / "data.yaml").read_text())
        assert data["names"] == dict(enumerate(CATEGORIES))
        assert (out / task / data["train"]).is_dir() and (out / task / data["val"]).is_dir()
    assert yaml.safe_load((out / "pose" / "data.yaml").read_text())["kpt_shape"] == [4, 3]
    for split, ids in ds.manifest.splits.items():
        for sid in ids:
            scene = ds.scene(sid)
            w, h = scene.camera.width, scene.camera.height
            parcels = [p for p in scene.parcels if p.area > 0]
            det = _read(out / "detect" / "labels" / split / f"{sid}.txt")
            assert (out / "detect" / "images" / split / f"{sid}.png").is_file()
            assert len(det) == len(parcels)
            for row, p in zip(det, parcels):
                cls, cx, cy, bw, bh = row
                assert int(cls) == CATEGORIES.index(p.category)
                back = ((cx - bw / 2) * w, (cy - bh / 2) * h, bw * w, bh * h)
                assert np.allclose(back, p.bbox, atol=1e-3)
            for row, p in zip(_read(out / "pose" / "labels" / split / f"{sid}.txt"), parcels):
                kp = np.array(row[5:]).reshape(4, 3)
                for (u, v, s), k in zip(kp, p.keypoints):
                    if s > 0:
                        assert abs(u * w - 0.5 - k.u) < 1e-3 and abs(v * h - 0.5 - k.v) < 1e-3 and s == k.visibility
            for row, p in zip(_read(out / "segment" / "labels" / split / f"{sid}.txt"), parcels):
                poly = np.array(row[1:]).reshape(-1, 2) * [w, h] - 0.5
                m = masks.decode(p.visible_mask)
                # Every polygon vertex is a boundary pixel of the visible mask.
                r, c = np.rint(poly[:, 1]).astype(int), np.rint(poly[:, 0]).astype(int)
                assert m[r, c].all()


def test_yolo_single_task_and_refuses_foreign_folder(toy_dataset, tmp_path):
    out = tmp_path / "y"
    assert main(["export", str(toy_dataset), "--format", "yolo", "--task", "detect", "--out", str(out)]) == 0
    assert (out / "data.yaml").is_file() and not (out / "pose").exists()
    # an earlier export is replaced only on request (issue 14)
    assert main(["export", str(toy_dataset), "--format", "yolo", "--task", "detect", "--out", str(out)]) == 1
    assert (out / "data.yaml").is_file()
    assert main(["export", str(toy_dataset), "--format", "yolo", "--task", "detect", "--out", str(out),
                 "--force"]) == 0
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert main(["export", str(toy_dataset), "--format", "yolo", "--out", str(other)]) == 1
    assert (other / "keep.txt").read_text() == "mine"
