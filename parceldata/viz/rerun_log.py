"""Reusable rerun logging of ParcelData scenes, labels and (later) predictions and pick episodes.

Entity layout (one scene per step of the ``scene`` timeline)::

    world                              view coordinates (z up), the category annotation context
    world/camera                       Transform3D = T_world_cam (identity when the scene has none)
    world/camera/image                 Pinhole (K, resolution, OpenCV axes RDF)
    world/camera/image/rgb             Image
    world/camera/image/depth           DepthImage in metres (meter = 1 / depth_scale)
    world/camera/image/instances       SegmentationImage + annotation context "<category> #<id>"
    world/camera/image/regions         SegmentationImage + context background / pickable / unpickable
    world/camera/image/<name>/boxes    Boxes2D with category class ids and labels
    world/camera/image/<name>/keypoints/<id>   Points2D P1..P4 with the P1-P2-P3-P4 skeleton
    world/points                       Points3D, world frame, coloured from the RGB
    world/<name>/grasps                Arrows3D: grasp point and outward normal (world frame)
    world/<name>/parcels               Boxes3D from pose_world and size_m

``<name>`` is ``gt`` for labels and e.g. ``pred`` for predictions, so both show side by side.
Analytics are switched off before rerun is first imported. Nothing here spawns or connects: the
caller picks the sink (``rec.save``, ``rec.spawn``, ``rec.serve_grpc``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from parceldata import camera, io, masks
from parceldata.schema import CATEGORIES, KEYPOINT_NAMES, KEYPOINT_SKELETON, REGION_NAMES, Parcel, Scene

os.environ.setdefault("RERUN_ANALYTICS", "0")

CATEGORY_COLORS = {"box": (230, 159, 0), "pouch": (86, 180, 233), "envelope": (0, 158, 115),
                   "bubble_mailer": (204, 121, 167)}
REGION_COLORS = ((0, 0, 0), (0, 200, 0), (220, 40, 40))
ROOT = "world"
IMAGE = f"{ROOT}/camera/image"


def _rr() -> Any:
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    import rerun as rr

    return rr


def new_recording(application_id: str = "parceldata", recording_id: str | None = None) -> Any:
    """A fresh RecordingStream (not the global one); give ``recording_id`` for reproducible files."""
    rr = _rr()
    return rr.RecordingStream(application_id, recording_id=recording_id, send_properties=False)


def category_context() -> Any:
    """Annotation context: class id = COCO category id, with keypoints P1..P4 and their skeleton."""
    rr = _rr()
    kps = [rr.AnnotationInfo(id=i, label=n.upper()) for i, n in enumerate(KEYPOINT_NAMES)]
    conns = [(a - 1, b - 1) for a, b in KEYPOINT_SKELETON]
    return rr.AnnotationContext([rr.ClassDescription(info=rr.AnnotationInfo(id=i + 1, label=c,
                                                                             color=CATEGORY_COLORS[c]),
                                                     keypoint_annotations=kps, keypoint_connections=conns)
                                 for i, c in enumerate(CATEGORIES)])


def log_static(rec: Any) -> None:
    """What does not change between scenes: axes and annotation contexts."""
    rr = _rr()
    rec.log(ROOT, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(ROOT, category_context(), static=True)
    rec.log(f"{IMAGE}/regions", rr.AnnotationContext(
        [rr.AnnotationInfo(id=i, label=n, color=REGION_COLORS[i]) for i, n in enumerate(REGION_NAMES)]), static=True)


def _T(scene: Scene) -> np.ndarray:
    return np.eye(4) if scene.camera.T_world_cam is None else np.asarray(scene.camera.T_world_cam, dtype=np.float64)


def log_scene(rec: Any, scene: Scene, arrays: io.SceneArrays, *, step: int, timeline: str = "scene",
              point_stride: int = 2) -> None:
    """Log one scene's camera, images and point cloud at ``step`` of ``timeline``, then its labels."""
    rr = _rr()
    rec.set_time(timeline, sequence=int(step))
    cam = scene.camera
    K = np.asarray(cam.K, dtype=np.float64)
    T = _T(scene)
    rec.log(f"{ROOT}/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    rec.log(IMAGE, rr.Pinhole(image_from_camera=K, resolution=[cam.width, cam.height],
                              camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.2))
    rec.log(f"{IMAGE}/rgb", rr.Image(arrays.rgb))
    if arrays.depth is not None:
        rec.log(f"{IMAGE}/depth", rr.DepthImage(arrays.depth, meter=1.0 / cam.depth_scale))
        depth_m = camera.depth_png_to_metres(arrays.depth, cam.depth_scale)
        sub = np.zeros_like(depth_m)
        sub[::point_stride, ::point_stride] = depth_m[::point_stride, ::point_stride]
        pts, uv = camera.depth_to_points(sub, K)
        colors = arrays.rgb[uv[:, 1], uv[:, 0]]
        rec.log(f"{ROOT}/points", rr.Points3D(camera.transform(T, pts), colors=colors, radii=0.002))
    else:
        rec.log(f"{IMAGE}/depth", rr.Clear(recursive=False))
        rec.log(f"{ROOT}/points", rr.Clear(recursive=False))
    rec.log(f"{IMAGE}/instances", rr.AnnotationContext(
        [rr.AnnotationInfo(id=p.instance_id, label=f"{p.category} #{p.instance_id}",
                           color=CATEGORY_COLORS[p.category]) for p in scene.parcels]))
    rec.log(f"{IMAGE}/instances", rr.SegmentationImage(arrays.instances, opacity=0.5))
    rec.log(f"{IMAGE}/regions", rr.SegmentationImage(arrays.regions, opacity=0.5))
    log_parcels(rec, scene, scene.parcels, name="gt")


def log_parcels(rec: Any, scene: Scene, parcels: Sequence[Parcel], *, name: str = "gt") -> None:
    """2-D boxes, keypoints with skeleton, 3-D grasp arrows and 3-D boxes of labelled parcels.

    Earlier scenes' entities under ``<name>`` are cleared first, so a scene shows only its own.
    """
    rr = _rr()
    rec.log(f"{IMAGE}/{name}", rr.Clear(recursive=True))
    rec.log(f"{ROOT}/{name}", rr.Clear(recursive=True))
    shown = [p for p in parcels if p.area > 0]
    cids = [CATEGORIES.index(p.category) + 1 for p in shown]
    boxes = np.array([p.bbox for p in shown], dtype=np.float64).reshape(-1, 4)
    rec.log(f"{IMAGE}/{name}/boxes", rr.Boxes2D(array=boxes,
                                                array_format=rr.Box2DFormat.XYWH, class_ids=cids,
                                                labels=[_label(p) for p in shown]))
    for p, cid in zip(shown, cids):
        if p.keypoints is None:
            continue
        # Keypoints are pixel centres (OpenCV); rerun's image space measures pixel edges: +0.5.
        uv = np.array([[k.u + 0.5, k.v + 0.5] for k in p.keypoints])
        rec.log(f"{IMAGE}/{name}/keypoints/{p.instance_id}",
                rr.Points2D(uv, class_ids=cid, keypoint_ids=list(range(len(KEYPOINT_NAMES))), radii=1.5))
    T = _T(scene)
    origins, vectors, gcls = [], [], []
    for p, cid in zip(shown, cids):
        g = p.grasp
        if g is not None and g.point_cam is not None and g.normal_cam is not None:
            origins.append(camera.transform(T, np.array(g.point_cam))[0])
            vectors.append(0.05 * camera.rotate(T, np.array(g.normal_cam))[0])
            gcls.append(cid)
    if origins:
        rec.log(f"{ROOT}/{name}/grasps", rr.Arrows3D(origins=np.array(origins), vectors=np.array(vectors),
                                                     class_ids=gcls, radii=0.003))
    centers, halves, quats, bcls = [], [], [], []
    from parceldata import geometry

    for p, cid in zip(shown, cids):
        if p.pose_world is not None and p.size_m is not None:
            P = np.asarray(p.pose_world, dtype=np.float64)
            centers.append(P[:3, 3])
            halves.append(0.5 * np.asarray(p.size_m))
            quats.append(geometry.quaternion_xyzw(P))
            bcls.append(cid)
    if centers:
        rec.log(f"{ROOT}/{name}/parcels", rr.Boxes3D(centers=np.array(centers), half_sizes=np.array(halves),
                                                     quaternions=[rr.Quaternion(xyzw=q) for q in quats],
                                                     class_ids=bcls))


def _label(p: Parcel) -> str:
    occ = "" if p.occlusion_degree is None else f" od {p.occlusion_degree:.2f}"
    return f"{p.category} #{p.instance_id}{occ}{' pickable' if p.pickable else ''}"


def log_predictions(rec: Any, scene: Scene, predictions: Iterable[dict[str, Any]], *, name: str = "pred",
                    min_score: float = 0.0) -> None:
    """Predictions in the results format (COCO results entries) next to the ground truth.

    Boxes (``bbox`` or the box of ``segmentation``), keypoints and grasp arrows (``grasp.point_cam``
    and ``normal_cam``) are logged under ``<name>``; call after :func:`log_scene` at the same step.
    """
    rr = _rr()
    rec.log(f"{IMAGE}/{name}", rr.Clear(recursive=True))
    rec.log(f"{ROOT}/{name}", rr.Clear(recursive=True))
    boxes, cids, labels, origins, vectors = [], [], [], [], []
    T = _T(scene)
    for k, e in enumerate(e for e in predictions if float(e.get("score", 1.0)) >= min_score):
        cid = int(e["category_id"])
        if e.get("bbox") is not None:
            box = [float(x) for x in e["bbox"]]
        elif e.get("segmentation") is not None:
            seg = e["segmentation"]
            box = list(masks.bbox(masks.Rle(size=tuple(seg["size"]), counts=seg["counts"])))
        else:
            continue
        boxes.append(box)
        cids.append(cid)
        labels.append(f"{CATEGORIES[cid - 1]} {float(e.get('score', 1.0)):.2f}")
        kps = e.get("keypoints")
        if kps:
            uv = np.array(kps, dtype=np.float64).reshape(-1, 3)
            keep = uv[:, 2] > 0
            rec.log(f"{IMAGE}/{name}/keypoints/{k}", rr.Points2D(uv[keep, :2] + 0.5, class_ids=cid,
                                                                 keypoint_ids=np.flatnonzero(keep).tolist()))
        g = e.get("grasp") or {}
        if g.get("point_cam") is not None and g.get("normal_cam") is not None:
            origins.append(camera.transform(T, np.array(g["point_cam"], dtype=np.float64))[0])
            vectors.append(0.05 * camera.rotate(T, np.array(g["normal_cam"], dtype=np.float64))[0])
    rec.log(f"{IMAGE}/{name}/boxes", rr.Boxes2D(array=np.array(boxes, dtype=np.float64).reshape(-1, 4),
                                                array_format=rr.Box2DFormat.XYWH, class_ids=cids, labels=labels))
    if origins:
        rec.log(f"{ROOT}/{name}/grasps", rr.Arrows3D(origins=np.array(origins), vectors=np.array(vectors)))


def blueprint() -> Any:
    """RGB (with labels), depth and 3-D side by side; instances and regions below."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(name="RGB", origin=IMAGE,
                                  contents=["+ $origin/rgb", "+ $origin/gt/**", "+ $origin/pred/**"]),
                rrb.Spatial2DView(name="Depth", origin=IMAGE, contents=["+ $origin/depth"]),
                rrb.Spatial3DView(name="3D", origin=ROOT),
            ),
            rrb.Horizontal(
                rrb.Spatial2DView(name="Instances", origin=IMAGE, contents=["+ $origin/rgb", "+ $origin/instances"]),
                rrb.Spatial2DView(name="Regions", origin=IMAGE, contents=["+ $origin/rgb", "+ $origin/regions"]),
            ),
            row_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def log_dataset(rec: Any, root: str | Path, scene_ids: Sequence[str], *, progress: Any = None) -> int:
    """Log the given scenes of a dataset, one step each; returns how many were logged."""
    ds = io.Dataset(root)
    log_static(rec)
    items = progress(list(enumerate(scene_ids))) if progress else enumerate(scene_ids)
    n = 0
    for step, sid in items:
        scene = ds.scene(sid)
        log_scene(rec, scene, ds.arrays(scene), step=step)
        n += 1
    return n
