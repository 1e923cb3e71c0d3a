"""Camera geometry and plane fits against analytic cases."""

import numpy as np
import pytest

from parceldata import camera, geometry, labels

K = camera.intrinsics(500.0, 400.0, 319.5, 239.5)


def test_project_known_point():
    # A point 2 m ahead, 0.2 m right and 0.1 m down lands at (cx + fx*0.1, cy + fy*0.05).
    uv = camera.project(np.array([[0.2, 0.1, 2.0]]), K)
    np.testing.assert_allclose(uv, [[319.5 + 50.0, 239.5 + 20.0]])


def test_backproject_inverts_project():
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-1, 1, 50), rng.uniform(0.5, 3, 50)])
    np.testing.assert_allclose(camera.backproject(camera.project(p, K), p[:, 2], K), p, atol=1e-12)


def test_depth_to_points_skips_holes_and_gives_a_plane():
    d = np.full((6, 8), 1.5)
    d[2, 3] = 0.0
    d[4, 4] = np.nan
    pts, uv = camera.depth_to_points(d, K)
    assert len(pts) == 46 and not np.any((uv[:, 0] == 3) & (uv[:, 1] == 2))
    np.testing.assert_allclose(pts[:, 2], 1.5)


def test_look_at_straight_down_and_transforms():
    T = camera.look_at(np.array([0.1, 0.2, 1.0]), np.array([0.1, 0.2, 0.0]))
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)  # optical axis points down
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    # The world point under the camera is on the optical axis 1 m ahead.
    p_cam = camera.transform(camera.invert(T), np.array([[0.1, 0.2, 0.0]]))
    np.testing.assert_allclose(p_cam, [[0, 0, 1.0]], atol=1e-12)


def test_look_at_horizontal_has_image_down_along_world_down():
    T = camera.look_at(np.zeros(3), np.array([1.0, 0, 0]))
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # image y (down) = world -z
    np.testing.assert_allclose(T[:3, 0], [0, -1, 0], atol=1e-12)  # image x (right) = world -y


def test_depth_png_round_trip_and_invalid():
    d = np.array([[0.0, 1.2344, np.nan, -1.0, 70.0]])
    png = camera.metres_to_depth_png(d)
    assert png.dtype == np.uint16 and png.tolist() == [[0, 1234, 0, 0, 0]]
    np.testing.assert_allclose(camera.depth_png_to_metres(png), [[0, 1.234, 0, 0, 0]], atol=1e-6)


def test_lstsq_plane_exact():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-1, 1, (100, 2))
    n = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    z = (0.7 - n[0] * xy[:, 0] - n[1] * xy[:, 1]) / n[2]
    pl = geometry.fit_plane_lstsq(np.column_stack([xy, z]))
    assert geometry.angle_between_deg(geometry.orient_towards(pl.normal, n), n) < 1e-6


def test_keypoint_normal_eq11():
    n = geometry.keypoint_normal(np.array([0, 0, 1.0]), np.array([1.0, 0, 1]), np.array([0, 1.0, 1]))
    np.testing.assert_allclose(n, [0, 0, 1])
    with pytest.raises(ValueError, match="collinear"):
        geometry.keypoint_normal(np.zeros(3), np.ones(3), 2 * np.ones(3))


def test_grasp_rotation_is_proper_and_approaches_along_minus_normal():
    n = np.array([0.1, -0.2, -0.97])
    n /= np.linalg.norm(n)
    R = geometry.grasp_rotation(n, np.array([1.0, 0.2, 0]))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], -n, atol=1e-12)


def test_order_corners_fixed_order():
    # A 10 x 4 rectangle given in a scrambled order: P1->P2 is the upper long edge, left to right.
    c = np.array([[10, 4], [0, 0], [0, 4], [10, 0]], float)
    np.testing.assert_allclose(labels.order_corners(c), [[0, 0], [10, 0], [10, 4], [0, 4]])
    # Rotated 90 degrees the long edge is vertical and runs downwards.
    c = np.array([[0, 0], [4, 0], [4, 10], [0, 10]], float)
    out = labels.order_corners(c)
    assert np.linalg.norm(out[1] - out[0]) == pytest.approx(10)
    np.testing.assert_allclose(out[1] - out[0], out[2] - out[3])  # P4->P3 parallel to P1->P2
    assert out[1][1] > out[0][1]
    np.testing.assert_allclose(labels.diagonal_intersection(out), [2, 5])


def test_occlusion_degree_and_regions():
    complete = np.zeros((4, 4), bool)
    complete[:2, :] = True
    visible = complete.copy()
    visible[0, :2] = False
    assert labels.occlusion_degree(visible, complete) == pytest.approx(6 / 8)
    inst = np.zeros((4, 4), np.uint16)
    inst[:3] = 1
    reg = labels.regions_map(inst, {1: visible})
    assert reg[0, 0] == 2 and reg[1, 0] == 1 and reg[3, 0] == 0 and reg[2, 2] == 2


def test_corner_order_is_a_permutation_and_restores_order_after_a_flip():
    rng = np.random.default_rng(5)
    for _ in range(50):
        w, h, a = rng.uniform(5, 40), rng.uniform(5, 40), rng.uniform(-np.pi, np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        rect = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2 @ R.T + rng.uniform(50, 100, 2)
        ordered = labels.order_corners(rng.permutation(rect))
        perm = labels.corner_order(ordered)
        assert sorted(perm.tolist()) == [0, 1, 2, 3] and perm.tolist() == [0, 1, 2, 3]
        mirrored = ordered * [-1, 1] + [200, 0]  # a horizontal flip
        np.testing.assert_allclose(mirrored[labels.corner_order(mirrored)], labels.order_corners(mirrored))
        np.testing.assert_allclose(mirrored[labels.corner_order(mirrored)], mirrored[[1, 0, 3, 2]], atol=1e-9)
