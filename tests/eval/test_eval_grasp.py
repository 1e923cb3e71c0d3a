"""Grasp pose from a region and depth against known planes; the keypoint normal; the error metrics."""

from __future__ import annotations

import numpy as np
import pytest
from parceldata.eval import grasp

from parceldata import camera, geometry

W, H = 160, 120
K = camera.intrinsics_from_fov(W, H, 50.0)


def plane_depth(normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(H, W) exact z-depth (metres) of the plane n . (p - point) = 0 seen through K."""
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    t = (normal @ point) / (rays @ normal)  # z = t because rays have z = 1
    return t


def tilted_normal(deg: float) -> np.ndarray:
    """Outward normal facing the camera (towards -z), tilted by ``deg`` about the camera x axis."""
    a = np.radians(deg)
    return np.array([0.0, np.sin(a), -np.cos(a)])


def corrupted_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 25° plane at 0.8 m with sigma = 2 mm depth noise, 30 % outliers and 10 % missing depth."""
    n = tilted_normal(25.0)
    depth = plane_depth(n, np.array([0.0, 0.0, 0.8]))
    region = np.zeros((H, W), bool)
    region[20:100, 30:130] = True
    noisy = depth + rng.normal(0.0, 0.002, depth.shape)
    u = rng.random(depth.shape)
    outlier = region & (u < 0.30)
    missing = region & (u >= 0.30) & (u < 0.40)
    # Outliers as a sensor and clutter make them: flying pixels and parcel edges well in front of the face.
    noisy[outlier] -= rng.uniform(0.03, 0.30, int(outlier.sum()))
    noisy[missing] = 0.0
    return noisy, region, n


def test_ransac_recovers_plane_where_least_squares_fails():
    rng = np.random.default_rng(7)
    depth, region, n_true = corrupted_scene(rng)
    pose = grasp.grasp_pose_from_region(
        region, depth, K, np.random.default_rng(0), threshold_m=0.005, iterations=200
    )
    err_ransac = geometry.angle_between_deg(pose.normal_cam, n_true)
    assert err_ransac < 1.0, err_ransac
    assert pose.normal_cam @ (-pose.position_cam) > 0  # outward: towards the camera
    assert 0.55 < pose.inlier_ratio < 0.75  # about 60 / 90 of the valid points lie on the plane
    lsq = geometry.fit_plane_lstsq(grasp.region_points(region, depth, K))
    err_lsq = geometry.angle_between_deg(geometry.orient_towards(lsq.normal, -pose.position_cam), n_true)
    assert err_lsq > 1.0, err_lsq  # the same case defeats a plain least-squares fit
    # The sorting position is the centre of the inliers, on the true plane.
    assert abs(n_true @ (pose.position_cam - np.array([0, 0, 0.8]))) < 0.002
    u, v = pose.point_px
    assert region[int(round(v)), int(round(u))]


def test_ransac_pose_is_deterministic_and_skips_holes():
    rng = np.random.default_rng(1)
    depth, region, _ = corrupted_scene(rng)
    a = grasp.grasp_pose_from_region(region, depth, K, np.random.default_rng(5))
    b = grasp.grasp_pose_from_region(region, depth, K, np.random.default_rng(5))
    np.testing.assert_array_equal(a.normal_cam, b.normal_cam)
    assert a.n_points == int((region & (depth > 0)).sum())
    with pytest.raises(ValueError, match="fewer than"):
        grasp.grasp_pose_from_region(region, np.zeros_like(depth), K, np.random.default_rng(0))


def test_keypoint_normal_eq11_matches_the_plane_on_clean_depth():
    n_true = tilted_normal(30.0)
    depth = plane_depth(n_true, np.array([0.0, 0.0, 0.7]))
    kps = np.array([[50.0, 40.0], [110.0, 40.0], [110.0, 80.0], [50.0, 80.0]])
    pose = grasp.grasp_pose_from_keypoints(kps, depth, K)
    assert geometry.angle_between_deg(pose.normal_cam, n_true) < 0.05
    assert pose.point_px == pytest.approx((80.0, 60.0))
    region = np.zeros((H, W), bool)
    region[40:81, 50:111] = True
    ransac = grasp.grasp_pose_from_region(region, depth, K, np.random.default_rng(0))
    assert geometry.angle_between_deg(ransac.normal_cam, pose.normal_cam) < 0.05
    with pytest.raises(ValueError, match="no depth"):
        grasp.grasp_pose_from_keypoints(kps, np.zeros_like(depth), K)


def test_error_metrics_analytic():
    assert grasp.position_errors_px([[0, 0], [1, 1]], [[3, 4], [1, 1]]).tolist() == [5.0, 0.0]
    assert grasp.position_errors_mm([[0, 0, 1.0]], [[0, 0.003, 1.004]])[0] == pytest.approx(5.0)
    ang = grasp.normal_angle_errors_rad([[1, 0, 0], [0, 0, 1], [0, 0, 2]], [[0, 1, 0], [0, 0, -1], [0, 0, 1]])
    np.testing.assert_allclose(ang, [np.pi / 2, np.pi, 0.0], atol=1e-12)
    assert grasp.mae(grasp.abs_errors([0.2, 0.9], [0.5, 0.8])) == pytest.approx(0.2)
    assert grasp.mae(np.array([])) is None
    assert grasp.mean_std([12.0, 13.0, 14.0]) == pytest.approx((13.0, 1.0))
    assert grasp.mean_std([2.0]) == (2.0, 0.0)
