"""Tiny hand-made captures for the labelling tests (importers, exporters, view, stats), shipped as
``parceldata.testing_captures`` so that the suite and users' own tests share them.

A 64x48 top-down capture of three parcels on a floor: each parcel's top is a slightly tilted plane
at a known depth; the depth has sensor noise and holes. Written as Labelme, VOC, COCO or masks.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from parceldata import camera, io

W, H = 64, 48
K_JSON = {"width": W, "height": H, "fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}
K = camera.intrinsics(60.0, 60.0, 31.5, 23.5)
# (category, polygon in pixel-centre (u, v), depth of the top at its centre in mm)
PARCELS = [
    ("box", np.array([[5, 5], [28, 5], [28, 22], [5, 22]], float), 800.0),
    ("pouch", np.array([[34, 8], [58, 6], [60, 26], [36, 28]], float), 850.0),
    ("envelope", np.array([[10, 28], [40, 30], [38, 44], [8, 42]], float), 900.0),
]


def poly_mask(poly: np.ndarray) -> np.ndarray:
    m = np.zeros((H, W), np.uint8)
    cv2.fillPoly(m, [np.round(poly).astype(np.int32).reshape(-1, 1, 2)], 1)
    return m.astype(bool)


def capture(seed: int = 0, holes: float = 0.05, noise_mm: float = 1.0):
    """(rgb (H, W, 3) uint8, depth (H, W) uint16 mm, masks list of (H, W) bool)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    depth = np.full((H, W), 1000.0)
    rgb = np.full((H, W, 3), 40, np.uint8)
    masks = []
    for k, (_, poly, z) in enumerate(PARCELS):
        m = poly_mask(poly)
        c = poly.mean(axis=0)
        depth[m] = (z + 3.0 * (u - c[0]) + 1.5 * (v - c[1]))[m]  # a tilted top (about 3 mm per px)
        rgb[m] = (80 + 50 * k, 160 - 30 * k, 60 + 60 * k)
        masks.append(m)
    depth = depth + rng.normal(0, noise_mm, depth.shape)
    depth[rng.random(depth.shape) < holes] = 0
    return rgb, np.clip(np.rint(depth), 0, 65535).astype(np.uint16), masks


def write_k(path: Path) -> Path:
    path.write_text(json.dumps(K_JSON))
    return path


def write_labelme(folder: Path, *, depth: bool = True, n_images: int = 1, face: bool = False) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n_images):
        rgb, d, _ = capture(seed=i)
        io.write_png(folder / f"img{i}.png", rgb)
        if depth:
            io.write_png(folder / "depth" / f"img{i}.png", d)
        shapes = []
        for k, (cat, poly, _) in enumerate(PARCELS):
            shapes.append({"label": cat, "points": poly.tolist(), "group_id": k + 1, "shape_type": "polygon",
                           "flags": {}})
            if face and cat == "box":
                shapes.append({"label": "face", "points": poly.tolist(), "group_id": k + 1,
                               "shape_type": "polygon", "flags": {}})
        doc = {"version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": f"img{i}.png", "imageData": None,
               "imageHeight": H, "imageWidth": W}
        (folder / f"img{i}.json").write_text(json.dumps(doc))
    return folder


def write_voc(folder: Path, *, depth: bool = True) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rgb, d, _ = capture()
    io.write_png(folder / "img0.png", rgb)
    if depth:
        io.write_png(folder / "depth" / "img0.png", d)
    objs = []
    for cat, poly, _ in PARCELS:
        x0, y0 = poly.min(axis=0) + 1  # VOC: 1-based inclusive pixel indices
        x1, y1 = poly.max(axis=0) + 1
        objs.append(f"<object><name>{cat}</name><pose>Unspecified</pose><truncated>0</truncated>"
                    f"<difficult>0</difficult><bndbox><xmin>{x0:.0f}</xmin><ymin>{y0:.0f}</ymin>"
                    f"<xmax>{x1:.0f}</xmax><ymax>{y1:.0f}</ymax></bndbox></object>")
    xml = (f"<annotation><folder>x</folder><filename>img0.png</filename><size><width>{W}</width>"
           f"<height>{H}</height><depth>3</depth></size><segmented>0</segmented>{''.join(objs)}</annotation>")
    (folder / "img0.xml").write_text(xml)
    return folder


def write_masks(folder: Path, seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rgb, d, ms = capture(seed=seed)
    io.write_png(folder / "rgb.png", rgb)
    io.write_png(folder / "depth.png", d)
    for k, ((cat, _, _), m) in enumerate(zip(PARCELS, ms)):
        io.write_png(folder / "masks" / f"{k:03d}_{cat}.png", (m * 255).astype(np.uint8))
    write_k(folder / "K.json")
    return folder


# ------------------------------------------------------------------ an analytically ray-cast box ---

BOX_SIZE = (160, 120)  # (W, H) of the ray-cast box captures
BOX_K = camera.intrinsics(150.0, 150.0, (BOX_SIZE[0] - 1) / 2, (BOX_SIZE[1] - 1) / 2)


def raycast_box(R: np.ndarray, centre: np.ndarray, size: np.ndarray, K: np.ndarray = BOX_K,
                shape: tuple[int, int] = (BOX_SIZE[1], BOX_SIZE[0])):
    """Ray-cast an oriented box (camera frame: rotation ``R``, ``centre`` and full ``size`` in metres)
    at every pixel of an ``shape`` = (H, W) image, by the slab method.

    Returns (depth (H, W) metres with 0 where missed, face axis (H, W) int: 0/1/2 = hit face's
    local axis, -1 missed, sign (H, W) +-1 of that face's local normal).
    """
    v, u = np.mgrid[0:shape[0], 0:shape[1]]
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=float)], -1)
    o_l = R.T @ (-centre)
    d_l = d @ R  # R^T d for each ray
    h = size / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-h - o_l) / d_l
        t2 = (h - o_l) / d_l
    tn, tf = np.minimum(t1, t2), np.maximum(t1, t2)
    tmin, tmax = tn.max(-1), tf.min(-1)
    hit = (tmin < tmax) & (tmin > 0)
    axis = np.where(hit, tn.argmax(-1), -1)
    sign = -np.sign(np.take_along_axis(d_l, np.maximum(axis, 0)[..., None], -1)[..., 0])
    return np.where(hit, tmin * d[..., 2], 0.0), axis, sign
