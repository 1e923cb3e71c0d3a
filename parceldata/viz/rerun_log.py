"""Reusable rerun logging of ParcelData scenes, labels and predictions.

Entity layout (one scene per step of the ``scene`` timeline)::

    world                              view coordinates (z up), the category annotation context
    world/camera                       Transform3D = T_world_cam (identity when the scene has none)
    world/camera/image                 Pinhole (K, resolution, OpenCV axes RDF)
    world/camera/image/rgb             Image
    world/camera/image/depth           DepthImage in metres (meter = 1 / depth_scale), when there is depth
    world/camera/image/instances       SegmentationImage + annotation context "#<id> <category>"
    world/camera/image/regions         SegmentationImage + context background / pickable / unpickable
    world/camera/image/gt/boxes        Boxes2D, coloured by category, labelled "#<id>"; pickable parcels
                                       drawn with a thick outline; details as extra components
    world/camera/image/gt/pickable     Points2D: a filled dot on the grasp point of each pickable parcel
    world/camera/image/gt/keypoints/<id>   Points2D P1..P4 with the P1-P2-P3-P4 skeleton
    world/points                       Points3D, world frame, coloured from the RGB
    world/gt/grasps                    Arrows3D: grasp point and outward normal (world frame)
    world/gt/parcels                   Boxes3D from pose_world and size_m (pickable: thick edges)

Predictions (:func:`log_predictions`) go under ``pred``::

    world/camera/image/pred/boxes      Boxes2D of every prediction: category colour when matched, red
                                       for a false detection; status, IoU and errors as components
    world/camera/image/pred/missed     Boxes2D (yellow) of the ground-truth parcels no prediction matched
    world/camera/image/pred/masks      SegmentationImage of the predicted masks (value = index + 1)
    world/camera/image/pred/keypoints/<k>  Points2D of prediction k's keypoints
    world/camera/image/pred/keypoint_errors  LineStrips2D from each true keypoint to its prediction
    world/camera/image/pred/grasp_points     Points2D of the predicted grasp pixels
    world/camera/image/pred/regions    SegmentationImage of a predicted region map
    world/pred/grasps                  Arrows3D of predicted grasps (with a 3-D point)
    world/pred/missed                  Boxes3D (yellow) of missed parcels with a known pose

Labels are short (the instance id; a prediction adds its IoU); ``long_labels=True`` writes the
details into the label too. The details are always logged as extra components on the same entity
(``rr.AnyValues``, one value per box), which the viewer shows when hovering or selecting a box.
An entity that a scene does not have is cleared with a flat ``rr.Clear`` (no recursive clears).
Analytics are switched off before rerun is first imported. Nothing here spawns or connects: the
caller picks the sink (``rec.save``, ``rec.spawn``, ``rec.serve_grpc``).
"""

from __future__ import annotations

import math
import os
import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from parceldata import camera, geometry, io, masks
from parceldata.schema import CATEGORIES, KEYPOINT_NAMES, KEYPOINT_SKELETON, REGION_NAMES, Parcel, Scene

os.environ.setdefault("RERUN_ANALYTICS", "0")

CATEGORY_COLORS = {"box": (230, 159, 0), "pouch": (86, 180, 233), "envelope": (0, 158, 115),
                   "bubble_mailer": (204, 121, 167)}
REGION_COLORS = ((0, 0, 0), (0, 200, 0), (220, 40, 40))
FALSE_POSITIVE_COLOR = (255, 40, 40)
MISSED_COLOR = (255, 230, 0)
PICKABLE_COLOR = (40, 255, 120)
# Line widths in UI points (negative radii in rerun): pickable parcels get a thick outline.
THIN, THICK = -0.75, -2.5
# Pixel value 0 of an instance map is "no parcel": drawn transparent (rerun would pick a colour).
_TRANSPARENT_BACKGROUND = (0, "background", (0, 0, 0, 0))
ROOT = "world"
IMAGE = f"{ROOT}/camera/image"
STATUS_MATCHED, STATUS_FALSE_POSITIVE, STATUS_UNSCORED = "matched", "false positive", "not scored"


@dataclass(frozen=True)
class PredMatch:
    """How one prediction compares with the ground-truth parcel it was matched to (plain data)."""

    instance_id: int  # the matched ground-truth parcel
    iou: float  # the IoU the match was made on (box or mask)
    box_iou: float | None = None
    mask_iou: float | None = None  # when the prediction has a mask
    keypoint_error_px: float | None = None  # mean over the labelled true keypoints
    keypoint_nme: float | None = None  # the same, over the sorting-face diagonal (eval's NME)
    grasp_error_px: float | None = None  # predicted vs true grasp pixel
    grasp_angle_deg: float | None = None  # angle between predicted and true outward normals


def _rr() -> Any:
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    import rerun as rr

    return rr


def new_recording(application_id: str = "parceldata", recording_id: str | None = None) -> Any:
    """A fresh RecordingStream (not the global one); give ``recording_id`` for reproducible files."""
    rr = _rr()
    return rr.RecordingStream(application_id, recording_id=recording_id, send_properties=False)


# Entity paths each recording got in the previous scene, per group ("scene", "gt", "pred"), so
# that the next scene can clear exactly those it does not log again.
_LOGGED: weakref.WeakKeyDictionary[Any, dict[str, set[str]]] = weakref.WeakKeyDictionary()


class _Scope:
    """Logs entities of one group for one scene, then flat-clears the group's stale ones."""

    def __init__(self, rec: Any, group: str) -> None:
        self.rec, self.group, self.now = rec, group, set()
        self.before = _LOGGED.setdefault(rec, {}).get(group, set())

    def log(self, path: str, *archetypes: Any) -> None:
        self.rec.log(path, *archetypes)
        self.now.add(path)

    def close(self) -> None:
        rr = _rr()
        for path in sorted(self.before - self.now):
            self.rec.log(path, rr.Clear.flat())
        _LOGGED[self.rec][self.group] = self.now


def category_context() -> Any:
    """Annotation context: class id = COCO category id, with keypoints P1..P4 and their skeleton."""
    rr = _rr()
    kps = [rr.AnnotationInfo(id=i, label=n.upper()) for i, n in enumerate(KEYPOINT_NAMES)]
    conns = [(a - 1, b - 1) for a, b in KEYPOINT_SKELETON]
    return rr.AnnotationContext([rr.ClassDescription(info=rr.AnnotationInfo(id=i + 1, label=c,
                                                                             color=CATEGORY_COLORS[c]),
                                                     keypoint_annotations=kps, keypoint_connections=conns)
                                 for i, c in enumerate(CATEGORIES)])


def _region_context() -> Any:
    rr = _rr()
    return rr.AnnotationContext([rr.AnnotationInfo(id=i, label=n, color=REGION_COLORS[i])
                                 for i, n in enumerate(REGION_NAMES)])


def log_static(rec: Any) -> None:
    """What does not change between scenes: axes and annotation contexts."""
    rr = _rr()
    rec.log(ROOT, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(ROOT, category_context(), static=True)
    rec.log(f"{IMAGE}/regions", _region_context(), static=True)
    rec.log(f"{IMAGE}/pred/regions", _region_context(), static=True)


def _T(scene: Scene) -> np.ndarray:
    return np.eye(4) if scene.camera.T_world_cam is None else np.asarray(scene.camera.T_world_cam, dtype=np.float64)


def log_scene(rec: Any, scene: Scene, arrays: io.SceneArrays, *, step: int, timeline: str = "scene",
              point_stride: int = 2, long_labels: bool = False) -> None:
    """Log one scene's camera, images and point cloud at ``step`` of ``timeline``, then its labels."""
    rr = _rr()
    rec.set_time(timeline, sequence=int(step))
    out = _Scope(rec, "scene")
    cam = scene.camera
    K = np.asarray(cam.K, dtype=np.float64)
    T = _T(scene)
    out.log(f"{ROOT}/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    out.log(IMAGE, rr.Pinhole(image_from_camera=K, resolution=[cam.width, cam.height],
                              camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.2))
    out.log(f"{IMAGE}/rgb", rr.Image(arrays.rgb))
    if arrays.depth is not None:
        out.log(f"{IMAGE}/depth", rr.DepthImage(arrays.depth, meter=1.0 / cam.depth_scale))
        depth_m = camera.depth_png_to_metres(arrays.depth, cam.depth_scale)
        sub = np.zeros_like(depth_m)
        sub[::point_stride, ::point_stride] = depth_m[::point_stride, ::point_stride]
        pts, uv = camera.depth_to_points(sub, K)
        colors = arrays.rgb[uv[:, 1], uv[:, 0]]
        out.log(f"{ROOT}/points", rr.Points3D(camera.transform(T, pts), colors=colors, radii=0.002))
    if arrays.instances is not None:
        out.log(f"{IMAGE}/instances", rr.AnnotationContext(
            [_TRANSPARENT_BACKGROUND] + [rr.AnnotationInfo(id=p.instance_id, label=f"#{p.instance_id} {p.category}",
                               color=CATEGORY_COLORS[p.category]) for p in scene.parcels]),
                rr.SegmentationImage(arrays.instances, opacity=0.5))
    if arrays.regions is not None:
        out.log(f"{IMAGE}/regions", rr.SegmentationImage(arrays.regions, opacity=0.5))
    out.close()
    log_parcels(rec, scene, scene.parcels, name="gt", long_labels=long_labels)


def _num(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _cid(category: str) -> int:
    return CATEGORIES.index(category) + 1


def parcel_details(parcels: Sequence[Parcel]) -> Any:
    """Per-parcel extra components (one value per box) that the viewer shows on hover."""
    rr = _rr()
    return rr.AnyValues(
        instance_id=[p.instance_id for p in parcels],
        category=[p.category for p in parcels],
        pickable=[bool(p.pickable) for p in parcels],
        area_px=[int(p.area) for p in parcels],
        occlusion_degree=[_num(p.occlusion_degree) for p in parcels],
        safe_to_pick=["unknown" if p.safe_to_pick is None else str(p.safe_to_pick).lower() for p in parcels],
    )


def log_parcels(rec: Any, scene: Scene, parcels: Sequence[Parcel], *, name: str = "gt",
                long_labels: bool = False) -> None:
    """2-D boxes, keypoints with skeleton, 3-D grasp arrows and 3-D boxes of labelled parcels.

    Entities of ``<name>`` that an earlier scene logged and this one does not are cleared.
    """
    rr = _rr()
    out = _Scope(rec, name)
    shown = [p for p in parcels if p.area > 0]
    cids = [_cid(p.category) for p in shown]
    boxes = np.array([p.bbox for p in shown], dtype=np.float64).reshape(-1, 4)
    out.log(f"{IMAGE}/{name}/boxes",
            rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYWH, class_ids=cids,
                       labels=[long_label(p) if long_labels else f"#{p.instance_id}" for p in shown],
                       radii=[THICK if p.pickable else THIN for p in shown]),
            parcel_details(shown))
    pick = [p for p in shown if p.pickable]
    if pick:
        # A filled dot where the suction cup would go (the box centre when there is no grasp label).
        uv = np.array([(p.grasp.point_px[0] + 0.5, p.grasp.point_px[1] + 0.5) if p.grasp is not None
                       else (p.bbox[0] + p.bbox[2] / 2, p.bbox[1] + p.bbox[3] / 2) for p in pick])
        out.log(f"{IMAGE}/{name}/pickable", rr.Points2D(uv, colors=PICKABLE_COLOR, radii=-5.0, show_labels=False),
                rr.AnyValues(instance_id=[p.instance_id for p in pick]))
    for p, cid in zip(shown, cids):
        if p.keypoints is None:
            continue
        # Keypoints are pixel centres (OpenCV); rerun's image space measures pixel edges: +0.5.
        ids = [i for i, k in enumerate(p.keypoints) if k.visibility > 0]
        if not ids:
            continue
        uv = np.array([[p.keypoints[i].u + 0.5, p.keypoints[i].v + 0.5] for i in ids])
        out.log(f"{IMAGE}/{name}/keypoints/{p.instance_id}",
                rr.Points2D(uv, class_ids=cid, keypoint_ids=ids, radii=-2.0, show_labels=False))
    T = _T(scene)
    origins, vectors, gcls = [], [], []
    for p, cid in zip(shown, cids):
        g = p.grasp
        if g is not None and g.point_cam is not None and g.normal_cam is not None:
            origins.append(camera.transform(T, np.array(g.point_cam))[0])
            vectors.append(0.05 * camera.rotate(T, np.array(g.normal_cam))[0])
            gcls.append(cid)
    if origins:
        out.log(f"{ROOT}/{name}/grasps", rr.Arrows3D(origins=np.array(origins), vectors=np.array(vectors),
                                                     class_ids=gcls, radii=0.003, show_labels=False))
    posed = [(p, cid) for p, cid in zip(shown, cids) if p.pose_world is not None and p.size_m is not None]
    if posed:
        out.log(f"{ROOT}/{name}/parcels", _boxes3d([p for p, _ in posed], class_ids=[c for _, c in posed],
                                                   radii=[0.003 if p.pickable else 0.001 for p, _ in posed],
                                                   labels=[f"#{p.instance_id}" for p, _ in posed]))
    out.close()


def _boxes3d(parcels: Sequence[Parcel], **kw: Any) -> Any:
    rr = _rr()
    Ps = [np.asarray(p.pose_world, dtype=np.float64) for p in parcels]
    return rr.Boxes3D(centers=np.array([P[:3, 3] for P in Ps]),
                      half_sizes=np.array([0.5 * np.asarray(p.size_m) for p in parcels]),
                      quaternions=[rr.Quaternion(xyzw=geometry.quaternion_xyzw(P)) for P in Ps],
                      show_labels=False, **kw)


def long_label(p: Parcel) -> str:
    """The long form: "box #7 od 0.92 pickable"."""
    occ = "" if p.occlusion_degree is None else f" od {p.occlusion_degree:.2f}"
    return f"{p.category} #{p.instance_id}{occ}{' pickable' if p.pickable else ''}"


def _fmt(x: float | None, spec: str, unit: str = "") -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:{spec}}{unit}"


def prediction_label(e: dict[str, Any], m: PredMatch | None, scored: bool, long: bool) -> str:
    """Short: "#7 IoU 0.91" / "FP 0.83" (score); long adds the keypoint and grasp errors and the score."""
    score = float(e.get("score", 1.0))
    if m is None:
        return f"FP {score:.2f}" if scored else f"{CATEGORIES[int(e['category_id']) - 1]} {score:.2f}"
    s = f"#{m.instance_id} IoU {m.iou:.2f}"
    if long:
        parts = [s, _fmt(m.keypoint_error_px, ".1f", "px kp"), _fmt(m.grasp_angle_deg, ".1f", "° grasp"),
                 f"s {score:.2f}"]
        s = " ".join(x for x in parts if x)
    return s


def log_predictions(rec: Any, scene: Scene, predictions: Iterable[dict[str, Any]], *, name: str = "pred",
                    min_score: float = 0.0, matches: Sequence[PredMatch | None] | None = None,
                    missed: Iterable[int] = (), regions: np.ndarray | None = None,
                    long_labels: bool = False) -> None:
    """Predictions in the results format (COCO results entries) next to the ground truth.

    Boxes (``bbox`` or the box of ``segmentation``), masks, keypoints and grasps are logged under
    ``<name>``; call after :func:`log_scene` at the same step. ``matches`` (one per prediction, in
    order; ``None`` = matched to nothing, a false detection) comes from the caller's matching; without
    it no prediction is called right or wrong. ``missed`` are the instance ids of ground-truth parcels
    no prediction matched; ``regions`` an (H, W) predicted region map (0/1/2).
    """
    rr = _rr()
    out = _Scope(rec, name)
    entries = list(predictions)
    if matches is not None and len(matches) != len(entries):
        raise ValueError(f"{len(matches)} matches for {len(entries)} predictions")
    ms: list[PredMatch | None] = list(matches) if matches is not None else [None] * len(entries)
    keep = [k for k, e in enumerate(entries) if float(e.get("score", 1.0)) >= min_score]
    scored = matches is not None
    by_id = {p.instance_id: p for p in scene.parcels}
    T = _T(scene)
    h, w = scene.camera.height, scene.camera.width
    boxes, cids, colors, labels, status, idx = [], [], [], [], [], []
    origins, vectors, gp_uv, gp_colors, err_strips = [], [], [], [], []
    mask_img = np.zeros((h, w), np.uint16)
    mask_info = [_TRANSPARENT_BACKGROUND]
    for k in sorted(keep, key=lambda k: float(entries[k].get("score", 1.0))):  # best score drawn last
        e, m = entries[k], ms[k]
        cid = int(e["category_id"])
        color = FALSE_POSITIVE_COLOR if (scored and m is None) else CATEGORY_COLORS[CATEGORIES[cid - 1]]
        seg = e.get("segmentation")
        rle = None if seg is None else masks.Rle(size=tuple(seg["size"]), counts=seg["counts"])
        if e.get("bbox") is not None:
            box = [float(x) for x in e["bbox"]]
        elif rle is not None:
            box = list(masks.bbox(rle))
        else:
            continue
        if rle is not None and tuple(rle.size) == (h, w):
            mask_img[masks.decode(rle) > 0] = k + 1
            mask_info.append(rr.AnnotationInfo(id=k + 1, label=f"pred {k}", color=color))
        idx.append(k)
        boxes.append(box)
        cids.append(cid)
        colors.append(color)
        labels.append(prediction_label(e, m, scored, long_labels))
        status.append(STATUS_UNSCORED if not scored else STATUS_MATCHED if m is not None else STATUS_FALSE_POSITIVE)
        kps = e.get("keypoints")
        if kps:
            uv = np.array(kps, dtype=np.float64).reshape(-1, 3)
            vis = uv[:, 2] > 0
            out.log(f"{IMAGE}/{name}/keypoints/{k}",
                    rr.Points2D(uv[vis, :2] + 0.5, class_ids=cid, keypoint_ids=np.flatnonzero(vis).tolist(),
                                radii=-2.0, show_labels=False))
            gt = by_id.get(m.instance_id) if m is not None else None
            if gt is not None and gt.keypoints is not None:
                for i, kp in enumerate(gt.keypoints):
                    if kp.visibility > 0 and vis[i]:
                        err_strips.append([[kp.u + 0.5, kp.v + 0.5], uv[i, :2] + 0.5])
        g = e.get("grasp") or {}
        if g.get("point_px") is not None:
            gp_uv.append([g["point_px"][0] + 0.5, g["point_px"][1] + 0.5])
            gp_colors.append(color)
        if g.get("point_cam") is not None and g.get("normal_cam") is not None:
            origins.append(camera.transform(T, np.array(g["point_cam"], dtype=np.float64))[0])
            vectors.append(0.05 * camera.rotate(T, np.array(g["normal_cam"], dtype=np.float64))[0])
    mm = [ms[k] for k in idx]
    out.log(f"{IMAGE}/{name}/boxes",
            rr.Boxes2D(array=np.array(boxes, dtype=np.float64).reshape(-1, 4), array_format=rr.Box2DFormat.XYWH,
                       class_ids=cids, colors=colors, labels=labels,
                       radii=[THIN if s == STATUS_MATCHED else -1.5 for s in status]),
            rr.AnyValues(
                prediction_index=idx, status=status, score=[float(entries[k].get("score", 1.0)) for k in idx],
                category=[CATEGORIES[c - 1] for c in cids],
                gt_instance_id=[-1 if m is None else m.instance_id for m in mm],
                iou=[math.nan if m is None else m.iou for m in mm],
                box_iou=[math.nan if m is None else _num(m.box_iou) for m in mm],
                mask_iou=[math.nan if m is None else _num(m.mask_iou) for m in mm],
                keypoint_error_px=[math.nan if m is None else _num(m.keypoint_error_px) for m in mm],
                keypoint_nme=[math.nan if m is None else _num(m.keypoint_nme) for m in mm],
                grasp_error_px=[math.nan if m is None else _num(m.grasp_error_px) for m in mm],
                grasp_angle_deg=[math.nan if m is None else _num(m.grasp_angle_deg) for m in mm]))
    if len(mask_info) > 1:
        out.log(f"{IMAGE}/{name}/masks", rr.AnnotationContext(mask_info), rr.SegmentationImage(mask_img, opacity=0.4))
    if err_strips:
        out.log(f"{IMAGE}/{name}/keypoint_errors", rr.LineStrips2D(err_strips, colors=(255, 255, 255), radii=-0.75))
    if gp_uv:
        out.log(f"{IMAGE}/{name}/grasp_points", rr.Points2D(np.array(gp_uv), colors=gp_colors, radii=-3.0))
    if origins:
        out.log(f"{ROOT}/{name}/grasps", rr.Arrows3D(origins=np.array(origins), vectors=np.array(vectors),
                                                     colors=(255, 255, 255), radii=0.003))
    miss = [by_id[i] for i in missed if i in by_id]
    if miss:
        out.log(f"{IMAGE}/{name}/missed",
                rr.Boxes2D(array=np.array([p.bbox for p in miss], dtype=np.float64).reshape(-1, 4),
                           array_format=rr.Box2DFormat.XYWH, colors=MISSED_COLOR, radii=-2.0,
                           labels=[f"missed #{p.instance_id}" if not long_labels else f"missed {long_label(p)}"
                                   for p in miss]),
                rr.AnyValues(status=["missed"] * len(miss), gt_instance_id=[p.instance_id for p in miss],
                             category=[p.category for p in miss]))
        posed = [p for p in miss if p.pose_world is not None and p.size_m is not None]
        if posed:
            out.log(f"{ROOT}/{name}/missed", _boxes3d(posed, colors=MISSED_COLOR, radii=0.003))
    if regions is not None:
        out.log(f"{IMAGE}/{name}/regions", rr.SegmentationImage(np.asarray(regions, np.uint8), opacity=0.5))
    out.close()


# The 3-D view keeps the RGB in the camera frustum but not the 2-D labels (they would float there)
# nor the depth image (rerun would back-project it a second time beside world/points).
_3D = ["+ $origin/**", "- $origin/camera/image/gt/**", "- $origin/camera/image/pred/**",
       "- $origin/camera/image/instances", "- $origin/camera/image/regions", "- $origin/camera/image/depth"]


def blueprint(*, predictions: bool = False, pred_regions: bool = False) -> Any:
    """RGB with labels, depth and 3-D side by side; instances and regions below.

    With ``predictions`` a second RGB view shows them (and the missed parcels); with ``pred_regions``
    a view of the predicted region map joins the bottom row.
    """
    import rerun.blueprint as rrb

    if predictions:
        top = [rrb.Spatial2DView(name="RGB + labels", origin=IMAGE, contents=["+ $origin/rgb", "+ $origin/gt/**"]),
               rrb.Spatial2DView(name="RGB + predictions", origin=IMAGE,
                                 contents=["+ $origin/rgb", "+ $origin/pred/**", "- $origin/pred/regions"]),
               rrb.Spatial3DView(name="3D", origin=ROOT, contents=_3D)]
        bottom = [rrb.Spatial2DView(name="Depth", origin=IMAGE, contents=["+ $origin/depth"])]
    else:
        top = [rrb.Spatial2DView(name="RGB", origin=IMAGE, contents=["+ $origin/rgb", "+ $origin/gt/**"]),
               rrb.Spatial2DView(name="Depth", origin=IMAGE, contents=["+ $origin/depth"]),
               rrb.Spatial3DView(name="3D", origin=ROOT, contents=_3D)]
        bottom = []
    bottom += [rrb.Spatial2DView(name="Instances", origin=IMAGE, contents=["+ $origin/rgb", "+ $origin/instances"]),
               rrb.Spatial2DView(name="Regions", origin=IMAGE, contents=["+ $origin/rgb", "+ $origin/regions"])]
    if pred_regions:
        bottom.append(rrb.Spatial2DView(name="Predicted regions", origin=IMAGE,
                                        contents=["+ $origin/rgb", "+ $origin/pred/regions"]))
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*top), rrb.Horizontal(*bottom), row_shares=[3, 2]),
                         collapse_panels=True)


def log_dataset(rec: Any, root: str | Path, scene_ids: Sequence[str], *, progress: Any = None,
                long_labels: bool = False) -> int:
    """Log the given scenes of a dataset, one step each; returns how many were logged."""
    ds = io.Dataset(root)
    log_static(rec)
    items = progress(list(enumerate(scene_ids))) if progress else enumerate(scene_ids)
    n = 0
    for step, sid in items:
        scene = ds.scene(sid)
        log_scene(rec, scene, ds.arrays(scene), step=step, long_labels=long_labels)
        n += 1
    return n
