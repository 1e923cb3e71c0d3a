"""Pinhole camera geometry, pure numpy (no simulator, no files).

Conventions: the camera frame is OpenCV's (x right, y down, z forward); pixel points are
(u, v) = (column, row) with pixel (r, c) centred at (c, r); poses are 4x4 ``T_parent_child`` so that
``p_parent = T_parent_child @ p_child``.
"""

from __future__ import annotations

import numpy as np


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def intrinsics_from_fov(width: int, height: int, fov_y_deg: float) -> np.ndarray:
    """K for a vertical field of view, principal point at the image centre (pixel-centre convention)."""
    fy = 0.5 * height / np.tan(np.deg2rad(fov_y_deg) / 2)
    return intrinsics(fy, fy, (width - 1) / 2.0, (height - 1) / 2.0)


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points (z > 0) -> (N, 2) pixel (u, v)."""
    p = np.asarray(points_cam, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_cam must be (N, 3), got {p.shape}")
    z = p[:, 2:3]
    if np.any(z <= 0):
        raise ValueError("points behind or on the camera plane (z <= 0) cannot be projected")
    uvw = p @ np.asarray(K, dtype=np.float64).T
    return uvw[:, :2] / z


def backproject(uv: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixels and (N,) depths along z in metres -> (N, 3) camera-frame points."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth_m, dtype=np.float64).reshape(-1)
    if uv.shape[0] != z.shape[0]:
        raise ValueError(f"{uv.shape[0]} pixels but {z.shape[0]} depths")
    K = np.asarray(K, dtype=np.float64)
    x = (uv[:, 0] - K[0, 2]) * z / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def lift_pixel(uv: np.ndarray, depth_m: np.ndarray, K: np.ndarray, window: int = 1) -> np.ndarray | None:
    """Back-project pixel (u, v) with the median of the valid depths (finite, > 0) in its (2w+1)² window
    (clipped at the image border), or None when it lies outside the image or the window has none.

    The window makes the lift robust to a single missing or noisy reading at the pixel (a keypoint, a
    grasp point); ``window=0`` reads the pixel alone.
    """
    h, w = depth_m.shape
    c, r = int(round(float(uv[0]))), int(round(float(uv[1])))
    if not (0 <= r < h and 0 <= c < w):
        return None
    patch = np.asarray(depth_m[max(0, r - window):r + window + 1, max(0, c - window):c + window + 1], np.float64)
    valid = patch[np.isfinite(patch) & (patch > 0)]
    if valid.size == 0:
        return None
    return backproject(np.asarray(uv, np.float64)[None], np.array([float(np.median(valid))]), K)[0]


def depth_to_points(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Back-project an (H, W) metric depth map, skipping zeros (no reading) and non-finite values.

    Returns ``(points, pixels)``: (N, 3) camera-frame points in metres and the (N, 2) integer
    (u, v) pixels they came from.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {d.shape}")
    valid = np.isfinite(d) & (d > 0)
    if mask is not None:
        if mask.shape != d.shape:
            raise ValueError(f"mask {mask.shape} and depth {d.shape} differ in size")
        valid &= mask.astype(bool)
    rows, cols = np.nonzero(valid)
    uv = np.stack([cols, rows], axis=1)
    return backproject(uv.astype(np.float64), d[rows, cols], K), uv


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


def rotate(T: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Apply only the rotation of a 4x4 transform to (N, 3) direction vectors."""
    return np.asarray(vectors, dtype=np.float64).reshape(-1, 3) @ np.asarray(T, dtype=np.float64)[:3, :3].T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_cam`` of an OpenCV camera at ``eye`` looking at ``target``.

    The image's "up" (-y) is aligned with ``up`` as far as possible; for a straight-down view
    (optical axis parallel to ``up``) world +y is taken as image up.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    if abs(np.dot(z, up / np.linalg.norm(up))) > 1 - 1e-9:
        up = np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)  # right = forward x up  (OpenCV: y down)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def depth_png_to_metres(depth: np.ndarray, depth_scale: float = 0.001) -> np.ndarray:
    """uint16 depth PNG (units of ``depth_scale`` m, 0 = no reading) -> float32 metres, 0 kept."""
    return depth.astype(np.float32) * np.float32(depth_scale)


def metres_to_depth_png(depth_m: np.ndarray, depth_scale: float = 0.001) -> np.ndarray:
    """float metres -> uint16 PNG units, rounding to nearest; non-finite, <= 0 or out of range -> 0."""
    d = np.asarray(depth_m, dtype=np.float64) / depth_scale
    d = np.where(np.isfinite(d) & (d > 0) & (d < 65535.5), np.rint(d), 0)
    return d.astype(np.uint16)


# ------------------------------------------------------------------------- camera models ---

# Horizontal fields of view of the intrinsics presets (degrees); pixels are square and the
# principal point is the image centre. Kinect v1 colour/depth 57 deg; Kinect v2 depth camera
# 70.6 deg; RealSense D435 colour camera 69.4 deg (the vendors' datasheets).
CAMERA_HFOV_DEG: dict[str, float] = {"kinect_v1": 57.0, "kinect_v2": 70.6, "realsense_d435": 69.4}
# The camera models the generator knows, in a fixed order (the keys of CAMERA_HFOV_DEG).
CAMERA_MODELS: tuple[str, ...] = tuple(CAMERA_HFOV_DEG)


# ------------------------------------------------------------------------ rays and planes ---

def rays(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) camera-frame ray directions with z = 1."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    K = np.asarray(K, dtype=np.float64)
    return np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))], 1)


def intersect_plane(uv: np.ndarray, K: np.ndarray, plane) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) camera-frame points where their rays meet ``plane`` (metres).

    ``plane`` is a :class:`parceldata.geometry.Plane` (``normal . p + offset = 0``) in the camera
    frame. Rays parallel to the plane (or meeting it behind the camera) give NaN rows.
    """
    d = rays(uv, K)
    denom = d @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -plane.offset / denom
    t = np.where((np.abs(denom) > 1e-9) & (t > 0), t, np.nan)
    return d * t[:, None]
