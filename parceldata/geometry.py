"""Pure geometry shared by label derivation (synth and import) and evaluation.

Plane fits (least squares and RANSAC), the keypoint normal of seed 000 eq. 11, and the grasp
frame with its Euler angles. No files, no simulator, no global random state: RANSAC takes a
``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Plane:
    """The plane ``normal . p + offset = 0``; ``normal`` is a unit vector."""

    normal: np.ndarray  # (3,)
    offset: float
    centroid: np.ndarray  # (3,) mean of the points used for the final fit
    inliers: np.ndarray  # (N,) bool over the input points

    def distance(self, points: np.ndarray) -> np.ndarray:
        return np.abs(np.asarray(points) @ self.normal + self.offset)


def fit_plane_lstsq(points: np.ndarray) -> Plane:
    """Total-least-squares plane through (N >= 3, 3) points (smallest singular vector)."""
    p = _check_points(points)
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[-1] / np.linalg.norm(vt[-1])
    return Plane(normal=n, offset=float(-n @ c), centroid=c, inliers=np.ones(len(p), dtype=bool))


def fit_plane_ransac(points: np.ndarray, rng: np.random.Generator, *, threshold: float = 0.005,
                     iterations: int = 200, min_inliers: int = 3) -> Plane:
    """RANSAC plane (Fischler & Bolles 1981) with a least-squares refit on the inliers.

    ``threshold`` is the inlier distance in metres. Hypotheses come from 3 points drawn with ``rng``;
    the one with the most inliers wins (ties: the first), then the plane is refit on its inliers
    and the inlier set recomputed once. Used for the sorting plane of seed 001, section 2.3.
    """
    p = _check_points(points)
    n_pts = len(p)
    if iterations < 1:
        raise ValueError("iterations must be >= 1")
    # Draw all hypotheses at once: (iterations, 3) distinct indices per row.
    idx = np.argsort(rng.random((iterations, n_pts)), axis=1)[:, :3] if n_pts <= 64 else \
        _three_distinct(rng, n_pts, iterations)
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    if not ok.any():
        raise ValueError("all RANSAC samples were degenerate (collinear points)")
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    # Count inliers hypothesis by hypothesis in chunks to bound memory for large clouds.
    best_count, best = -1, 0
    for start in range(0, len(normals), 32):
        d = np.abs(p @ normals[start:start + 32].T + offsets[start:start + 32])
        counts = (d <= threshold).sum(axis=0)
        j = int(np.argmax(counts))
        if counts[j] > best_count:
            best_count, best = int(counts[j]), start + j
    inliers = np.abs(p @ normals[best] + offsets[best]) <= threshold
    if inliers.sum() < max(3, min_inliers):
        raise ValueError(f"RANSAC found only {int(inliers.sum())} inliers")
    refit = fit_plane_lstsq(p[inliers])
    inliers = refit.distance(p) <= threshold
    refit = fit_plane_lstsq(p[inliers]) if inliers.sum() >= 3 else refit
    return Plane(normal=refit.normal, offset=refit.offset, centroid=refit.centroid, inliers=inliers)


def _three_distinct(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    i = rng.integers(0, n, size=k)
    j = (i + rng.integers(1, n, size=k)) % n
    m = rng.integers(0, n - 2, size=k)
    # Map m to a value distinct from i and j.
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    m = m + (m >= lo)
    m = m + (m >= hi)
    return np.stack([i, j, m], axis=1)


def _check_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    if len(p) < 3:
        raise ValueError(f"a plane needs at least 3 points, got {len(p)}")
    if not np.isfinite(p).all():
        raise ValueError("points contain NaN or infinity")
    return p


def orient_towards(normal: np.ndarray, viewpoint_dir: np.ndarray) -> np.ndarray:
    """Flip ``normal`` so that it points along ``viewpoint_dir`` (e.g. from the surface to the camera)."""
    n = np.asarray(normal, dtype=np.float64)
    return -n if float(n @ np.asarray(viewpoint_dir, dtype=np.float64)) < 0 else n


def keypoint_normal(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray) -> np.ndarray:
    """Seed 000 eq. 11: n = P1P2 x P1P3 from three 3-D keypoints, as a unit vector.

    The sign follows the cross product; orient it with :func:`orient_towards` for the outward normal.
    """
    n = np.cross(np.asarray(p2, float) - p1, np.asarray(p3, float) - p1)
    norm = np.linalg.norm(n)
    if norm < 1e-12:
        raise ValueError("keypoints are collinear: no plane")
    return n / norm


def grasp_rotation(normal_cam: np.ndarray, long_axis_cam: np.ndarray | None = None) -> np.ndarray:
    """R_cam_grasp: z = -normal (the approach direction), x = the face's long axis made orthogonal.

    Without a long axis (or one parallel to the normal), x is the camera x axis made orthogonal.
    """
    n = np.asarray(normal_cam, dtype=np.float64)
    z = -n / np.linalg.norm(n)
    for cand in ([long_axis_cam] if long_axis_cam is not None else []) + [np.array([1.0, 0, 0]),
                                                                          np.array([0, 1.0, 0])]:
        x = np.asarray(cand, dtype=np.float64) - z * float(np.dot(cand, z))
        if np.linalg.norm(x) > 1e-6:
            break
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def euler_deg(R: np.ndarray) -> tuple[float, float, float]:
    """(alpha, beta, theta) in degrees: extrinsic x-y-z Euler angles of a rotation matrix."""
    a, b, t = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_euler("xyz", degrees=True)
    return (float(a), float(b), float(t))


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in degrees, in [0, 180]."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def quaternion_xyzw(T: np.ndarray) -> tuple[float, float, float, float]:
    q = Rotation.from_matrix(np.asarray(T, dtype=np.float64)[:3, :3]).as_quat()  # scipy is xyzw
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
