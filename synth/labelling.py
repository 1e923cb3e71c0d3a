"""Ground-truth labels of a settled, rendered scene -> :class:`parceldata.schema.Parcel` records.

Inputs are the simulator's ground truth: the instance ids the renderer saw, the clean metric depth,
every parcel's pose and mesh, the camera, and the contact-derived supports. The label rules are
computed by ``parceldata.labels.face_labels`` (the importers call the same function); this module
only supplies the exact face geometry. ``docs/synth.md`` writes the rules out.

Amodal masks come from exact projection: every mesh triangle is projected through the pinhole
camera and rasterised with the pixel-centre rule (:func:`rasterize_triangles`). That is exact for
a pinhole camera and costs well under a millisecond per parcel, where a per-parcel render would
cost a full render each. The renderer and this rasteriser can disagree on pixels whose centre lies
on a triangle edge, so the visible mask (from the renderer) is added to the amodal mask to keep
visible within amodal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from parceldata.synth import assets
from parceldata.synth.spec import SceneSpec

from parceldata import camera, labels, masks
from parceldata.labels import PickRule
from parceldata.masks import rasterize_triangles  # noqa: F401  (moved to the core; re-exported)
from parceldata.schema import Parcel, SortingFace


@dataclass(frozen=True)
class FaceInfo:
    """What the pick check needs about each parcel's sorting face."""

    region: int
    normal_world: np.ndarray  # (3,)


def sorting_face_region(geo: assets.ParcelGeometry, T_world_parcel: np.ndarray) -> int:
    """The face region whose outward normal points most upward in the world (DESIGN "Sorting face").

    For a box, one of its 6 faces; for a soft parcel, the one of its two sheets that faces up.
    """
    R = np.asarray(T_world_parcel)[:3, :3]
    ups = [float((R @ geo.outward_normal(r))[2]) for r in geo.regions]
    return geo.regions[int(np.argmax(ups))]


def label_parcels(spec: SceneSpec, poses: dict[int, np.ndarray], instances: np.ndarray, depth_clean_m: np.ndarray,
                  supports: dict[int, tuple[int, ...]], rule: PickRule
                  ) -> tuple[list[Parcel], np.ndarray, dict[int, FaceInfo]]:
    """Labels for every parcel of ``spec`` (visible or not), the regions map, and face info.

    ``instances`` (H, W) uint16 from the renderer; ``depth_clean_m`` (H, W) metres, 0 = no hit;
    ``poses`` instance id -> 4x4 T_world_parcel. Parcels follow ``spec.parcels`` order.
    """
    cam_spec = spec.camera
    H, W = cam_spec.height, cam_spec.width
    K = np.asarray(cam_spec.K)
    T_world_cam = np.asarray(cam_spec.T_world_cam)
    T_cam_world = camera.invert(T_world_cam)
    parcels: list[Parcel] = []
    faces_visible: dict[int, np.ndarray] = {}
    info: dict[int, FaceInfo] = {}
    for ps in spec.parcels:
        iid = ps.instance_id
        geo = assets.geometry(ps.shape)
        T = poses[iid]
        T_cp = T_cam_world @ T
        visible = instances == iid
        amodal = rasterize_triangles(_project_tris(geo.all_triangles(), T_cp, K), H, W) | visible
        region = sorting_face_region(geo, T)
        n_local = geo.outward_normal(region)
        normal_world = T[:3, :3] @ n_local
        normal_cam = T_cp[:3, :3] @ n_local
        face_tris = _project_tris(geo.face_triangles(region), T_cp, K)
        complete = rasterize_triangles(face_tris, H, W)
        rect_local, _ = geo.face_rectangle(region)
        centre_cam = camera.transform(T_cp, rect_local.mean(axis=0)[None])[0]
        front = float(normal_cam @ centre_cam) < 0  # the face turns towards the camera
        face_vis = (visible & complete) if front else np.zeros_like(visible)
        # Keypoints: corners of the central picking rectangle on the mesh surface, projected. The
        # exact face plane (through the picking rectangle's centre) carries P1->P2 for the grasp x axis.
        pick_cam = camera.transform(T_cp, geo.picking_rectangle(region, rule.picking_rect_scale))
        lab = labels.face_labels(labels.FaceGeometry(
            visible=face_vis, complete=complete, picking_rect_px=camera.project(pick_cam, K), normal_cam=normal_cam,
            plane=labels.plane_through(pick_cam.mean(axis=0), normal_cam), cup_depth_m=float(centre_cam[2]),
            depth_m=depth_clean_m, complete_area_px=labels.projected_area_px(face_tris, H, W)),
            K, T_world_cam, rule)
        faces_visible[iid] = face_vis
        info[iid] = FaceInfo(region=region, normal_world=normal_world)
        parcels.append(Parcel(
            instance_id=iid, category=ps.category, bbox=masks.bbox_of_mask(visible), area=int(visible.sum()),
            visible_mask=masks.encode(visible), amodal_mask=masks.encode(amodal),
            sorting_face=SortingFace(visible=masks.encode(face_vis), complete=masks.encode(complete),
                                     complete_area_px=lab.complete_area_px,
                                     normal_cam=_unit(normal_cam), normal_world=_unit(normal_world),
                                     source="simulation"),
            occlusion_degree=lab.occlusion_degree, pickable=lab.pickable, keypoints=lab.keypoints,
            sorting_position_px=lab.sorting_position_px, grasp=lab.grasp,
            size_m=tuple(float(x) for x in geo.size_m), pose_world=_mat(T), support=supports.get(iid, ())))
    regions = labels.regions_map(instances, faces_visible)
    return parcels, regions, info


def _project_tris(tris_local: np.ndarray, T_cam_parcel: np.ndarray, K: np.ndarray) -> np.ndarray:
    pts = camera.transform(T_cam_parcel, tris_local.reshape(-1, 3))
    pts[:, 2] = np.maximum(pts[:, 2], 1e-4)  # the camera is far above the stack; guard the division
    return camera.project(pts, K).reshape(-1, 3, 2)


def _unit(v: np.ndarray) -> tuple[float, float, float]:
    v = np.asarray(v, dtype=np.float64)
    v = v / np.linalg.norm(v)
    return (float(v[0]), float(v[1]), float(v[2]))


def _mat(T: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(T))
