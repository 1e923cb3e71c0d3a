"""The core readers of parceldata.formats: every malformed file gives a FormatError naming the file and
the field, written files read back, and the one manifest builder gives one shape for every producer."""

from __future__ import annotations

import json

import numpy as np
import pytest
from parceldata.synth.runner import SceneSummary

from parceldata import camera, io
from parceldata.errors import FormatError
from parceldata.formats import camerafile, latency, manifest, picklog
from parceldata.importers import labelme
from parceldata.schema import CATEGORIES, Grasp
from parceldata.testing_captures import write_labelme


def _write(path, obj):
    path.write_text(json.dumps(obj))
    return path


GOOD_PICK = {"picked": 1, "success": True, "boxes_before": {"1": [0, 0, 2, 2], "2": [5, 5, 2, 2]},
             "boxes_after": {"2": [5, 5, 2, 2]}}


@pytest.mark.parametrize("log, field", [
    ([], "rounds"),
    ({"rounds": [{"n_parcels": "2", "picks": []}]}, "rounds[0]"),
    ({"rounds": [{"n_parcels": 2, "picks": [{"picked": 1}]}]}, "rounds[0].picks[0]"),
    ({"rounds": [{"n_parcels": 2, "picks": [{**GOOD_PICK, "success": 1}]}]}, "rounds[0].picks[0].success"),
    ({"rounds": [{"n_parcels": 2, "picks": [{**GOOD_PICK, "boxes_after": {"x": [0, 0, 1, 1]}}]}]},
     "rounds[0].picks[0].boxes_after"),
    ({"rounds": [{"n_parcels": 2, "picks": [{**GOOD_PICK, "boxes_before": {"1": [0, 0, 1]}}]}]},
     "rounds[0].picks[0].boxes_before"),
    ({"rounds": [{"n_parcels": 0, "picks": [GOOD_PICK]}]}, "rounds[0]"),  # 1 success of 0 parcels
])
def test_malformed_pick_log_names_file_and_field(tmp_path, log, field):
    path = _write(tmp_path / "log.json", log)
    with pytest.raises(FormatError) as e:
        picklog.read_pick_log(path)
    assert e.value.field == field and e.value.file == str(path)


def test_pick_log_round_trip(tmp_path):
    log = {"rounds": [{"n_parcels": 3, "picks": [GOOD_PICK, {**GOOD_PICK, "success": False}]}]}
    rounds = picklog.parse_pick_log(log, file="x.json")
    assert rounds[0].sorted == 1
    assert rounds[0].picks[0].boxes_before == {1: [0.0, 0.0, 2.0, 2.0], 2: [5.0, 5.0, 2.0, 2.0]}
    picklog.write_pick_log(tmp_path / "log.json", rounds)
    assert picklog.read_pick_log(tmp_path / "log.json") == rounds


@pytest.mark.parametrize("doc, field", [
    ({"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 31.5}, "cy"),
    ({"width": 64, "height": 48, "fx": 50, "fy": True, "cx": 31.5, "cy": 23.5}, "fy"),
    ({"width": 64.0, "height": 48, "fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5}, "width"),
    ({"width": 64, "height": 0, "fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5}, "height"),
    ({"width": 64, "height": 48, "K": [[50, 0, 31.5], [0, 50, 23.5]]}, "K"),
    ({"width": 64, "height": 48, "fx": -5, "fy": 50, "cx": 31.5, "cy": 23.5}, "fx"),
])
def test_malformed_intrinsics_name_file_and_field(tmp_path, doc, field):
    path = _write(tmp_path / "K.json", doc)
    with pytest.raises(FormatError) as e:
        camerafile.read_intrinsics(path)
    assert e.value.field == field and e.value.file == str(path)


def test_malformed_pose_names_file_and_field(tmp_path):
    T = np.eye(4)
    T[0, 0] = 2.0  # not a rotation
    for doc in (T.tolist(), {"T_world_cam": T.tolist()}, {"T_world_cam": [[1, 0, 0, 0]]}, {"pose": np.eye(4).tolist()}):
        path = _write(tmp_path / "T.json", doc)
        with pytest.raises(FormatError) as e:
            camerafile.read_pose(path)
        assert e.value.field == "T_world_cam" and e.value.file == str(path)


def test_camera_files_round_trip(tmp_path):
    K = camera.intrinsics(100.0, 110.0, 31.5, 23.5)
    T = camera.look_at(np.array([0.3, -0.2, 1.0]), np.zeros(3))
    camerafile.write_intrinsics(tmp_path / "K.json", K, 64, 48)
    camerafile.write_pose(tmp_path / "T.json", T)
    K2, K_size, T2 = camerafile.read_camera_files(tmp_path / "K.json", tmp_path / "T.json")
    np.testing.assert_array_equal(K2, K)
    np.testing.assert_array_equal(T2, T)
    assert K_size == (64, 48)
    # The fx/fy/cx/cy form gives the same K as the matrix form.
    _write(tmp_path / "K2.json", {"width": 64, "height": 48, "fx": 100, "fy": 110, "cx": 31.5, "cy": 23.5})
    np.testing.assert_array_equal(camerafile.read_intrinsics(tmp_path / "K2.json")[0], K)


def test_malformed_latency_record_names_field(tmp_path):
    rec = {"median_ms": 12.5, "fps": 80.0, "runs": 10, "warmup": 2, "batch_size": 1, "threads": 2,
           "device": "cpu", "input_size": [3, 64, 64]}
    assert latency.read_latency_record(_write(tmp_path / "l.json", rec))["median_ms"] == 12.5
    for bad, field in (({k: v for k, v in rec.items() if k != "fps"}, "fps"), ({**rec, "median_ms": -1}, "median_ms")):
        path = _write(tmp_path / "l.json", bad)
        with pytest.raises(FormatError) as e:
            latency.read_latency_record(path)
        assert e.value.field == field and e.value.file == str(path)


def test_absent_fields_are_dotted_for_nested_and_skip_children_of_absent_parents(toy_dataset):
    ds = io.Dataset(toy_dataset)
    parcels = [p for s in ds.scenes() for p in s.parcels]
    assert manifest.absent_fields(manifest.present_fields(parcels), len(parcels)) == (
        "disturbance_if_removed", "safe_to_pick")
    from dataclasses import replace

    no_3d = [replace(p, grasp=Grasp(point_px=p.grasp.point_px, point_cam=None, normal_cam=None, euler_deg=None),
                     pose_world=None, sorting_face=None) for p in parcels]
    absent = manifest.absent_fields(manifest.present_fields(no_3d), len(no_3d))
    assert absent == ("sorting_face", "grasp.point_cam", "grasp.normal_cam", "grasp.euler_deg", "pose_world",
                      "disturbance_if_removed", "safe_to_pick")  # no "sorting_face.complete": its parent is listed
    assert manifest.absent_fields((), 0) == ()


def test_one_manifest_shape_for_synth_toy_and_import(toy_dataset, tmp_path):
    imported = tmp_path / "imp"
    labelme.import_dir(write_labelme(tmp_path / "lm", depth=False), imported)
    for root, kind in ((toy_dataset, "synth"), (imported, "import")):
        m = io.read_manifest(root)
        assert m.source.kind == kind
        assert m.code_version == manifest.CODE_VERSION == "parceldata 0.1.0"
        assert list(m.counts.per_category) == list(CATEGORIES)
        order = [manifest.ALL_FIELDS.index(f) for f in m.absent_fields]  # known names, schema order
        assert order == sorted(order)
        parcels = [p for s in io.Dataset(root).scenes() for p in s.parcels]
        assert m.absent_fields == manifest.absent_fields(manifest.present_fields(parcels), len(parcels))
        assert m.counts.parcels == len(parcels)
    # Without depth the import lists the nested 3-D grasp fields, dotted.
    assert "grasp.point_cam" in io.read_manifest(imported).absent_fields


def test_generator_summaries_and_scene_records_give_the_same_manifest(toy_dataset):
    """The generator sums its workers' SceneSummary; split/merge/import re-read scene.json: one result."""
    ds = io.Dataset(toy_dataset)
    from_records, from_summaries = manifest.Totals(), manifest.Totals()
    for s in ds.scenes():
        from_records.add_scene(s)
        summ = SceneSummary.of(s, 0)
        from_summaries.add(parcels=summ.parcels, per_category=dict(summ.per_category), resamples=summ.resamples,
                           present=summ.present_fields)
    kw = {"name": "t", "kind": "synth", "config": {"a": (1, 2)}, "splits": ds.manifest.splits}
    a = manifest.build_manifest(totals=from_records, **kw)
    assert a == manifest.build_manifest(totals=from_summaries, **kw)
    assert a.source.config_hash == io.config_hash({"a": [1, 2]})
