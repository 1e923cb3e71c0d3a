"""Export to Labelme JSON, for people to correct labels by hand (``import labelme`` reads it back).

Per scene: ``OUT/<scene_id>.png`` (the RGB), ``OUT/depth/<scene_id>.png`` (the depth, if any) and
``OUT/<scene_id>.json`` holding one ``polygon`` shape per outer contour of each parcel's visible
mask (label = category, ``group_id`` = instance id) and, where the scene has one, a ``face``
polygon with the same ``group_id`` for the complete sorting face. Points are pixel centres, as
Labelme draws them. Parcels are listed largest outline first, so that when the polygons are painted
in order a parcel lying in another's hole (which a polygon cannot keep) is painted after it.
The camera goes in a ``parceldata`` key ({K, T_world_cam, depth_file, scene_id}) that Labelme keeps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from parceldata import masks
from parceldata.exporters import common
from parceldata.io import atomic_write_json
from parceldata.schema import SPLITS, Parcel

LABELME_VERSION = "5.4.1"


def shapes_of(parcels: tuple[Parcel, ...] | list[Parcel], *, faces: bool = True) -> tuple[list[dict[str, Any]], int]:
    """Labelme shapes of parcels, and the number of parcels whose mask gave no polygon."""
    items = []
    lost = 0
    for p in parcels:
        polys = common.contours(masks.decode(p.visible_mask))
        if not polys:
            lost += 1
            continue
        filled = sum(abs(cv2.contourArea(q.astype(np.float32))) for q in polys)
        items.append((filled, p, polys))
    items.sort(key=lambda t: (-t[0], t[1].instance_id))
    shapes = []
    for _, p, polys in items:
        for q in polys:
            shapes.append(shape(p.category, q, p.instance_id))
        if faces and p.sorting_face is not None and p.sorting_face.complete is not None:
            fpolys = common.contours(masks.decode(p.sorting_face.complete))
            if fpolys:
                shapes.append(shape("face", fpolys[0], p.instance_id))
    return shapes, lost


def shape(label: str, poly: Any, group_id: int, description: str = "") -> dict[str, Any]:
    """One Labelme shape (a polygon unless the caller sets ``shape_type``) of pixel-centre points."""
    return {"label": label, "points": [[float(u), float(v)] for u, v in poly], "group_id": int(group_id),
            "description": description, "shape_type": "polygon", "flags": {}, "mask": None}


def document(image_name: str, width: int, height: int, shapes: list[dict[str, Any]],
             extra: dict[str, Any] | None = None, split: str | None = None) -> dict[str, Any]:
    """A Labelme document. The split travels in Labelme's image ``flags`` (one checkbox per split, the
    scene's own ticked), so that ``import labelme`` puts the scene back in its split."""
    flags = {name: name == split for name in SPLITS} if split is not None else {}
    doc = {"version": LABELME_VERSION, "flags": flags, "shapes": shapes, "imagePath": image_name, "imageData": None,
           "imageHeight": int(height), "imageWidth": int(width)}
    if extra is not None:
        doc["parceldata"] = extra
    return doc


def export(root: str | Path, out: str | Path, split: str | None = None, *, force: bool = False,
           **_: Any) -> dict[str, Any]:
    out = common.prepare_out(out, "labelme", force=force)
    n_scenes = n_shapes = lost = 0
    for _ds, _split, scene in common.scenes(root, split):
        sid = scene.scene_id
        common.link_or_copy(common.scene_file(root, scene, scene.files.rgb), out / f"{sid}.png")
        depth_rel = None
        if scene.files.depth is not None:
            depth_rel = f"depth/{sid}.png"
            common.link_or_copy(common.scene_file(root, scene, scene.files.depth), out / depth_rel)
        shapes, n_lost = shapes_of(scene.parcels)
        cam = scene.camera
        extra = {"scene_id": sid, "K": [list(r) for r in cam.K], "camera_model": cam.model,
                 "T_world_cam": None if cam.T_world_cam is None else [list(r) for r in cam.T_world_cam],
                 "depth_file": depth_rel}
        atomic_write_json(out / f"{sid}.json", document(f"{sid}.png", cam.width, cam.height, shapes, extra,
                                                         split=scene.split))
        n_scenes += 1
        n_shapes += len(shapes)
        lost += n_lost
    return {"folder": str(out), "images": n_scenes, "shapes": n_shapes, "parcels without polygon": lost}
