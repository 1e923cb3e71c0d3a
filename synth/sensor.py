"""Sensor models: a structured-light / time-of-flight-like depth camera and RGB noise.

:func:`sensor_depth` turns the clean metric depth into sensor-like depth. Every step is a pure
function of its inputs and the ``numpy.random.Generator`` passed in:

1. axial noise that grows with distance and incidence angle, after Nguyen, Izadi & Lovell,
   "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and Tracking" (3DIMPVT 2012),
   eq. for sigma_z: ``a + b (z - z0)^2 + c / sqrt(z) * theta^2 / (pi/2 - theta)^2`` with
   a = 1.2 mm, b = 1.9 mm/m^2, z0 = 0.4 m, c = 0.1 mm (their Kinect fit, valid 10-60 deg);
2. flying pixels and dropouts at depth edges (mixed foreground/background returns, as
   time-of-flight and structured-light sensors show at silhouettes);
3. holes on dark surfaces (low returned intensity) and at grazing incidence;
4. quantisation: the disparity quantisation of a structured-light sensor,
   ``z = f b / d`` with d rounded to 1/8 pixel (Khoshelham & Elberink 2012, Sensors 12(2), eq. 9),
   or plain millimetres; then the range limits.
"""

from __future__ import annotations

import numpy as np
from parceldata.synth.config import SensorConfig


def surface_normals(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) camera-frame unit normals from a metric depth map by central differences
    (one-sided at the image border; zeros where the depth is missing), oriented towards the camera."""
    h, w = depth_m.shape
    K = np.asarray(K, dtype=np.float64)
    z = np.asarray(depth_m, dtype=np.float64)
    xs = ((np.arange(w) - K[0, 2]) / K[0, 0])[None, :]
    ys = ((np.arange(h) - K[1, 2]) / K[1, 1])[:, None]
    X, Y = xs * z, ys * z
    # Tangents along columns (a) and rows (b), component by component (cheaper than (H, W, 3) stacks).
    ax, ay, az = (np.gradient(c, axis=1) for c in (X, Y, z))
    bx, by, bz = (np.gradient(c, axis=0) for c in (X, Y, z))
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    valid = (norm > 1e-12) & (z > 0)
    inv = np.where(valid, 1.0 / np.where(valid, norm, 1.0), 0.0)
    flip = np.where(nz > 0, -inv, inv)  # towards the camera (negative z)
    return np.stack([nx * flip, ny * flip, nz * flip], axis=-1)


def incidence_angle(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) angle in radians between the viewing ray and the surface normal (pi/2 where unknown)."""
    h, w = depth_m.shape
    K = np.asarray(K, dtype=np.float64)
    rx = ((np.arange(w) - K[0, 2]) / K[0, 0])[None, :]
    ry = ((np.arange(h) - K[1, 2]) / K[1, 1])[:, None]
    rn = np.sqrt(rx * rx + ry * ry + 1.0)
    n = surface_normals(depth_m, K)
    cos = np.abs(n[..., 0] * rx + n[..., 1] * ry + n[..., 2]) / rn
    known = (n[..., 0] != 0) | (n[..., 1] != 0) | (n[..., 2] != 0)
    return np.where(known, np.arccos(np.clip(cos, 0.0, 1.0)), np.pi / 2)


def axial_sigma(z: np.ndarray, theta: np.ndarray, cfg: SensorConfig) -> np.ndarray:
    """Nguyen et al. 2012 axial noise sigma_z(z, theta) in metres; theta clipped to [0, 80] deg."""
    th = np.clip(theta, 0.0, np.deg2rad(80.0))
    return (cfg.axial_a_m + cfg.axial_b_m * (z - cfg.axial_z0_m) ** 2
            + cfg.axial_c_m / np.sqrt(np.maximum(z, 1e-3)) * th ** 2 / (np.pi / 2 - th) ** 2)


def depth_edges(depth_m: np.ndarray, threshold_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(edge mask, background depth): pixels next to a jump larger than ``threshold_m`` and the
    farthest neighbouring depth (the background side of the jump)."""
    z = depth_m
    pad = np.pad(z, 1, mode="edge")
    neigh = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]], axis=0)
    far = neigh.max(axis=0)
    near = np.where(neigh > 0, neigh, np.inf).min(axis=0)
    jump = np.maximum(far - z, z - np.where(np.isfinite(near), near, z))
    edge = (z > 0) & (jump > threshold_m)
    return edge, far


def sensor_depth(depth_m: np.ndarray, rgb: np.ndarray, K: np.ndarray, cfg: SensorConfig,
                 rng: np.random.Generator) -> np.ndarray:
    """(H, W) clean metres (0 = no hit) + (H, W, 3) uint8 RGB -> (H, W) sensor-like metres, 0 = no reading."""
    z = np.asarray(depth_m, dtype=np.float64)
    h, w = z.shape
    valid = z > 0
    theta = incidence_angle(z, K)
    noisy = z + rng.standard_normal((h, w)) * axial_sigma(z, theta, cfg)
    edge, far = depth_edges(z, cfg.edge_threshold_m)
    u = rng.random((h, w))
    flying = edge & (u < cfg.flying_pixel_prob)
    mix = rng.random((h, w))
    noisy = np.where(flying, (1 - mix) * z + mix * far, noisy)  # a return between fore- and background
    dropped = edge & (u >= cfg.flying_pixel_prob) & (u < cfg.flying_pixel_prob + cfg.edge_dropout_prob)
    lum = (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]) / 255.0
    dark = (lum < cfg.dark_threshold) & (rng.random((h, w)) < cfg.dark_dropout_prob)
    grazing = theta > np.deg2rad(cfg.grazing_deg)
    out = np.where(valid & ~dropped & ~dark & ~grazing, noisy, 0.0)
    if cfg.quantization == "disparity":
        fb, step = cfg.focal_baseline_px_m, cfg.disparity_step_px
        with np.errstate(divide="ignore"):
            d = np.round(fb / np.where(out > 0, out, np.inf) / step) * step
            out = np.where((out > 0) & (d > 0), fb / np.where(d > 0, d, 1.0), 0.0)
    else:
        out = np.round(out * 1000.0) / 1000.0
    out[(out < cfg.min_range_m) | (out > cfg.max_range_m)] = 0.0
    return out


def rgb_noise(rgb: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """Additive Gaussian sensor noise of ``std`` 8-bit levels (std already scaled for the light)."""
    if std <= 0:
        return rgb.copy()
    noisy = rgb.astype(np.float32) + rng.standard_normal(rgb.shape).astype(np.float32) * np.float32(std)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
