"""`validate` accepts a good dataset and catches each planted defect, naming scene and field."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from parceldata import io, masks
from parceldata.validate import validate_dataset


def _scene_json(root, sid="000000"):
    return io.scene_dir(root, sid) / "scene.json"


def _edit_scene(root, fn, sid="000000"):
    p = _scene_json(root, sid)
    d = json.loads(p.read_text())
    fn(d)
    p.write_text(json.dumps(d))


def _problems(root):
    rep = validate_dataset(root)
    return [str(p) for p in rep.problems]


def test_clean_dataset_is_valid(toy_dataset):
    rep = validate_dataset(toy_dataset)
    assert rep.ok, rep.problems
    assert rep.scenes_checked == 3 and rep.parcels_checked > 0


def test_cli_exit_codes(toy_copy):
    ok = subprocess.run([sys.executable, "-m", "parceldata", "validate", str(toy_copy)], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    _edit_scene(toy_copy, lambda d: d["parcels"][0].__setitem__("area", d["parcels"][0]["area"] + 1))
    bad = subprocess.run([sys.executable, "-m", "parceldata", "validate", str(toy_copy)], capture_output=True,
                         text=True)
    assert bad.returncode == 1
    assert "000000: parcels[0].area" in bad.stderr and "Traceback" not in bad.stderr


def test_depth_in_metres_is_caught(toy_copy):
    p = io.scene_dir(toy_copy, "000000") / "depth.png"
    d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(p), (d // 10).astype(np.uint16))  # centimetres
    assert any("files.depth" in s and "millimetres" in s for s in _problems(toy_copy))
    cv2.imwrite(str(p), np.ceil(d / 1000).astype(np.uint16))  # metres, rounded up
    assert any("files.depth" in s and "millimetres" in s for s in _problems(toy_copy))


def test_8bit_depth_is_caught(toy_copy):
    p = io.scene_dir(toy_copy, "000000") / "depth_clean.png"
    cv2.imwrite(str(p), np.full((120, 160), 200, np.uint8))
    assert any("files.depth_clean" in s and "16-bit" in s for s in _problems(toy_copy))


def test_truncated_png_is_caught(toy_copy):
    p = io.scene_dir(toy_copy, "000001") / "rgb.png"
    p.write_bytes(p.read_bytes()[:200])
    probs = _problems(toy_copy)
    assert any(s.startswith("000001: files.rgb") and "truncated" in s for s in probs), probs


def test_corrupt_png_is_caught(toy_copy):
    p = io.scene_dir(toy_copy, "000001") / "instances.png"
    p.write_bytes(b"not a png at all")
    assert any("files.instances" in s and "PNG" in s for s in _problems(toy_copy))


def test_wrong_image_size_is_caught(toy_copy):
    p = io.scene_dir(toy_copy, "000000") / "regions.png"
    cv2.imwrite(str(p), np.zeros((60, 80), np.uint8))
    assert any("files.regions" in s and "does not match" in s for s in _problems(toy_copy))


def test_missing_file_is_caught(toy_copy):
    (io.scene_dir(toy_copy, "000002") / "depth.png").unlink()
    assert any(s.startswith("000002: files.depth") and "missing" in s for s in _problems(toy_copy))


def test_instance_ids_must_match_annotations(toy_copy):
    _edit_scene(toy_copy, lambda d: d["parcels"][0].__setitem__("instance_id", 99))
    probs = _problems(toy_copy)
    assert any("files.instances" in s and "no parcel" in s for s in probs)
    assert any("parcels[0].visible_mask" in s for s in probs)


def test_visible_outside_amodal_is_caught(toy_copy):
    def shrink(d):
        p = d["parcels"][0]
        h, w = p["amodal_mask"]["size"]
        empty = masks.encode(np.zeros((h, w), bool))
        p["amodal_mask"] = {"size": list(empty.size), "counts": empty.counts}
    _edit_scene(toy_copy, shrink)
    assert any("parcels[0].amodal_mask" in s and "subset" in s for s in _problems(toy_copy))


def test_face_outside_parcel_is_caught(toy_copy):
    def grow(d):
        full = masks.encode(np.ones((120, 160), bool))
        d["parcels"][1]["sorting_face"]["visible"] = {"size": list(full.size), "counts": full.counts}
    _edit_scene(toy_copy, grow)
    assert any("parcels[1].sorting_face.visible" in s and "outside the parcel" in s for s in _problems(toy_copy))


def test_loose_bbox_is_caught(toy_copy):
    _edit_scene(toy_copy, lambda d: d["parcels"][0]["bbox"].__setitem__(2, d["parcels"][0]["bbox"][2] + 2))
    assert any("parcels[0].bbox" in s and "tight" in s for s in _problems(toy_copy))


def test_wrong_occlusion_degree_is_caught(toy_copy):
    _edit_scene(toy_copy, lambda d: d["parcels"][0].__setitem__("occlusion_degree",
                                                                 0.5 * d["parcels"][0]["occlusion_degree"] + 0.01))
    assert any("parcels[0].occlusion_degree" in s for s in _problems(toy_copy))


def test_keypoint_outside_image_is_caught(toy_copy):
    _edit_scene(toy_copy, lambda d: d["parcels"][0]["keypoints"][2].__setitem__("u", 500.0))
    assert any("parcels[0].keypoints[2]" in s and "outside" in s for s in _problems(toy_copy))


def test_grasp_off_face_of_pickable_parcel_is_caught(toy_copy):
    def move(d):
        i = next(k for k, p in enumerate(d["parcels"]) if p["pickable"])
        d["parcels"][i]["grasp"]["point_px"] = [0.0, 0.0]
        d["_i"] = i
    p = _scene_json(toy_copy)
    d = json.loads(p.read_text())
    move(d)
    i = d.pop("_i")
    p.write_text(json.dumps(d))
    assert any(f"parcels[{i}].grasp.point_px" in s and "visible sorting face" in s for s in _problems(toy_copy))


def test_non_unit_normal_is_caught(toy_copy):
    _edit_scene(toy_copy, lambda d: d["parcels"][0]["grasp"].__setitem__("normal_cam", [0.0, 0.0, -2.0]))
    assert any("parcels[0].grasp" in s and "unit vector" in s for s in _problems(toy_copy))


def test_point_cam_off_depth_is_caught(toy_copy):
    _edit_scene(toy_copy, lambda d: d["parcels"][0]["grasp"]["point_cam"].__setitem__(2, 0.1))
    assert any("parcels[0].grasp.point_cam" in s for s in _problems(toy_copy))


def test_overlapping_splits_are_caught(toy_copy):
    m = json.loads((toy_copy / "dataset.json").read_text())
    m["splits"]["test"] = [m["splits"]["train"][0]]
    (toy_copy / "dataset.json").write_text(json.dumps(m))
    assert any("disjoint" in s for s in _problems(toy_copy))


def test_regions_disagreeing_with_faces_are_caught(toy_copy):
    p = io.scene_dir(toy_copy, "000000") / "regions.png"
    r = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    r[r == 1] = 2
    cv2.imwrite(str(p), r)
    assert any("files.regions" in s and "sorting faces" in s for s in _problems(toy_copy))


def test_malformed_scene_json_is_caught(toy_copy):
    _scene_json(toy_copy, "000001").write_text("{ not json")
    assert any(s.startswith("000001: scene.json") and "malformed JSON" in s for s in _problems(toy_copy))


def test_wrong_json_type_is_caught(toy_copy):
    _edit_scene(toy_copy, lambda d: d["camera"].__setitem__("width", "160"))
    assert any("scene.camera.width" in s and "integer" in s for s in _problems(toy_copy))


def test_missing_manifest_is_one_clear_problem(tmp_path):
    probs = _problems(tmp_path)
    assert len(probs) == 1 and "dataset.json" in probs[0]


def test_absent_fields_are_skipped_and_reported(toy_copy):
    def drop(d):
        for p in d["parcels"]:
            p["amodal_mask"] = None
            p["grasp"]["point_cam"] = None
    _edit_scene(toy_copy, drop)
    rep = validate_dataset(toy_copy)
    assert rep.ok, rep.problems
    assert rep.skipped["amodal_mask"] == rep.skipped["grasp.point_cam"] > 0


@pytest.mark.parametrize("escape", ["../../../etc/passwd", "/etc/passwd"])
def test_paths_escaping_the_scene_are_refused(toy_copy, escape):
    _edit_scene(toy_copy, lambda d: d["files"].__setitem__("rgb", escape))
    assert any("files.rgb" in s and ("escapes" in s or "relative" in s) for s in _problems(toy_copy))


@pytest.mark.parametrize("seed", range(8))
def test_toy_scenes_of_many_seeds_are_valid(tmp_path, seed):
    """The analytic toy builder meets every invariant by construction, for crowded scenes too."""
    from parceldata.testing import make_toy_dataset

    rep = validate_dataset(make_toy_dataset(tmp_path / "t", n_scenes=2, seed=seed, n_boxes=7))
    assert rep.ok, rep.problems
