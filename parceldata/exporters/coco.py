"""COCO export with the ParcelData extension fields (issue 2, item 6; datasets/README.md, "COCO export").

Standard COCO instances JSON that pycocotools loads, plus the fields other tools and checks read:
``images[].{depth_file, regions_file, scene_id, camera}`` and ``annotations[].{instance_id,
amodal_segmentation, sorting_face (visible, complete, complete_area_px), occlusion_degree, pickable,
keypoints, num_keypoints, sorting_position_px, grasp, pose_world, size_m}``. Image ids are 1-based
positions in the whole dataset's scene order (train, val, test), whatever split is exported, and
annotation ids 1..M in export order; parcels with no visible pixel are left out (COCO has no use for
an annotation of area 0) and counted in the summary.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from parceldata import geometry, io, masks
from parceldata.errors import ParcelDataError
from parceldata.exporters.common import refuse_inside_dataset
from parceldata.progress import progress
from parceldata.schema import CATEGORIES, KEYPOINT_NAMES, KEYPOINT_SKELETON, Parcel, Scene


def categories_json() -> list[dict[str, Any]]:
    return [{"id": i + 1, "name": name, "supercategory": "parcel", "keypoints": list(KEYPOINT_NAMES),
             "skeleton": [list(e) for e in KEYPOINT_SKELETON]} for i, name in enumerate(CATEGORIES)]


def _rel(scene: Scene, rel: str | None) -> str | None:
    return None if rel is None else f"{io.SCENES_DIR}/{scene.scene_id}/{rel}"


def image_json(image_id: int, scene: Scene) -> dict[str, Any]:
    cam = scene.camera
    return {
        "id": image_id, "file_name": _rel(scene, scene.files.rgb), "width": cam.width, "height": cam.height,
        "depth_file": _rel(scene, scene.files.depth), "regions_file": _rel(scene, scene.files.regions),
        "scene_id": scene.scene_id,
        "camera": {"K": [list(r) for r in cam.K],
                   "T_world_cam": None if cam.T_world_cam is None else [list(r) for r in cam.T_world_cam],
                   "depth_scale": cam.depth_scale},
    }


def annotation_json(ann_id: int, image_id: int, p: Parcel) -> dict[str, Any]:
    kps: list[float] = []
    n_kp = 0
    if p.keypoints is not None:
        for kp in p.keypoints:
            if kp.visibility == 0:
                kps += [0.0, 0.0, 0]
            else:
                kps += [kp.u, kp.v, kp.visibility]
                n_kp += 1
    face = p.sorting_face
    pose = None
    if p.pose_world is not None:
        T = np.asarray(p.pose_world)
        pose = {"position": [float(x) for x in T[:3, 3]], "quaternion_xyzw": list(geometry.quaternion_xyzw(T))}
    g = p.grasp
    return {
        "id": ann_id, "image_id": image_id, "category_id": CATEGORIES.index(p.category) + 1,
        "bbox": list(p.bbox), "area": p.area, "segmentation": masks.to_json(p.visible_mask), "iscrowd": 0,
        "instance_id": p.instance_id,
        "amodal_segmentation": None if p.amodal_mask is None else masks.to_json(p.amodal_mask),
        "sorting_face": None if face is None else {
            "visible": masks.to_json(face.visible),
            "complete": None if face.complete is None else masks.to_json(face.complete),
            "complete_area_px": face.complete_area_px},
        "occlusion_degree": p.occlusion_degree, "pickable": p.pickable,
        "keypoints": kps, "num_keypoints": n_kp,
        "sorting_position_px": None if p.sorting_position_px is None else list(p.sorting_position_px),
        "grasp": None if g is None else {
            "point_px": list(g.point_px), "point_cam": None if g.point_cam is None else list(g.point_cam),
            "normal_cam": None if g.normal_cam is None else list(g.normal_cam),
            "euler_deg": None if g.euler_deg is None else list(g.euler_deg)},
        "pose_world": pose, "size_m": None if p.size_m is None else list(p.size_m),
    }


def image_id_map(dataset: io.Dataset) -> dict[str, int]:
    """scene id -> COCO image id: 1-based position in the whole dataset's scene order, so that an
    image keeps its id whichever split is exported."""
    return {sid: k + 1 for k, sid in enumerate(dataset.scene_ids)}


def build_coco(dataset: io.Dataset, split: str | None = None) -> dict[str, Any]:
    """The COCO dict for a dataset (or one split), with ``info.skipped_empty`` counting area-0 parcels."""
    ids = dataset.split(split) if split else dataset.scene_ids
    image_ids = image_id_map(dataset)
    images, anns, skipped = [], [], 0
    for sid in progress(ids, desc="export coco", unit="scene"):
        image_id = image_ids[sid]
        scene = dataset.scene(sid)
        images.append(image_json(image_id, scene))
        for p in scene.parcels:
            if p.area == 0:
                skipped += 1
                continue
            anns.append(annotation_json(len(anns) + 1, image_id, p))
    m = dataset.manifest
    return {
        "info": {"description": f"ParcelData export of {m.name}", "version": f"format {m.format_version}",
                 "split": split or "all", "source_config_hash": m.source.config_hash,
                 "code_version": m.code_version, "skipped_empty": skipped},
        "licenses": [], "images": images, "annotations": anns, "categories": categories_json(),
    }


def export(root: str | Path, out: str | Path, split: str | None = None, *, force: bool = False) -> dict[str, Any]:
    """Write ``build_coco`` to ``out`` (a .json file) atomically; return a summary. An existing file is
    replaced only with ``force``."""
    out = Path(out)
    if out.suffix.lower() != ".json":
        out = out / "annotations.json" if not out.suffix else out
    refuse_inside_dataset(out)
    if out.exists() and not force:
        raise ParcelDataError("output file exists", file=out,
                              hint="pass --force to replace it, or choose another --out")
    coco = build_coco(io.Dataset(root), split)
    io.atomic_write_json(out, coco)
    return {"file": str(out), "images": len(coco["images"]), "annotations": len(coco["annotations"]),
            "skipped_empty": coco["info"]["skipped_empty"]}
