"""The scene spec is plain data, sampled deterministically, testable without PyBullet."""

from __future__ import annotations

import json

import numpy as np
import pytest
from parceldata.synth import assets
from parceldata.synth.config import load_config
from parceldata.synth.labelling import rasterize_triangles
from parceldata.synth.spec import sample_scene_spec

from parceldata import records


def test_spec_is_deterministic_and_json_serialisable():
    cfg = load_config("default")
    a = sample_scene_spec(cfg, np.random.default_rng(5))
    b = sample_scene_spec(cfg, np.random.default_rng(5))
    assert a == b
    text = json.dumps(records.to_dict(a))
    assert json.loads(text)["layout"] in ("bin", "pile", "pallet")


@pytest.mark.parametrize("seed", range(12))
def test_spec_ranges(seed):
    cfg = load_config("default")
    spec = sample_scene_spec(cfg, np.random.default_rng(seed))
    assert 6 <= len(spec.parcels) <= 14
    assert [p.instance_id for p in spec.parcels] == list(range(1, len(spec.parcels) + 1))
    T = np.asarray(spec.camera.T_world_cam)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    tilt = np.degrees(np.arccos(-T[2, 2]))
    assert cfg.camera.tilt_deg[0] - 1e-6 <= tilt <= cfg.camera.tilt_deg[1] + 1e-6
    for p in spec.parcels:
        assert p.mass_kg > 0 and 0 < p.friction < 1


def test_tilt45_camera_is_at_45_degrees():
    spec = sample_scene_spec(load_config("tilt45"), np.random.default_rng(0))
    T = np.asarray(spec.camera.T_world_cam)
    assert np.degrees(np.arccos(-T[2, 2])) == pytest.approx(45.0, abs=1e-6)


def test_dim_and_bright_scale_the_light():
    dim = sample_scene_spec(load_config("dim"), np.random.default_rng(0)).light
    bright = sample_scene_spec(load_config("bright"), np.random.default_rng(0)).light
    assert bright.diffuse / dim.diffuse == pytest.approx(1600 / 450)


def test_meshes_are_centred_and_sized():
    cfg = load_config("default")
    spec = sample_scene_spec(cfg, np.random.default_rng(1))
    for p in spec.parcels:
        g = assets.geometry(p.shape)
        lo, hi = g.mesh.vertices.min(0), g.mesh.vertices.max(0)
        assert np.allclose(lo, -hi, atol=1e-9)
        if p.shape.kind == "box":
            assert np.allclose(g.size_m, p.shape.extents_m)
        n = g.mesh.normals
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)


def test_texture_atlas_shape_and_determinism():
    cfg = load_config("tiny")
    spec = sample_scene_spec(cfg, np.random.default_rng(2))
    p = spec.parcels[0]
    g = assets.geometry(p.shape)
    a = assets.make_texture(p.texture, g.mesh.atlas_tiles, 32, label_tiles=(0,))
    b = assets.make_texture(p.texture, g.mesh.atlas_tiles, 32, label_tiles=(0,))
    cols, rows = g.mesh.atlas_tiles
    assert a.shape == (rows * 32, cols * 32, 3) and a.dtype == np.uint8 and np.array_equal(a, b)


def test_rasterize_matches_the_pixel_centre_rule():
    # Reference: a brute-force barycentric test of every pixel centre.
    rng = np.random.default_rng(0)
    tris = rng.uniform(-5, 45, (30, 3, 2))
    got = rasterize_triangles(tris, 40, 30)
    v, u = np.mgrid[0:40, 0:30]
    ref = np.zeros((40, 30), bool)
    for t in tris:
        a, b, c = t
        def s(p, q):
            return (q[0] - p[0]) * (v - p[1]) - (q[1] - p[1]) * (u - p[0])
        d1, d2, d3 = s(a, b), s(b, c), s(c, a)
        ref |= ((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))
    # Pixel centres exactly on an edge may go either way; there are none with random floats.
    assert np.array_equal(got, ref)
    # An axis-aligned square from (2, 3) to (7, 9) covers columns 2..7, rows 3..9.
    sq = np.array([[[2, 3], [7, 3], [7, 9]], [[2, 3], [7, 9], [2, 9]]], float)
    m = rasterize_triangles(sq, 20, 20)
    assert m.sum() == 6 * 7 and m[3:10, 2:8].all()
