"""import masks: per-instance PNGs + depth + intrinsics, one capture and many, through the CLI."""

from __future__ import annotations

import json

import numpy as np

from parceldata import camera, io, masks
from parceldata.cli import main
from parceldata.testing_captures import K_JSON, PARCELS, capture, write_masks
from parceldata.validate import validate_dataset


def test_masks_one_capture_cli(tmp_path, capsys):
    src = write_masks(tmp_path / "cap")
    out = tmp_path / "out"
    rc = main(["import", "masks", "--rgb", str(src / "rgb.png"), "--depth", str(src / "depth.png"),
               "--masks", str(src / "masks" / "*.png"), "--intrinsics", str(src / "K.json"), "--out", str(out)])
    assert rc == 0 and "parcels 3" in capsys.readouterr().out
    r = validate_dataset(out)
    assert r.ok, [str(p) for p in r.problems]
    scene = io.Dataset(out).scene("rgb")
    assert sorted(p.category for p in scene.parcels) == sorted(c for c, _, _ in PARCELS)
    _, depth, ms = capture()
    a = io.Dataset(out).arrays(scene)
    assert (a.depth == depth).all()
    for p in scene.parcels:
        assert any((masks.decode(p.visible_mask) == m).all() for m in ms)
        # Every parcel top is a tilted plane: z = z0 + 3 mm/px in u and 1.5 mm/px in v.
        n = np.array(p.sorting_face.normal_cam)
        assert n[2] < -0.9 and n[0] > 0.1 and n[1] > 0.05


def test_masks_depth_scale_and_pose(tmp_path):
    src = write_masks(tmp_path / "cap")
    _, depth, _ = capture()
    io.write_png(src / "depth_01mm.png", (depth.astype(np.uint32) * 10).clip(0, 65535).astype(np.uint16))
    T = camera.look_at(np.array([0.0, 0.0, 1.2]), np.zeros(3))
    (src / "T.json").write_text(json.dumps({"T_world_cam": T.tolist()}))
    out = tmp_path / "out"
    assert main(["import", "masks", "--rgb", str(src / "rgb.png"), "--depth", str(src / "depth_01mm.png"),
                 "--depth-scale", "0.0001", "--masks", str(src / "masks" / "*.png"), "--intrinsics",
                 str(src / "K.json"), "--T-world-cam", str(src / "T.json"), "--out", str(out)]) == 0
    ds = io.Dataset(out)
    scene = ds.scene("rgb")
    assert (ds.arrays(scene).depth == depth).all()  # converted back to millimetres
    assert scene.conditions.camera_tilt_deg < 1e-6
    assert all(p.sorting_face.normal_world is not None for p in scene.parcels)
    assert validate_dataset(out).ok


def test_masks_many_captures_with_stem(tmp_path):
    root = tmp_path / "caps"
    for i, name in enumerate(("a", "b")):
        src = write_masks(tmp_path / name, seed=i)
        (root / "rgb").mkdir(parents=True, exist_ok=True)
        (src / "rgb.png").rename(root / "rgb" / f"{name}.png")
        (root / "depth").mkdir(exist_ok=True)
        (src / "depth.png").rename(root / "depth" / f"{name}.png")
        (root / "masks").mkdir(exist_ok=True)
        for m in (src / "masks").iterdir():
            m.rename(root / "masks" / f"{name}_{m.name}")
    (root / "K.json").write_text(json.dumps(K_JSON))
    out = tmp_path / "out"
    assert main(["import", "masks", "--rgb", str(root / "rgb"), "--masks", str(root / "masks" / "{stem}_*.png"),
                 "--depth", str(root / "depth" / "{stem}.png"), "--intrinsics", str(root / "K.json"),
                 "--out", str(out)]) == 0
    m = io.read_manifest(out)
    assert m.splits == {"train": ["a", "b"]} and m.counts.parcels == 6
    assert validate_dataset(out).ok
