"""Rerun recordings of pick-test rounds: one ``.rrd`` per round, one step of the ``pick`` timeline per pick.

Entity layout::

    world                          view coordinates (z up)
    world/camera                   Transform3D = T_world_cam
    world/camera/image             Pinhole (K, resolution, OpenCV axes RDF)
    world/camera/image/rgb         Image: the noisy RGB the policy saw
    world/camera/image/depth       DepthImage in metres: the sensor depth it saw
    world/grasp                    Arrows3D: the chosen grasp point and its approach (-normal), green on
                                   success, red on failure
    world/cup                      LineStrips3D: the cup's rim at the grasp point
    outcome                        TextLog: target, picked parcel, outcome and cause

Analytics are off before rerun is imported; nothing spawns or connects: the file sink is the only one.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "0")

TIMELINE = "pick"
OK_RGB, FAIL_RGB = (40, 200, 60), (220, 40, 40)


@dataclass(frozen=True)
class PickFrame:
    """What one pick step shows. Arrays: RGB (H, W, 3) uint8, depth (H, W) metres (0 = no reading);
    K 3x3; T_world_cam 4x4; grasp point and outward normal in the world (None: nothing was chosen)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray
    point_world: np.ndarray | None
    normal_world: np.ndarray | None
    cup_radius_m: float
    success: bool
    text: str


def cup_rim(point: np.ndarray, normal: np.ndarray, radius: float, k: int = 32) -> np.ndarray:
    """(k + 1, 3) closed circle of ``radius`` round ``point`` in the plane normal to ``normal``."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    t = 2 * np.pi * np.arange(k + 1) / k
    return np.asarray(point, dtype=np.float64) + radius * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)


def write_round(path: str | Path, frames: Sequence[PickFrame], *, recording_id: str) -> None:
    """Write one round's recording to ``path`` (``.rrd``), step i of the ``pick`` timeline = pick i."""
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    import rerun as rr

    rec = rr.RecordingStream("parceldata-pick-test", recording_id=recording_id, send_properties=False)
    rec.save(str(path))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for i, f in enumerate(frames):
        rec.set_time(TIMELINE, sequence=i)
        T = np.asarray(f.T_world_cam, dtype=np.float64)
        h, w = f.depth_m.shape
        rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log("world/camera/image", rr.Pinhole(image_from_camera=np.asarray(f.K), resolution=[w, h],
                                                 camera_xyz=rr.ViewCoordinates.RDF))
        rec.log("world/camera/image/rgb", rr.Image(f.rgb))
        rec.log("world/camera/image/depth", rr.DepthImage(f.depth_m.astype(np.float32), meter=1.0))
        color = OK_RGB if f.success else FAIL_RGB
        if f.point_world is not None and f.normal_world is not None:
            n = np.asarray(f.normal_world, dtype=np.float64)
            n = n / np.linalg.norm(n)
            start = np.asarray(f.point_world, dtype=np.float64) + 0.15 * n
            rec.log("world/grasp", rr.Arrows3D(origins=[start], vectors=[-0.15 * n], colors=[color]))
            rec.log("world/cup", rr.LineStrips3D([cup_rim(f.point_world, n, f.cup_radius_m)], colors=[color]))
        else:
            rec.log("world/grasp", rr.Clear(recursive=False))
            rec.log("world/cup", rr.Clear(recursive=False))
        rec.log("outcome", rr.TextLog(f.text, level="INFO" if f.success else "WARN"))
    rec.flush()
    rec.disconnect()
