"""view --rrd: a recording that `rerun rrd verify` accepts and that holds the documented entity paths."""

from __future__ import annotations

from parceldata.cli import main

ENTITIES = ["/world", "/world/camera", "/world/camera/image", "/world/camera/image/rgb",
            "/world/camera/image/depth", "/world/camera/image/instances", "/world/camera/image/regions",
            "/world/camera/image/gt/boxes", "/world/camera/image/gt/keypoints/1", "/world/points",
            "/world/gt/grasps", "/world/gt/parcels"]


def test_view_rrd_verifies_and_has_entities(toy_dataset, tmp_path, capsys, rerun_cli):
    rrd = tmp_path / "toy.rrd"
    assert main(["view", str(toy_dataset), "--all", "--rrd", str(rrd)]) == 0
    assert "wrote 3 scenes" in capsys.readouterr().out
    v = rerun_cli("rrd", "verify", str(rrd))
    assert v.returncode == 0, v.stderr
    p = rerun_cli("rrd", "print", str(rrd))
    assert p.returncode == 0, p.stderr
    for e in ENTITIES:
        assert e in p.stdout, e
    for arch in ("Pinhole", "DepthImage", "SegmentationImage", "AnnotationContext", "Boxes2D", "Points2D",
                 "Points3D", "Arrows3D", "Boxes3D", "Transform3D", "Image"):
        assert arch in p.stdout, arch
    assert "index_name: scene" in rerun_cli("rrd", "print", "-vv", str(rrd)).stdout  # the scene timeline


def test_view_unknown_scene_and_no_display(toy_dataset, tmp_path, capsys, monkeypatch):
    assert main(["view", str(toy_dataset), "--scene", "nope", "--rrd", str(tmp_path / "x.rrd")]) == 1
    assert "no scene 'nope'" in capsys.readouterr().err
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(toy_dataset)]) == 1
    assert "--rrd" in capsys.readouterr().err


def test_log_predictions_next_to_gt(toy_dataset, tmp_path, rerun_cli):
    import rerun as rr

    from parceldata import io
    from parceldata.viz import rerun_log

    ds = io.Dataset(toy_dataset)
    scene = ds.scene(ds.scene_ids[0])
    rec = rerun_log.new_recording(recording_id="t")
    rec.save(tmp_path / "p.rrd")
    rerun_log.log_static(rec)
    rerun_log.log_scene(rec, scene, ds.arrays(scene), step=0)
    p = scene.parcels[0]
    pred = [{"image_id": 1, "category_id": 1, "score": 0.9, "bbox": list(p.bbox),
             "keypoints": [x for k in p.keypoints for x in (k.u, k.v, 2)],
             "grasp": {"point_cam": list(p.grasp.point_cam), "normal_cam": list(p.grasp.normal_cam)}}]
    rerun_log.log_predictions(rec, scene, pred)
    rec.flush()
    rec.disconnect()
    assert isinstance(rr.__version__, str)
    out = rerun_cli("rrd", "print", str(tmp_path / "p.rrd")).stdout
    for e in ("/world/camera/image/pred/boxes", "/world/camera/image/pred/keypoints/0", "/world/pred/grasps"):
        assert e in out
