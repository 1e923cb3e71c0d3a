"""Records: strict (de)serialisation and byte-stable write/read/write."""

import json

import pytest

from parceldata import io, records
from parceldata.errors import FormatError
from parceldata.schema import Camera, Grasp, Scene


def _scene_dict(toy_dataset):
    sid = io.Dataset(toy_dataset).scene_ids[0]
    return json.loads((io.scene_dir(toy_dataset, sid) / "scene.json").read_text()), sid


def test_write_read_write_same_bytes(toy_dataset, tmp_path):
    ds = io.Dataset(toy_dataset)
    for sid in ds.scene_ids:
        scene = ds.scene(sid)
        arrays = ds.arrays(scene)
        io.write_scene(tmp_path, scene, arrays)
        for name in ("scene.json", "rgb.png", "depth.png", "depth_clean.png", "instances.png", "regions.png"):
            a = (io.scene_dir(toy_dataset, sid) / name).read_bytes()
            b = (io.scene_dir(tmp_path, sid) / name).read_bytes()
            assert a == b, name
    io.write_manifest(tmp_path, ds.manifest)
    assert (tmp_path / "dataset.json").read_bytes() == (toy_dataset / "dataset.json").read_bytes()


def test_unknown_field_is_refused_with_its_path(toy_dataset):
    d, _ = _scene_dict(toy_dataset)
    d["parcels"][1]["grasp"]["colour"] = 3
    with pytest.raises(FormatError, match=r"scene\.parcels\[1\]\.grasp\.colour.*unknown field"):
        records.from_dict(Scene, d, file="x/scene.json", path="scene")


def test_missing_field_is_refused(toy_dataset):
    d, _ = _scene_dict(toy_dataset)
    del d["camera"]["K"]
    with pytest.raises(FormatError, match=r"scene\.camera\.K.*missing"):
        records.from_dict(Scene, d, path="scene")


def test_wrong_type_is_refused(toy_dataset):
    d, _ = _scene_dict(toy_dataset)
    d["parcels"][0]["area"] = "12"
    with pytest.raises(FormatError, match=r"parcels\[0\]\.area.*integer"):
        records.from_dict(Scene, d, path="scene")
    d["parcels"][0]["area"] = True
    with pytest.raises(FormatError, match="integer"):
        records.from_dict(Scene, d, path="scene")


def test_shape_and_unit_checks():
    with pytest.raises(FormatError, match="3x3"):
        records.from_dict(Camera, {"K": [[1, 0], [0, 1]], "width": 4, "height": 3, "T_world_cam": None})
    with pytest.raises(FormatError, match="unit vector"):
        records.from_dict(Grasp, {"point_px": [1, 2], "point_cam": None, "normal_cam": [0, 0, 2],
                                  "euler_deg": None})


def test_round_trip_records_equal(toy_dataset):
    d, _ = _scene_dict(toy_dataset)
    scene = records.from_dict(Scene, d)
    assert records.from_dict(Scene, records.to_dict(scene)) == scene
    assert records.to_dict(scene) == d


def test_a_folder_where_a_file_belongs_is_a_format_error(tmp_path):
    (tmp_path / "scene.json").mkdir()
    (tmp_path / "rgb.png").mkdir()
    with pytest.raises(FormatError, match="is a folder"):
        io.read_json(tmp_path / "scene.json")
    with pytest.raises(FormatError, match="files.rgb.*is a folder"):
        io.read_image(tmp_path / "rgb.png", field="files.rgb", kind="rgb")


def test_non_finite_json_numbers_are_refused(tmp_path):
    p = tmp_path / "dataset.json"
    p.write_text('{"source": {"config": {"x": NaN}}}')
    with pytest.raises(FormatError, match="NaN.*finite"):
        io.read_json(p)
