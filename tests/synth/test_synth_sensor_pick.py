"""Depth sensor model statistics and the physics-checked pick labels on a hand-built stack."""

from __future__ import annotations

import numpy as np
import pytest
from parceldata.synth.config import load_config
from parceldata.synth.pick import pick_labels
from parceldata.synth.sensor import axial_sigma, depth_edges, sensor_depth
from parceldata.synth.sim import Simulator

from parceldata import camera as cam

K = cam.intrinsics_from_fov(200, 150, 60.0)


def _flat(z: float) -> np.ndarray:
    return np.full((150, 200), z)


def test_axial_noise_grows_with_distance_and_matches_the_model():
    cfg = load_config("default").sensor
    no_quant = load_config(overrides={"sensor.kinect_v1.quantization": "mm", "sensor.dark_dropout_prob": 0.0}).sensor
    rgb = np.full((150, 200, 3), 200, np.uint8)
    stds = []
    for z in (0.8, 2.0):
        d = sensor_depth(_flat(z), rgb, K, no_quant, np.random.default_rng(0), model="kinect_v1")
        inner = d[20:-20, 20:-20]
        assert (inner > 0).all()
        stds.append(float(inner.std()))
        # Nguyen et al. 2012 at normal incidence: a + b (z - z0)^2 (+ the 1 mm rounding).
        expect = float(axial_sigma(np.array(z), np.array(0.0), cfg, model="kinect_v1"))
        assert stds[-1] == pytest.approx(np.sqrt(expect ** 2 + 0.001 ** 2 / 12), rel=0.1)
    assert stds[1] > 2 * stds[0]


def test_disparity_quantisation_steps():
    cfg = load_config(overrides={"sensor.kinect_v1.axial_a_m": 0.0, "sensor.kinect_v1.axial_b_m": 0.0,
                                 "sensor.kinect_v1.axial_c_m": 0.0}).sensor
    d = sensor_depth(_flat(1.0), np.full((150, 200, 3), 200, np.uint8), K, cfg, np.random.default_rng(0),
                     model="kinect_v1")
    fb, step = cfg.kinect_v1.focal_baseline_px_m, cfg.kinect_v1.disparity_step_px
    # z = f b / d with d on the 1/8-pixel grid: 1 m lies between two levels ~2.9 mm apart.
    levels = fb / (np.round(fb / 1.0 / step) * step)
    assert np.allclose(d[d > 0], levels)


def test_edges_dark_and_grazing_surfaces_lose_readings():
    cfg = load_config("default").sensor
    z = _flat(1.5)
    z[:, 100:] = 1.0  # a step: an edge down the middle
    rgb = np.full((150, 200, 3), 200, np.uint8)
    rgb[:40, :40] = 5  # a dark patch
    edge, _ = depth_edges(z, cfg.edge_threshold_m)
    assert edge[:, 99:101].all() and edge.sum() == 2 * 150
    d = sensor_depth(z, rgb, K, cfg, np.random.default_rng(1), model="kinect_v1")
    assert (d[:40, :40] == 0).mean() > 0.5  # dark -> holes
    assert (d[60:, 40:90] > 0).all()  # bright, flat, away from edges -> readings
    e = d[:, 99:101][z[:, 99:101] > 0]
    off = np.abs(e - z[:, 99:101].ravel()) > 0.02
    assert ((e == 0) | off).mean() > 0.4  # edge pixels dropped or flying
    # A surface seen at grazing incidence: depth rising steeply along the columns.
    v, u = np.mgrid[0:150, 0:200]
    slope = 1.0 + 0.2 * u
    d = sensor_depth(slope, rgb * 0 + 200, K, cfg, np.random.default_rng(2), model="kinect_v1")
    assert (d[10:-10, 10:-10] == 0).mean() > 0.9


def test_pick_labels_on_a_stack():
    """Two boxes side by side on the floor, a third lying across both: lifting either bottom box
    drags or tips the top one (unsafe); lifting the top one disturbs nothing (safe); the order
    starts with the top box."""
    import sys

    sys.path.insert(0, "tests")
    from parceldata.synth.testing import box_parcel as _box
    from parceldata.synth.testing import camera_scene as _scene

    spec = _scene([_box(1, (0.2, 0.2, 0.1), (-0.11, 0, 0.05)), _box(2, (0.2, 0.2, 0.1), (0.11, 0, 0.05)),
                   _box(3, (0.4, 0.15, 0.08), (0.0, 0.0, 0.145))])
    cfg = load_config("tiny")
    with Simulator(cfg.physics) as sim:
        sim.build(spec, visuals=False)
        sim.settle()
        poses = sim.poses()
        assert sim.supports()[3] == (1, 2)
    pl = pick_labels(spec, poses, cfg)
    assert pl.safe == {1: False, 2: False, 3: True}
    assert pl.disturbance[3].max_translation_mm < 2.0
    assert pl.disturbance[1].max_translation_mm > 10.0 or pl.disturbance[1].max_rotation_deg > 10.0
    assert pl.order[0] == 3 and set(pl.order) == {1, 2, 3}


def test_a_parcel_touching_nobody_is_not_simulated_and_disturbs_nothing():
    """A box standing alone beside the stack: its lift path meets no other parcel, so it is not
    simulated and its disturbance is exactly zero; a box touching the stack's side is simulated.
    Two runs give identical labels (one world per call, the same calls in the same order)."""
    import sys

    sys.path.insert(0, "tests")
    from parceldata.synth.testing import box_parcel as _box
    from parceldata.synth.testing import camera_scene as _scene

    spec = _scene([_box(1, (0.2, 0.2, 0.1), (-0.11, 0, 0.05)), _box(2, (0.2, 0.2, 0.1), (0.11, 0, 0.05)),
                   _box(3, (0.4, 0.15, 0.08), (0.0, 0.0, 0.145)), _box(4, (0.1, 0.1, 0.1), (0.5, 0.0, 0.05)),
                   _box(5, (0.1, 0.1, 0.06), (0.0, 0.152, 0.03))])
    cfg = load_config("tiny")
    with Simulator(cfg.physics) as sim:
        sim.build(spec, visuals=False)
        sim.settle()
        poses = sim.poses()
    pl = pick_labels(spec, poses, cfg)
    assert pl.disturbance[4].max_translation_mm == 0.0 and pl.disturbance[4].max_rotation_deg == 0.0
    assert pl.safe[4] and pl.skipped >= 1
    assert pl.safe[3] and not pl.safe[1] and not pl.safe[2]
    # Box 5 stands 2 mm from box 2's side, within the margin: simulated (a small, non-zero motion).
    assert 0.0 < pl.disturbance[5].max_translation_mm < 2.0 and pl.trials >= 4
    again = pick_labels(spec, poses, cfg)
    assert again == pl
