"""generate_scene on tiny scenes: label invariants, grasp geometry, determinism, suites, pick labels."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from parceldata.synth.config import config_to_dict, load_config
from parceldata.synth.scene import generate_scene

from parceldata import camera, io, labels, masks, validate
from parceldata.schema import FORMAT_VERSION, Counts, Manifest, Source, default_categories

SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def tiny_scenes():
    cfg = load_config("tiny")
    return cfg, [generate_scene(cfg, scene_id=f"{s:06d}", split="train", seed=s) for s in SEEDS]


def _write_dataset(root, cfg, gens):
    for g in gens:
        io.write_scene(root, g.scene, g.arrays)
    per_cat: dict[str, int] = {}
    for g in gens:
        for p in g.scene.parcels:
            per_cat[p.category] = per_cat.get(p.category, 0) + 1
    conf = config_to_dict(cfg)
    ids = [g.scene.scene_id for g in gens]
    io.write_manifest(root, Manifest(
        format="parceldata", format_version=FORMAT_VERSION, name="t", categories=default_categories(),
        splits={"train": ids},
        counts=Counts(scenes=len(ids), parcels=sum(per_cat.values()), per_category=per_cat,
                      resamples=sum(g.resamples for g in gens)),
        source=Source(kind="synth", config=conf, config_hash=io.config_hash(conf)), code_version="test"))


def test_generated_scenes_pass_validate(tiny_scenes, tmp_path):
    cfg, gens = tiny_scenes
    _write_dataset(tmp_path, cfg, gens)
    report = validate.validate_dataset(tmp_path)
    assert report.ok, "\n".join(map(str, report.problems))
    assert report.parcels_checked == sum(len(g.scene.parcels) for g in gens)


def test_label_invariants(tiny_scenes):
    cfg, gens = tiny_scenes
    n_pickable = 0
    for g in gens:
        s, a = g.scene, g.arrays
        assert 3 <= len(s.parcels) <= 5
        assert a.rgb.shape == (120, 160, 3) and a.depth.dtype == np.uint16 and a.instances.dtype == np.uint16
        face_vis = {}
        for p in s.parcels:
            vis, amodal = masks.decode(p.visible_mask), masks.decode(p.amodal_mask)
            fv, fc = masks.decode(p.sorting_face.visible), masks.decode(p.sorting_face.complete)
            face_vis[p.instance_id] = fv
            assert np.array_equal(vis, a.instances == p.instance_id)
            assert not (vis & ~amodal).any() and not (fv & ~vis).any() and not (fc & ~amodal).any()
            assert p.bbox == masks.bbox_of_mask(vis) and p.area == int(vis.sum())
            assert p.occlusion_degree == pytest.approx(labels.occlusion_degree(fv, fc), abs=1e-12)
            if p.pickable:
                n_pickable += 1
                u, v = p.grasp.point_px
                assert fv[int(round(v)), int(round(u))]
        assert np.array_equal(a.regions, labels.regions_map(a.instances, face_vis))
    assert n_pickable >= 4


def test_unoccluded_faces_have_occlusion_degree_near_one(tiny_scenes):
    """Exact projection and the renderer agree, so a face nothing covers is complete."""
    _, gens = tiny_scenes
    degrees = [p.occlusion_degree for g in gens for p in g.scene.parcels]
    assert max(degrees) >= 0.99


def test_grasp_point_back_projects_from_clean_depth(tiny_scenes):
    _, gens = tiny_scenes
    checked = 0
    for g in gens:
        K = np.asarray(g.scene.camera.K)
        for p in g.scene.parcels:
            if p.grasp is None or p.grasp.point_cam is None:
                continue
            u, v = p.grasp.point_px
            z = g.arrays.depth_clean[int(round(v)), int(round(u))] / 1000.0
            back = camera.backproject(np.array([[u, v]]), np.array([z]), K)[0]
            assert np.linalg.norm(back - np.asarray(p.grasp.point_cam)) < 0.002
            checked += 1
    assert checked >= 4


def test_normal_agrees_with_the_parcel_pose(tiny_scenes):
    """The grasp normal is one of the parcel's own axes (+-x, +-y, +-z of pose_world) in the camera
    frame, the most upward one, and it faces the camera."""
    _, gens = tiny_scenes
    for g in gens:
        T_wc = np.asarray(g.scene.camera.T_world_cam)
        for p in g.scene.parcels:
            if p.grasp is None:
                continue
            R = np.asarray(p.pose_world)[:3, :3]
            n_world = T_wc[:3, :3] @ np.asarray(p.grasp.normal_cam)
            axes = np.concatenate([R.T, -R.T])  # rows: the parcel's +x, +y, +z, -x, -y, -z in the world
            assert np.max(axes @ n_world) == pytest.approx(1.0, abs=1e-9)
            if p.category == "box":
                assert n_world[2] == pytest.approx(np.max(axes[:, 2]), abs=1e-9)
            assert np.asarray(p.grasp.normal_cam) @ np.asarray(p.grasp.point_cam or (0, 0, 1)) < 0


def test_support_and_pick_labels_are_consistent(tiny_scenes):
    cfg, gens = tiny_scenes
    for g in gens:
        ids = {p.instance_id for p in g.scene.parcels}
        for p in g.scene.parcels:
            assert set(p.support) <= ids | {0} and p.instance_id not in p.support and p.support
            d = p.disturbance_if_removed
            assert p.safe_to_pick == (d.max_translation_mm <= 10.0 and d.max_rotation_deg <= 10.0)
        order = g.scene.pick_order
        assert len(set(order)) == len(order) and set(order) <= ids
        if order:  # the first pick is safe in the full scene
            first = next(p for p in g.scene.parcels if p.instance_id == order[0])
            assert first.safe_to_pick


def _bytes(g) -> list[bytes]:
    a = g.arrays
    return [io.dumps(g.scene)] + [io.encode_png(x) for x in (a.rgb, a.depth, a.depth_clean, a.instances, a.regions)]


def test_same_seed_same_bytes_in_another_process(tiny_scenes):
    _, gens = tiny_scenes
    code = ("import sys, hashlib; from parceldata.synth.config import load_config; "
            "from parceldata.synth.scene import generate_scene;"
            "from parceldata import io; g = generate_scene(load_config('tiny'), scene_id='000001', split='train',"
            " seed=1); a = g.arrays; h = hashlib.sha256(io.dumps(g.scene));"
            "[h.update(io.encode_png(x)) for x in (a.rgb, a.depth, a.depth_clean, a.instances, a.regions)];"
            "print(h.hexdigest())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    import hashlib

    h = hashlib.sha256()
    for b in _bytes(gens[1]):
        h.update(b)
    assert out == h.hexdigest()
    assert _bytes(gens[2]) != _bytes(gens[1])


def test_pick_labels_can_be_switched_off():
    cfg = load_config("tiny", overrides={"pick.enabled": False})
    g = generate_scene(cfg, scene_id="000000", split="val", seed=0)
    assert g.scene.pick_order is None and all(p.safe_to_pick is None for p in g.scene.parcels)
    assert g.scene.split == "val" and g.scene.sim.attempts == g.resamples + 1


def test_dim_is_darker_than_bright():
    means = {}
    for preset in ("dim", "bright"):
        cfg = load_config(preset, overrides={"image.width": 160, "image.height": 120, "parcels.count": [3, 4],
                                             "pick.enabled": False})
        g = generate_scene(cfg, scene_id="000000", split="train", seed=4)
        assert g.scene.conditions.suite == preset and g.scene.conditions.lighting.level == preset
        means[preset] = float(g.arrays.rgb.mean())
    assert means["dim"] < 0.75 * means["bright"]


def test_occlusion50_plants_half_covered_targets():
    cfg = load_config("occlusion50", overrides={"image.width": 320, "image.height": 240, "parcels.count": [4, 5],
                                                "pick.enabled": False})
    near_half = 0
    for seed in (0, 1):
        g = generate_scene(cfg, scene_id="000000", split="train", seed=seed)
        assert g.scene.conditions.suite == "occlusion50"
        near_half += sum(0.3 <= p.occlusion_degree <= 0.7 for p in g.scene.parcels if p.category == "box")
    assert near_half >= 2


def test_tilt45_scene_records_its_tilt():
    cfg = load_config("tilt45", overrides={"image.width": 160, "image.height": 120, "parcels.count": [3, 3],
                                           "pick.enabled": False})
    g = generate_scene(cfg, scene_id="000000", split="train", seed=0)
    assert g.scene.conditions.camera_tilt_deg == pytest.approx(45.0, abs=1e-6)
