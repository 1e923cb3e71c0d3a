"""The PyBullet adapter: physics sanity, camera alignment, segmentation decoding."""

from __future__ import annotations

import numpy as np
import pytest
from parceldata.synth import assets
from parceldata.synth.config import load_config
from parceldata.synth.labelling import rasterize_triangles
from parceldata.synth.sim import Simulator, decode_segmentation
from parceldata.synth.testing import box_parcel as _box
from parceldata.synth.testing import camera_scene as _scene

from parceldata import camera as cam
from parceldata.errors import ConfigError


def test_dropped_box_rests_at_the_height_its_size_implies():
    size = (0.30, 0.20, 0.12)
    spec = _scene([_box(1, size, (0.0, 0.0, 0.25))])
    with Simulator(load_config("tiny").physics) as sim:
        sim.build(spec, visuals=False)
        res = sim.settle()
        T = sim.poses()[1]
        assert res.at_rest and not sim.problems(spec, res)
        assert sim.supports() == {1: (0,)}
    assert T[2, 3] == pytest.approx(size[2] / 2, abs=0.002)
    assert abs(T[2, 2]) == pytest.approx(1.0, abs=1e-3)  # still flat


def test_stacked_box_is_supported_by_the_lower_one():
    spec = _scene([_box(1, (0.3, 0.2, 0.1), (0, 0, 0.05)), _box(2, (0.15, 0.1, 0.08), (0.0, 0.0, 0.15))])
    with Simulator(load_config("tiny").physics) as sim:
        sim.build(spec, visuals=False)
        sim.settle()
        T = sim.poses()
        assert sim.supports() == {1: (0,), 2: (1,)}
    assert T[2][2, 3] == pytest.approx(0.1 + 0.04, abs=0.002)


def _simulator(physics, renderer: str) -> Simulator:
    if renderer == "tiny":
        return Simulator(physics)
    try:
        return Simulator(physics, renderer=renderer)
    except ConfigError:
        pytest.skip(f"the {renderer} renderer plugin does not load on this machine")


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
@pytest.mark.parametrize("tilt", [0.0, 30.0])
def test_render_agrees_with_exact_projection(tilt, renderer):
    """The renderer's pixels of an unoccluded box match the box's projected triangles, and the
    clean depth at the top face centre equals its distance along the optical axis. (Review: egl drew no
    parcel at all, since the EGL plugin ignores meshes given as vertices, and the tiny renderer's
    half-pixel shift misaligned its pixels.)"""
    q = (0.0, 0.0, np.sin(0.3), np.cos(0.3))
    spec = _scene([_box(7, (0.3, 0.2, 0.1), (0.02, -0.03, 0.05), q)], tilt=tilt)
    with _simulator(load_config("tiny").physics, renderer) as sim:
        sim.build(spec, texture_px=32)
        r = sim.render(spec.camera, spec.light)
        T = sim.poses()[7]
    K = np.asarray(spec.camera.K)
    T_cp = cam.invert(np.asarray(spec.camera.T_world_cam)) @ T
    g = assets.geometry(spec.parcels[0].shape)
    uv = cam.project(cam.transform(T_cp, g.all_triangles().reshape(-1, 3)), K).reshape(-1, 3, 2)
    proj = rasterize_triangles(uv, 120, 160)
    vis = r.instances == 7
    assert r.instances.dtype == np.uint16 and set(np.unique(r.instances)) == {0, 7}
    assert vis.sum() > 1000
    iou = (vis & proj).sum() / (vis | proj).sum()
    assert iou > 0.995, iou
    top = cam.transform(T_cp, np.array([[0, 0, 0.05]]))[0]
    u, v = cam.project(top[None], K)[0]
    assert r.depth_m[int(round(v)), int(round(u))] == pytest.approx(top[2], abs=0.002)


def test_segmentation_decoding_keeps_int32_ids():
    seg = np.array([[-1, 5, 5 + (1 << 24), 70000 + (3 << 24)]], np.int32)
    obj, link = decode_segmentation(seg)
    assert obj.tolist() == [[-1, 5, 5, 70000]] and link.tolist() == [[-1, -1, 0, 2]]


@pytest.mark.parametrize("layout", ["bin", "pile"])
def test_floor_never_shows_through_a_support(layout):
    """The room's floor lies under the lowest support box, so no support top shares its plane: the
    bin floor and the platform reach z < 0, and coplanar faces z-fight in the renderer (rows of
    floor pixels used to show through them)."""
    from parceldata.synth.sim import ground_z
    from parceldata.synth.spec import sample_scene_spec, with_parcels

    cfg = load_config("default", overrides={"layout.shares": {layout: 1.0}, "image.width": 320,
                                            "image.height": 240})
    spec = with_parcels(sample_scene_spec(cfg, np.random.default_rng(3)), ())
    assert ground_z(spec) <= min(b.centre[2] - b.half_extents[2] for b in spec.support.boxes) + 1e-12
    with Simulator(cfg.physics) as sim:
        sim.build(spec)
        r = sim.render(spec.camera, spec.light)
        floor = sim.static_bodies[0]
    # Pixels whose ray meets the workspace (shrunk by 3 cm) at the support's surface height.
    K, T = np.asarray(spec.camera.K), np.asarray(spec.camera.T_world_cam)
    v, u = np.mgrid[0:r.object_ids.shape[0], 0:r.object_ids.shape[1]]
    d = np.einsum("ij,hwj->hwi", T[:3, :3] @ np.linalg.inv(K), np.stack([u, v, np.ones_like(u)], -1).astype(float))
    t = (spec.support.floor_z - T[2, 3]) / d[..., 2]
    x, y = T[0, 3] + t * d[..., 0], T[1, 3] + t * d[..., 1]
    (x0, y0), (x1, y1) = spec.support.workspace_min, spec.support.workspace_max
    inside = (x > x0 + 0.03) & (x < x1 - 0.03) & (y > y0 + 0.03) & (y < y1 - 0.03)
    assert inside.sum() > 1000
    assert (r.object_ids[inside] == floor).sum() == 0


def test_shadow_light_is_as_close_as_the_points_allow():
    from parceldata.synth.sim import MAX_LIGHT_DISTANCE_M, shadow_light_distance

    spec = _scene([], width=320, height=240)
    light = (0.3, -0.2, 0.9)
    small = np.array([[x, y, z] for x in (-0.2, 0.2) for y in (-0.2, 0.2) for z in (0.0, 0.1)])
    near = shadow_light_distance(spec.camera, light, small)
    far = shadow_light_distance(spec.camera, light, small * 4)
    assert near < far <= MAX_LIGHT_DISTANCE_M
    assert shadow_light_distance(spec.camera, light, small * 100) == MAX_LIGHT_DISTANCE_M
