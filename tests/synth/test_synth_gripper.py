"""The suction gripper's cases (issue 10): seal on a flat face, no seal across an edge or half off a
face, a heavy parcel gripped far from its centre of mass drops, a light envelope holds, a blocked
approach fails."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from parceldata.synth.config import GripperConfig, load_config
from parceldata.synth.gripper import SuctionGripper
from parceldata.synth.sim import Simulator
from parceldata.synth.spec import ParcelSpec, ShapeSpec, TextureSpec
from parceldata.synth.testing import box_parcel as _box
from parceldata.synth.testing import camera_scene as _scene

UP = (0.0, 0.0, 1.0)
PAPER = TextureSpec(seed=2, material="paper", base_rgb=(0.9, 0.9, 0.9), tape=False, tape_rgb=(1, 1, 1),
                    label=False, logo=False, logo_rgb=(1, 0, 0))


def _world(parcels):
    spec = _scene(parcels)
    cfg = load_config("tiny")
    sim = Simulator(cfg.physics)
    sim.build(spec, visuals=False)
    sim.settle()
    return sim, SuctionGripper(GripperConfig(), sim, {q.instance_id: q.shape for q in spec.parcels})


def _top(sim, iid, xy):
    """The world point on parcel ``iid``'s top at (x, y) (a ray straight down)."""
    h = sim.ray_batch(np.array([[xy[0], xy[1], 1.0]]), np.array([[xy[0], xy[1], -0.1]]))[0]
    assert h.iid == iid
    return np.array(h.position)


def test_holding_force_is_pressure_times_area():
    g = GripperConfig(cup_diameter_m=0.04, pressure_kpa=50.0)
    sim = Simulator(load_config("tiny").physics)
    try:
        assert SuctionGripper(g, sim, {}).holding_force_n == pytest.approx(50e3 * math.pi * 0.02 ** 2)  # 62.8 N
    finally:
        sim.close()


def test_a_flat_box_face_seals_and_the_box_is_picked():
    sim, grip = _world([_box(1, (0.2, 0.15, 0.1), (0.0, 0.0, 0.05))])
    try:
        p = _top(sim, 1, (0.0, 0.0))
        seal = grip.seal(p, UP)
        assert seal.ok and seal.parcel == 1 and seal.spread_m < 1e-4 and seal.dip_m < 1e-4
        attempt = grip.pick(p, UP, target=1)
        assert attempt.success and attempt.picked == 1 and attempt.cause is None
        assert 1 not in sim.parcel_ids()  # placed on the conveyor and taken away
    finally:
        sim.close()


def test_a_cup_across_the_edge_between_two_boxes_does_not_seal():
    sim, grip = _world([_box(1, (0.2, 0.2, 0.1), (-0.1025, 0.0, 0.05)), _box(2, (0.2, 0.2, 0.1), (0.1025, 0.0, 0.05))])
    try:
        p = _top(sim, 1, (-0.002, 0.0))  # 2 mm from box 1's edge, the 5 mm gap and box 2 under the rim
        seal = grip.seal(p, UP)
        assert not seal.ok and ("second parcel" in seal.detail or "edge or gap" in seal.detail)
        attempt = grip.pick(p, UP, target=1)
        assert not attempt.success and attempt.cause == "no_seal"
        assert sim.parcel_ids() == [1, 2]
    finally:
        sim.close()


def test_a_cup_half_off_a_face_does_not_seal():
    sim, grip = _world([_box(1, (0.2, 0.15, 0.1), (0.0, 0.0, 0.05))])
    try:
        edge = _top(sim, 1, (0.099, 0.0))  # 1 mm inside the +x edge: half the cup hangs over the floor
        seal = grip.seal(edge, UP)
        assert not seal.ok and seal.parcel == 1 and "edge or gap" in seal.detail
        inside = _top(sim, 1, (0.08, 0.0))  # 20 mm inside: the 15 mm rim is on the face
        assert grip.seal(inside, UP).ok
    finally:
        sim.close()


def test_a_heavy_parcel_gripped_far_from_its_centre_of_mass_drops():
    heavy = replace(_box(1, (0.5, 0.3, 0.2), (0.0, 0.0, 0.1)), mass_kg=3.0)
    sim, grip = _world([heavy])
    try:
        V = grip.holding_force_n  # 49.5 N
        # At the centre: 3 kg (9.81 + 3) N = 38.4 N < V holds; 0.22 m off centre the moment adds
        # 38.4 * 0.22 / 0.015 N = 563 N: far beyond V.
        assert grip.holds(1, _top(sim, 1, (0.0, 0.0)), UP)
        far = _top(sim, 1, (0.22, 0.0))
        axial, moment, _ = grip.static_load(1, far, UP)
        assert axial == pytest.approx(3.0 * 12.81, rel=1e-6) and moment == pytest.approx(axial * 0.22, rel=1e-3)
        assert not grip.holds(1, far, UP)
        assert grip.seal(far, UP).ok  # it seals ...
        attempt = grip.pick(far, UP, target=1)
        assert not attempt.success and attempt.cause == "dropped" and attempt.picked == 1  # ... and drops
        z = sim.base_states()[1][0][2]
        assert z < 0.12 and 1 in sim.parcel_ids()  # back down on the floor, still in the world
        assert V < 60
    finally:
        sim.close()


def test_a_light_envelope_holds():
    shape = ShapeSpec("pillow", (0.32, 0.23, 0.006), sag=0.0, flatness=12.0, wrinkle_amp_m=0.0003,
                      wrinkles=((20.0, -15.0, 0.3, 1.0),))
    env = ParcelSpec(instance_id=1, category="envelope", shape=shape, texture=PAPER, mass_kg=0.15, friction=0.5,
                     restitution=0.0, position=(0.0, 0.0, 0.01), quaternion_xyzw=(0, 0, 0, 1))
    sim, grip = _world([env])
    try:
        p = _top(sim, 1, (0.03, 0.02))  # off centre, as a labelled grasp point may be
        seal = grip.seal(p, UP)
        assert seal.ok, seal.detail
        attempt = grip.pick(p, UP, target=1)
        assert attempt.success, attempt.detail
    finally:
        sim.close()


def test_a_wrinkled_pouch_does_not_seal_where_its_surface_is_not_flat():
    shape = ShapeSpec("pillow", (0.3, 0.2, 0.06), sag=0.0, flatness=4.0, wrinkle_amp_m=0.006,
                      wrinkles=((60.0, 0.0, 0.0, 1.0),))
    pouch = ParcelSpec(instance_id=1, category="pouch", shape=shape, texture=PAPER, mass_kg=0.3, friction=0.5,
                       restitution=0.0, position=(0.0, 0.0, 0.04), quaternion_xyzw=(0, 0, 0, 1))
    sim, grip = _world([pouch])
    try:
        seal = grip.seal(_top(sim, 1, (0.0, 0.0)), UP)
        assert not seal.ok and (seal.warp_m > 0.0015 or seal.dip_m > 0.003 or seal.spread_m > 0.006), seal
    finally:
        sim.close()


def test_an_approach_blocked_by_a_parcel_above_fails():
    # Box 2 lies on box 1 and covers its centre; box 1's face is free 60 mm from the centre.
    sim, grip = _world([_box(1, (0.3, 0.2, 0.1), (0.0, 0.0, 0.05)), _box(2, (0.1, 0.1, 0.08), (-0.05, 0.0, 0.14))])
    try:
        free = _top(sim, 1, (0.11, 0.0))
        assert grip.approach_clear(free, UP, 1)[0]
        under = np.array([-0.05, 0.0, 0.1])  # box 1's face point straight under box 2
        clear, blocker = grip.approach_clear(under, UP, 1)
        assert not clear and blocker == 2
        attempt = grip.pick(under, UP, target=1)
        assert not attempt.success and attempt.cause == "approach_blocked"
        # Tilted approach axis: the cylinder passes box 2's corner 2 cm off, so an approach along a
        # 45-degree normal from the free point reaches in.
        assert grip.approach_clear(free, (math.sqrt(0.5), 0.0, math.sqrt(0.5)), 1)[0]
    finally:
        sim.close()
