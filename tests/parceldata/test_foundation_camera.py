"""Camera geometry and plane fits against analytic cases."""

import numpy as np
import pytest

from parceldata import camera, geometry, labels, masks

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
    # Rotated 90 degrees (labels v2): P1->P2 is the more horizontal edge pair, here the short upper
    # edge, pointing right (v1 took the long edge, vertical here, with an unbounded slope).
    c = np.array([[0, 0], [4, 0], [4, 10], [0, 10]], float)
    out = labels.order_corners(c)
    np.testing.assert_allclose(out, [[0, 0], [4, 0], [4, 10], [0, 10]])
    np.testing.assert_allclose(out[1] - out[0], out[2] - out[3])  # P4->P3 parallel to P1->P2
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


def _rectangle(w: float, h: float, deg: float, centre=(100.0, 80.0)) -> np.ndarray:
    a = np.radians(deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2 @ R.T + np.asarray(centre)


@pytest.mark.parametrize("w,h", [(40.0, 16.0), (16.0, 40.0), (30.0, 29.0)])
def test_keypoint_order_keeps_the_slope_bounded_and_flips_only_at_45_degrees(w, h):
    """Rotating a rectangle through 0..180 deg in the image: |slope(P1->P2)| <= 1 throughout, P4->P3
    parallel to P1->P2, P1 left of P2, and the corner that is P1 changes only where the edge pairs
    cross +-45 deg (datasets/README.md, "Keypoint order")."""
    step = 0.25
    prev, flips = None, []
    for deg in np.arange(0.0, 180.0 + step / 2, step):
        rect = _rectangle(w, h, deg)  # corner k of the unrotated rectangle stays corner k
        perm = labels.corner_order(rect[[2, 0, 3, 1]])  # scrambled input order
        p = rect[[2, 0, 3, 1]][perm]
        assert abs(labels.slope(p[0], p[1])) <= 1.0 + 1e-9, deg
        assert p[1][0] > p[0][0]
        np.testing.assert_allclose(p[1] - p[0], p[2] - p[3], atol=1e-9)
        np.testing.assert_allclose(labels.diagonal_intersection(p), [100.0, 80.0], atol=1e-9)
        p1 = int(np.argmin(np.linalg.norm(rect - p[0], axis=1)))  # which physical corner is P1
        if prev is not None and p1 != prev:
            flips.append(deg)
        prev = p1
    # One flip per crossing of 45 deg and 135 deg (edge directions at +-45 deg), nowhere else.
    assert len(flips) == 2, flips
    assert flips[0] == pytest.approx(45.0, abs=step) and flips[1] == pytest.approx(135.0, abs=step)


def test_keypoint_order_does_not_depend_on_which_edge_is_longer():
    """v1 flipped the labelling of a near-square face when a 1 px change swapped its long edge."""
    for deg in (10.0, 30.0, -20.0):
        a = labels.order_corners(_rectangle(30.0, 29.0, deg))
        b = labels.order_corners(_rectangle(29.0, 30.0, deg))
        assert np.linalg.norm(a[0] - b[0]) < 1.0 and np.linalg.norm(a[1] - b[1]) < 1.0


def test_vertical_edges_give_infinite_slope_but_labels_never_have_one():
    assert labels.slope(np.array([0.0, 0.0]), np.array([0.0, 5.0])) == float("inf")
    p = labels.order_corners(_rectangle(20.0, 10.0, 90.0))
    assert abs(labels.slope(p[0], p[1])) <= 1.0 and abs(labels.slope(p[3], p[2])) <= 1.0


def test_cup_radius_px_is_half_the_diameter_times_f_over_depth():
    # A 30 mm cup at 1 m with f = 500 px has a radius of 15 mm * 500 / 1000 mm = 7.5 px.
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    assert labels.cup_radius_px(K, 1.0, 0.03) == pytest.approx(7.5)
    assert labels.cup_radius_px(K, 2.0, 0.03) == pytest.approx(3.75)
    K2 = np.array([[400.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])  # fx, fy averaged: 500
    assert labels.cup_radius_px(K2, 0.5, 0.04) == pytest.approx(20.0)


def test_projected_area_counts_the_face_outside_the_image():
    # A 40 x 20 px square face from u = -20 to 20 (pixel centres -19.5.. included) half outside a 30x30 image.
    tri = np.array([[[-20.5, 4.5], [19.5, 4.5], [19.5, 24.5]], [[-20.5, 4.5], [19.5, 24.5], [-20.5, 24.5]]])
    inside = masks.rasterize_triangles(tri, 30, 30)
    assert inside.sum() == 20 * 20  # columns 0..19, rows 5..24
    assert labels.projected_area_px(tri, 30, 30) == 40 * 20
    assert labels.touches_border(inside)
    visible = inside.copy()
    assert labels.occlusion_degree(visible, inside, labels.projected_area_px(tri, 30, 30)) == pytest.approx(0.5)
    # Entirely inside: the same count as the in-image raster.
    tri2 = tri + [25.0, 0.0]
    assert labels.projected_area_px(tri2, 30, 60) == masks.rasterize_triangles(tri2, 30, 60).sum() == 800


def test_lift_pixel_takes_the_window_median_of_valid_depths():
    """Analytic: f = 500 px, principal point (80, 60); a pixel 50 px right of it at 1 m lies 0.1 m right."""
    K = camera.intrinsics(500.0, 500.0, 80.0, 60.0)
    depth = np.full((120, 160), 1.0, np.float32)
    assert camera.lift_pixel(np.array([130.0, 60.0]), depth, K) == pytest.approx([0.1, 0.0, 1.0])
    depth[60, 130] = 0.0  # a missing reading at the pixel: its 3x3 window still has 8
    depth[59, 129] = 5.0  # one outlier in the window: the median ignores it
    assert camera.lift_pixel(np.array([130.0, 60.0]), depth, K) == pytest.approx([0.1, 0.0, 1.0])
    assert camera.lift_pixel(np.array([130.0, 60.0]), depth, K, window=0) is None  # the pixel alone has none
    depth[:] = np.nan
    assert camera.lift_pixel(np.array([10.0, 10.0]), depth, K) is None
    assert camera.lift_pixel(np.array([160.4, 10.0]), np.ones((120, 160)), K) is None  # rounds outside the image
    # at the border the window is clipped, not wrapped
    assert camera.lift_pixel(np.array([0.0, 0.0]), np.full((120, 160), 2.0), K) == pytest.approx([-0.32, -0.24, 2.0])
