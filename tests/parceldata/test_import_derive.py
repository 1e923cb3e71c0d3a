"""Label derivation from masks + real (noisy, holed) depth, against an analytically ray-cast box."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from parceldata import camera, geometry, labels, masks, testing_captures
from parceldata.derive import DeriveConfig, Instance, derive_parcel, derive_scene, intersect_plane

W, H = testing_captures.BOX_SIZE
K = testing_captures.BOX_K  # a 160x120 camera, f = 150 px


def raycast_box(R: np.ndarray, centre: np.ndarray, size: np.ndarray):
    return testing_captures.raycast_box(R, centre, size, K, (H, W))


def tilted_box(rng: np.random.Generator, noise_m: float = 0.002, holes: float = 0.1):
    # Top face (local +z) tilted 20 deg about x and 12 deg about y from facing the camera.
    R = Rotation.from_euler("xy", [20, 12], degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    size = np.array([0.30, 0.20, 0.15])
    centre = np.array([0.02, -0.01, 1.0])
    depth, axis, sign = raycast_box(R, centre, size)
    visible = depth > 0
    top = (axis == 2) & (sign > 0)
    noisy = depth + rng.normal(0.0, noise_m, depth.shape)
    noisy[rng.random(depth.shape) < holes] = 0.0
    noisy[~visible] = 0.0
    return R, noisy, visible, top


def test_face_normal_within_3_deg_on_noisy_holed_tilted_box():
    rng = np.random.default_rng(0)
    R, depth, visible, top = tilted_box(rng)
    assert (visible & ~top).sum() > 200, "the fixture must show a side face too"
    parcel, face = derive_parcel(Instance(1, "box", visible), depth, K, None, rng, DeriveConfig())
    n_true = R[:, 2]
    assert geometry.angle_between_deg(parcel.sorting_face.normal_cam, n_true) < 3.0
    assert geometry.angle_between_deg(parcel.grasp.normal_cam, n_true) < 3.0
    iou = (face & top).sum() / (face | top).sum()
    assert iou > 0.85
    # Grasp: on the face, the 3-D point on the true top plane (within noise), and the Euler angles
    # reproduce the approach direction -n.
    u, v = parcel.grasp.point_px
    assert face[int(v), int(u)]
    p = np.array(parcel.grasp.point_cam)
    centre = np.array([0.02, -0.01, 1.0]) + R[:, 2] * 0.075
    assert abs((p - centre) @ n_true) < 0.004
    Rg = Rotation.from_euler("xyz", parcel.grasp.euler_deg, degrees=True).as_matrix()
    assert geometry.angle_between_deg(Rg[:, 2], -n_true) < 3.0
    # Keypoints: four, inside the face, their diagonals cross near the face centre.
    kp = np.array([[k.u, k.v] for k in parcel.keypoints])
    assert all(k.visibility == 2 for k in parcel.keypoints)
    assert np.allclose(labels.order_corners(kp), kp)
    assert parcel.pickable and parcel.sorting_face.source == "ransac_rect"
    assert 0.9 <= parcel.occlusion_degree <= 1.0
    # Masks by construction: face inside visible, bbox tight, area = pixels.
    assert not (face & ~visible).any()
    assert parcel.bbox == masks.bbox_of_mask(visible) and parcel.area == int(visible.sum())


def test_occluded_face_with_annotated_polygon_gives_mask_ratio():
    rng = np.random.default_rng(1)
    R, depth, visible, top = tilted_box(rng, holes=0.05)
    rows, cols = np.nonzero(top)
    # Annotated complete face: the convex hull of the true top face; hide its left 40 %.
    import cv2

    hull = cv2.convexHull(np.stack([cols, rows], 1).astype(np.int32))[:, 0, :]
    cut = int(np.percentile(cols, 40))
    occluded = visible.copy()
    occluded[:, :cut] = False
    parcel, face = derive_parcel(Instance(1, "box", occluded, face_polygon=hull), depth, K, None, rng,
                                 DeriveConfig())
    complete = masks.decode(parcel.sorting_face.complete)
    assert parcel.sorting_face.source == "annotated"
    assert parcel.occlusion_degree == pytest.approx(labels.occlusion_degree(face, complete))
    assert 0.45 < parcel.occlusion_degree < 0.75
    assert geometry.angle_between_deg(parcel.sorting_face.normal_cam, R[:, 2]) < 3.0


def test_without_depth_3d_fields_are_absent():
    rng = np.random.default_rng(2)
    _, _, visible, _ = tilted_box(rng)
    parcel, face = derive_parcel(Instance(3, "pouch", visible), None, K, None, rng, DeriveConfig())
    assert parcel.grasp.point_cam is None and parcel.grasp.normal_cam is None and parcel.grasp.euler_deg is None
    assert parcel.sorting_face.normal_cam is None and parcel.sorting_face.source == "mask_rect"
    assert (face == visible).all()
    assert parcel.keypoints is not None and parcel.size_m is None and parcel.pose_world is None


def test_all_holes_falls_back_to_2d():
    rng = np.random.default_rng(3)
    _, depth, visible, _ = tilted_box(rng)
    parcel, _ = derive_parcel(Instance(1, "box", visible), np.zeros_like(depth), K, None, rng, DeriveConfig())
    assert parcel.sorting_face.normal_cam is None and parcel.grasp.point_cam is None


def test_derive_scene_regions_and_world_normal():
    rng = np.random.default_rng(4)
    R, depth, visible, top = tilted_box(rng)
    T = camera.look_at(np.array([0.0, 0.0, 1.5]), np.array([0.0, 0.0, 0.0]))
    parcels, regions = derive_scene([Instance(7, "box", visible)], visible.shape, depth, K, T, rng,
                                    DeriveConfig())
    (p,) = parcels
    face = masks.decode(p.sorting_face.visible)
    assert set(np.unique(regions)) <= {0, 1, 2}
    assert ((regions == 1) == face).all()
    assert ((regions == 2) == (visible & ~face)).all()
    nw = camera.rotate(T, np.array(p.sorting_face.normal_cam))[0]
    assert np.allclose(nw, p.sorting_face.normal_world, atol=1e-6)


def test_intersect_plane_analytic():
    plane = geometry.fit_plane_lstsq(np.array([[0, 0, 2.0], [1, 0, 2.0], [0, 1, 2.0]]))
    pts = intersect_plane(np.array([[K[0, 2], K[1, 2]], [K[0, 2] + 150, K[1, 2]]]), K, plane)
    assert np.allclose(pts, [[0, 0, 2.0], [2.0, 0, 2.0]])


def test_keypoints_are_the_picking_rectangle_shrunk_on_the_face_plane():
    """On a tilted face the keypoints equal the true picking rectangle (shrunk in 3-D, then projected),
    as the generator makes them, within half a pixel."""
    rng = np.random.default_rng(1)
    R, depth, visible, top = tilted_box(rng, noise_m=0.001, holes=0.02)
    parcel, _ = derive_parcel(Instance(1, "box", visible), depth, K, None, rng, DeriveConfig())
    size, centre = np.array([0.30, 0.20, 0.15]), np.array([0.02, -0.01, 1.0])
    hx, hy, hz = size / 2
    corners = centre + np.array([[-hx, -hy, hz], [hx, -hy, hz], [hx, hy, hz], [-hx, hy, hz]]) @ R.T
    truth = labels.order_corners(camera.project(labels.picking_rectangle_3d(corners, 0.5), K))
    kp = np.array([[k.u, k.v] for k in parcel.keypoints])
    assert np.abs(kp - truth).max() < 0.5, np.abs(kp - truth).max()  # shrinking in the image: 0.86 px off
