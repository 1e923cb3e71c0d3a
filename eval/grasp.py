"""Grasp pose from a sorting region and depth, the keypoint normal, and the grasp error metrics.

Region route (seed 001, section 2.3 and section 3.2): back-project the region's depth to a point
cloud (camera frame, metres), fit the sorting plane with RANSAC (seeded; inlier threshold and
iteration count set by the caller; least-squares refit on the inliers), take the sorting position as
the centre of the inliers, and orient the plane's normal outward, towards the camera. The suction
tool approaches along the negative of that normal ("the reverse ... of the normal vector", seed 001).

Keypoint route (seed 000, eq. 11): lift three of the four picking-rectangle keypoints with depth and
take n = P1P2 x P1P3, oriented the same way; the position is the crossing of the diagonals.

Error metrics (seed 001 Table 5): position MAE in pixels and in millimetres (3-D, camera frame),
pose MAE as the angle between predicted and true outward normals (degrees and radians), occlusion
degree MAE, and mean ± standard deviation of any of them over repeated runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from parceldata import camera, geometry, labels
from parceldata.camera import lift_pixel  # noqa: F401 - part of this module's API


@dataclass(frozen=True)
class GraspPose:
    """A sorting pose in the camera frame (OpenCV: x right, y down, z forward)."""

    position_cam: np.ndarray  # (3,) metres
    point_px: tuple[float, float]  # (u, v) projection of position_cam
    normal_cam: np.ndarray  # (3,) outward unit normal, pointing towards the camera
    euler_deg: tuple[float, float, float]  # (alpha, beta, theta) of R_cam_grasp, extrinsic x-y-z
    n_points: int  # valid depth points used
    inlier_ratio: float  # RANSAC inliers / n_points (1.0 for the keypoint route)


def region_points(region: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points in metres of the ``region`` (H, W) bool pixels with a depth reading.

    ``depth_m`` is (H, W) float metres along z, 0 or non-finite = no reading (skipped: zeros and holes).
    """
    pts, _ = camera.depth_to_points(depth_m, K, mask=np.asarray(region, dtype=bool))
    return pts


def grasp_pose_from_region(
    region: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    *,
    threshold_m: float = 0.005,
    iterations: int = 200,
    min_points: int = 30,
) -> GraspPose:
    """Seed 001 section 2.3: RANSAC sorting plane of a region and its centre.

    ``region`` (H, W) bool, ``depth_m`` (H, W) metres (0 = no reading), ``K`` 3x3 pixels. RANSAC draws
    from ``rng``; ``threshold_m`` is the inlier distance in metres. The position is the mean of the
    inlier points; the normal is the plane normal flipped to point from the surface to the camera;
    the in-plane x axis of the grasp frame is the principal direction of the inliers (the face's long
    axis). Raises ``ValueError`` with fewer than ``min_points`` valid points.
    """
    K = np.asarray(K, dtype=np.float64)
    pts = region_points(region, depth_m, K)
    if len(pts) < max(3, min_points):
        raise ValueError(f"region has {len(pts)} points with depth, fewer than {max(3, min_points)}")
    plane = geometry.fit_plane_ransac(pts, rng, threshold=threshold_m, iterations=iterations)
    inl = pts[plane.inliers]
    position = inl.mean(axis=0)
    normal = geometry.orient_towards(plane.normal, -position)
    # Long axis: first principal direction of the inliers (it lies in the plane up to noise).
    _, _, vt = np.linalg.svd(inl - position, full_matrices=False)
    euler = geometry.euler_deg(geometry.grasp_rotation(normal, vt[0]))
    uv = camera.project(position[None], K)[0]
    return GraspPose(
        position_cam=position,
        point_px=(float(uv[0]), float(uv[1])),
        normal_cam=normal,
        euler_deg=euler,
        n_points=len(pts),
        inlier_ratio=float(plane.inliers.mean()),
    )


def grasp_pose_from_keypoints(
    keypoints_uv: np.ndarray, depth_m: np.ndarray, K: np.ndarray, *, window: int = 1
) -> GraspPose:
    """Seed 000 eq. 11: the normal n = P1P2 x P1P3 of three lifted keypoints, oriented to the camera.

    ``keypoints_uv`` is (4, 2) pixels in P1..P4 order. The position is the diagonal crossing of the
    four keypoints (the sorting position of seed 000), lifted with depth. Raises ``ValueError`` if
    P1, P2, P3 or the crossing has no depth or the three points are collinear.
    """
    kp = np.asarray(keypoints_uv, dtype=np.float64).reshape(4, 2)
    K = np.asarray(K, dtype=np.float64)
    lifted = [lift_pixel(kp[i], depth_m, K, window) for i in range(3)]
    if any(p is None for p in lifted):
        raise ValueError("a keypoint among P1..P3 has no depth reading")
    normal = geometry.keypoint_normal(*lifted)
    centre_uv = labels.diagonal_intersection(kp)
    position = lift_pixel(centre_uv, depth_m, K, window)
    if position is None:
        raise ValueError("the keypoints' diagonal crossing has no depth reading")
    normal = geometry.orient_towards(normal, -position)
    euler = geometry.euler_deg(geometry.grasp_rotation(normal, lifted[1] - lifted[0]))
    return GraspPose(
        position_cam=position,
        point_px=(float(centre_uv[0]), float(centre_uv[1])),
        normal_cam=normal,
        euler_deg=euler,
        n_points=3,
        inlier_ratio=1.0,
    )


# ------------------------------------------------------------------------------ error metrics ---


def position_errors_px(pred_uv: np.ndarray, gt_uv: np.ndarray) -> np.ndarray:
    """(N,) Euclidean distances in pixels between (N, 2) predicted and true grasp points (u, v)."""
    p, g = _pair(pred_uv, gt_uv, 2)
    return np.linalg.norm(p - g, axis=1)


def position_errors_mm(pred_cam: np.ndarray, gt_cam: np.ndarray) -> np.ndarray:
    """(N,) 3-D distances in millimetres between (N, 3) predicted and true grasp points in metres."""
    p, g = _pair(pred_cam, gt_cam, 3)
    return 1000.0 * np.linalg.norm(p - g, axis=1)


def normal_angle_errors_rad(pred_normal: np.ndarray, gt_normal: np.ndarray) -> np.ndarray:
    """(N,) angles in radians, in [0, pi], between (N, 3) predicted and true outward normals.

    Uses atan2(|a x b|, a . b), which stays accurate near 0 where arccos of a dot product does not.
    """
    p, g = _pair(pred_normal, gt_normal, 3)
    pn, gn = np.linalg.norm(p, axis=1), np.linalg.norm(g, axis=1)
    if np.any(pn < 1e-12) or np.any(gn < 1e-12):
        raise ValueError("normals must be non-zero")
    return np.arctan2(np.linalg.norm(np.cross(p, g), axis=1), np.einsum("ij,ij->i", p, g))


def abs_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(N,) absolute differences of two (N,) arrays (e.g. occlusion degrees in [0, 1])."""
    p = np.asarray(pred, dtype=np.float64).reshape(-1)
    g = np.asarray(gt, dtype=np.float64).reshape(-1)
    if p.shape != g.shape:
        raise ValueError(f"pred {p.shape} and gt {g.shape} differ in length")
    return np.abs(p - g)


def mae(errors: np.ndarray) -> float | None:
    """Mean of absolute errors; ``None`` for an empty array (nothing matched)."""
    e = np.abs(np.asarray(errors, dtype=np.float64).reshape(-1))
    return float(e.mean()) if e.size else None


def mean_std(values: list[float] | np.ndarray) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof = 1; 0 for a single run) over repeated runs.

    Seed 001 Table 5 reports "MAE ± std" over several groups of experiments this way.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("no runs")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _pair(a: np.ndarray, b: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=np.float64).reshape(-1, d)
    b = np.asarray(b, dtype=np.float64).reshape(-1, d)
    if a.shape != b.shape:
        raise ValueError(f"pred {a.shape} and gt {b.shape} differ")
    return a, b
