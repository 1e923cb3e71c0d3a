"""Label derivation from instance masks and real depth: the path real captures take into the format.

Given the visible mask of each parcel (from Labelme, VOC, COCO or per-instance PNGs), an optional
depth map and the camera, this module derives the same labels the generator writes, built on the
rules the generator shares (:mod:`parceldata.labels`, :mod:`parceldata.geometry`):

* **sorting face** (visible part): the plane region of the instance found by RANSAC on its depth
  (seed 001, section 2.3). When RANSAC finds two planes of similar support (a box seen obliquely
  shows a side too) the one whose outward normal is closest to world up (or the camera's -z without
  extrinsics) wins. Depth holes (0) take the label of the nearest pixel with a reading. Without
  depth the visible mask stands in for the face (source ``mask_rect``: a top-down view assumption).
* **complete face**: an annotated polygon if there is one (source ``annotated``), otherwise the
  minimum-area rectangle of the visible face, fitted in the face plane when there is depth
  (``ransac_rect``) or in the image when there is not (``mask_rect``), united with the visible face.
  A rectangle fitted to the visible part cannot see what is hidden, so without an annotated
  polygon the occlusion degree is an upper bound.
* **faces cut by the image border**: an annotated polygon may run outside the image; its whole
  area (off-image part included) is the complete area. Any other complete face (an annotated mask,
  or a fitted rectangle) that touches the image border has an unknown extent: its occlusion degree
  and ``complete_area_px`` are null and the parcel is not pickable (datasets/README.md, "Faces cut
  by the image border").
* **occlusion degree**, **regions map**, the **pickable** flag, the **4 keypoints** (the central
  picking rectangle, seed 000 eqs. 9-10) and the **grasp** (pixel, camera-frame point by ray-plane
  intersection so a hole at the grasp pixel does not lose it, outward normal, Euler angles): computed
  by :func:`parceldata.labels.face_labels`, the function the generator calls too; this module only
  supplies the face (its masks, the picking rectangle and the fitted plane).

Anything 3-D without depth (point, normal, Euler angles, tilt) is ``None``: absent, never invented.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from parceldata import camera, geometry, labels, masks
from parceldata.camera import intersect_plane, rays  # noqa: F401  (re-exported: part of this module's API)
from parceldata.geometry import Plane
from parceldata.labels import PickRule
from parceldata.schema import Parcel, SortingFace


@dataclass(frozen=True)
class DeriveConfig:
    """Parameters of the derivation (written into the import config of the manifest)."""

    ransac_threshold_m: float = 0.006  # inlier distance; above the ~2 mm noise of structured-light sensors
    ransac_iterations: int = 300
    max_points: int = 4000  # RANSAC runs on a random subsample of at most this many points
    edge_erode_px: int = 1  # mixed depth at mask borders ("flying pixels") is left out of the fit
    second_plane_ratio: float = 0.5  # a 2nd plane competes if it has this share of the 1st's inliers
    min_points: int = 30  # fewer valid depth points than this: treated as no depth
    rule: PickRule = PickRule()


@dataclass(frozen=True)
class Instance:
    """One annotated parcel of a capture."""

    instance_id: int
    category: str
    visible: np.ndarray  # (H, W) bool, the visible mask
    amodal: np.ndarray | None = None  # (H, W) bool, if the annotation had one
    face_polygon: np.ndarray | None = None  # (N >= 3, 2) pixel (u, v): the annotated complete face
    face_mask: np.ndarray | None = None  # (H, W) bool: the annotated complete face as a mask (COCO RLE)


@dataclass(frozen=True)
class Face:
    """The sorting face of one instance, as derived."""

    visible: np.ndarray  # (H, W) bool
    complete: np.ndarray  # (H, W) bool, contains ``visible``
    corners_px: np.ndarray  # (4, 2) (u, v) corners of the complete face
    plane: Plane | None  # camera frame, normal outward (towards the camera); None without depth
    source: str  # annotated | ransac_rect | mask_rect
    complete_area_px: int | None = None  # whole-plane pixel count of an annotated polygon (None: ``complete``'s)
    extent_unknown: bool = False  # the complete face touches the image border and was not annotated whole


# ------------------------------------------------------------------------------ plane helpers ---

def _up_tilt_deg(normal_cam: np.ndarray, T_world_cam: np.ndarray | None) -> float:
    return labels.face_tilt_deg(normal_cam, T_world_cam)


def _oriented(plane: Plane) -> Plane:
    """The plane with its normal flipped to point from the surface towards the camera (outward)."""
    n = geometry.orient_towards(plane.normal, -plane.centroid)
    if n is plane.normal or np.allclose(n, plane.normal):
        return plane
    return dataclasses.replace(plane, normal=-plane.normal, offset=-plane.offset)


def fit_face_plane(points: np.ndarray, rng: np.random.Generator, cfg: DeriveConfig,
                   T_world_cam: np.ndarray | None) -> Plane:
    """RANSAC the sorting plane from (N, 3) camera-frame points of one instance (metres).

    Up to two planes are extracted in sequence; the second competes only with at least
    ``cfg.second_plane_ratio`` of the first's inliers, and the less tilted one wins.
    Raises ValueError when no plane can be found.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) > cfg.max_points:
        p = p[rng.choice(len(p), size=cfg.max_points, replace=False)]
    first = _oriented(geometry.fit_plane_ransac(p, rng, threshold=cfg.ransac_threshold_m,
                                                iterations=cfg.ransac_iterations))
    best = first
    rest = p[~first.inliers]
    n_first = int(first.inliers.sum())
    if len(rest) >= max(cfg.min_points, cfg.second_plane_ratio * n_first):
        try:
            second = _oriented(geometry.fit_plane_ransac(rest, rng, threshold=cfg.ransac_threshold_m,
                                                         iterations=cfg.ransac_iterations))
        except ValueError:
            second = None
        if second is not None and second.inliers.sum() >= cfg.second_plane_ratio * n_first \
                and _up_tilt_deg(second.normal, T_world_cam) < _up_tilt_deg(first.normal, T_world_cam):
            best = second
    # Refit on every point of the whole cloud that lies on the chosen plane.
    on = best.distance(np.asarray(points, dtype=np.float64)) <= cfg.ransac_threshold_m
    if on.sum() >= 3:
        refit = _oriented(geometry.fit_plane_lstsq(np.asarray(points, dtype=np.float64)[on]))
        best = dataclasses.replace(refit, inliers=on)
    return best


def _largest_component(mask: np.ndarray) -> np.ndarray:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask.astype(bool)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return lab == k


def face_mask_from_plane(visible: np.ndarray, depth_m: np.ndarray, K: np.ndarray, plane: Plane,
                         threshold_m: float) -> np.ndarray:
    """Visible pixels of the instance that lie on ``plane``; holes take their nearest reading's label.

    ``depth_m`` is (H, W) metres, 0 = no reading. Returns the largest 8-connected component after a
    3x3 opening (noise specks removed), or the raw on-plane pixels if the opening empties it.
    """
    valid = visible & np.isfinite(depth_m) & (depth_m > 0)
    rows, cols = np.nonzero(valid)
    pts = camera.backproject(np.stack([cols, rows], 1).astype(np.float64), depth_m[rows, cols], K)
    on = np.zeros(visible.shape, dtype=bool)
    on[rows, cols] = plane.distance(pts) <= threshold_m
    # Nearest pixel with a reading, for every pixel (scipy's exact EDT); holes inherit its label.
    _, (ir, ic) = ndimage.distance_transform_edt(~valid, return_indices=True)
    filled = on[ir, ic] & visible
    opened = cv2.morphologyEx(filled.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
    face = _largest_component(opened if opened.any() else filled)
    return face & visible


def polygon_mask(poly_uv: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Fill a polygon given in pixel-centre (u, v) coordinates; boundary pixels included."""
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(np.asarray(poly_uv, dtype=np.float64)).astype(np.int32).reshape(-1, 1, 2)], 1)
    return m.astype(bool)


def polygon_area_px(poly_uv: np.ndarray, shape: tuple[int, int]) -> int:
    """The pixel count of :func:`polygon_mask` over the whole image plane, off-image part included
    (the fill on a canvas shifted by whole pixels, so it equals the in-image count for a polygon
    inside the image)."""
    p = np.round(np.asarray(poly_uv, dtype=np.float64)).astype(np.int64).reshape(-1, 2)
    lo = p.min(axis=0) - 1
    hi = p.max(axis=0) + 1
    if (hi - lo).max() > labels.MAX_CANVAS_SCALE * max(shape):
        return max(int(polygon_mask(poly_uv, shape).sum()), int(round(cv2.contourArea(p.astype(np.float32)))))
    return int(polygon_mask(p - lo, (int(hi[1] - lo[1]) + 1, int(hi[0] - lo[0]) + 1)).sum())


def _rect_corners_2d(points: np.ndarray) -> np.ndarray:
    """Minimum-area rectangle (cv2.minAreaRect) of (N, 2) points -> (4, 2) corners in order round."""
    return cv2.boxPoints(cv2.minAreaRect(np.asarray(points, dtype=np.float32).reshape(-1, 1, 2))).astype(np.float64)


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def rectangle_in_plane(face: np.ndarray, K: np.ndarray, plane: Plane) -> np.ndarray | None:
    """Minimum-area rectangle of the face pixels fitted in the face plane, projected: (4, 2) (u, v).

    The face pixels are lifted onto the plane (ray-plane intersection, so holes and noise do not
    matter), the rectangle is fitted in plane coordinates, and its corners are projected back.
    """
    rows, cols = np.nonzero(face)
    if len(rows) < 3:
        return None
    pts = intersect_plane(np.stack([cols, rows], 1), K, plane)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 3:
        return None
    e1, e2 = _plane_basis(plane.normal)
    c = plane.centroid
    ab = np.stack([(pts - c) @ e1, (pts - c) @ e2], 1)
    corners_ab = _rect_corners_2d(ab)
    corners = c + corners_ab[:, :1] * e1 + corners_ab[:, 1:] * e2
    if np.any(corners[:, 2] <= 0):
        return None
    return camera.project(corners, K)


# ------------------------------------------------------------------------------- derivation ----

def derive_face(inst: Instance, depth_m: np.ndarray | None, K: np.ndarray, T_world_cam: np.ndarray | None,
                rng: np.random.Generator, cfg: DeriveConfig) -> Face:
    """The sorting face of one instance (module docstring gives the rules)."""
    visible = inst.visible.astype(bool)
    shape = visible.shape
    plane = None
    face = visible
    if depth_m is not None:
        fit_mask = visible
        if cfg.edge_erode_px > 0:
            k = np.ones((2 * cfg.edge_erode_px + 1,) * 2, np.uint8)
            eroded = cv2.erode(visible.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
            if eroded.sum() >= cfg.min_points:
                fit_mask = eroded.astype(bool)
        pts, _ = camera.depth_to_points(depth_m, K, fit_mask)
        if len(pts) >= cfg.min_points:
            try:
                plane = fit_face_plane(pts, rng, cfg, T_world_cam)
            except ValueError:
                plane = None
        if plane is not None:
            face = face_mask_from_plane(visible, depth_m, K, plane, cfg.ransac_threshold_m)
            if not face.any():
                plane, face = None, visible
    area = None
    if inst.face_polygon is not None:
        poly = np.asarray(inst.face_polygon, dtype=np.float64)
        complete = polygon_mask(poly, shape)
        area = polygon_area_px(poly, shape)
        corners = poly if len(poly) == 4 else _rect_corners_2d(poly)
        source = "annotated"
    elif inst.face_mask is not None and inst.face_mask.any():
        complete = inst.face_mask.astype(bool)
        rows, cols = np.nonzero(complete)
        corners = _rect_corners_2d(np.stack([cols, rows], 1))
        source = "annotated"
    else:
        corners = rectangle_in_plane(face, K, plane) if plane is not None else None
        source = "ransac_rect"
        if corners is None:
            rows, cols = np.nonzero(face)
            corners = _rect_corners_2d(np.stack([cols, rows], 1)) if len(rows) else np.zeros((4, 2))
            source = "mask_rect"
        complete = polygon_mask(corners, shape)
    if area is not None:  # visible face pixels outside the annotated polygon join the complete face
        area += int((face & ~complete).sum())
    complete = complete | face
    unknown = area is None and labels.touches_border(complete)
    return Face(visible=face, complete=complete, corners_px=np.asarray(corners, dtype=np.float64),
                plane=plane, source=source, complete_area_px=area, extent_unknown=unknown)


def derive_parcel(inst: Instance, depth_m: np.ndarray | None, K: np.ndarray, T_world_cam: np.ndarray | None,
                  rng: np.random.Generator, cfg: DeriveConfig) -> tuple[Parcel, np.ndarray]:
    """Derive one parcel's labels; returns the record and its visible sorting-face mask.

    ``depth_m``: (H, W) float metres, 0 = no reading, or None. ``K``: 3x3 intrinsics.
    ``T_world_cam``: 4x4 or None (then world-frame fields are absent and tilt is measured from the
    camera's -z axis).
    """
    visible = inst.visible.astype(bool)
    K = np.asarray(K, dtype=np.float64)
    rule = cfg.rule
    face = derive_face(inst, depth_m, K, T_world_cam, rng, cfg)
    keypoints = grasp = sort_pos = None
    occ = area = None
    pickable = False
    normal_cam = normal_world = None
    plane = face.plane
    if face.visible.any():
        corners = face.corners_px
        centre = corners.mean(axis=0)
        rect = centre + rule.picking_rect_scale * (corners - centre)
        if plane is not None:
            # As the generator does: shrink the face's corners towards its centre on the face plane (3-D),
            # then project; shrinking the projected corners in the image is off under perspective.
            c3 = intersect_plane(corners, K, plane)
            if np.isfinite(c3).all() and (c3[:, 2] > 0).all():
                rect = camera.project(labels.picking_rectangle_3d(c3, rule.picking_rect_scale), K)
            normal_cam = plane.normal
            if T_world_cam is not None:
                nw = camera.rotate(T_world_cam, plane.normal)[0]
                normal_world = tuple(float(x) for x in nw / np.linalg.norm(nw))
        lab = labels.face_labels(labels.FaceGeometry(visible=face.visible, complete=face.complete,
                                                     picking_rect_px=rect, normal_cam=normal_cam, plane=plane,
                                                     complete_area_px=face.complete_area_px,
                                                     extent_unknown=face.extent_unknown),
                                 K, T_world_cam, rule)
        occ, keypoints, grasp, pickable = lab.occlusion_degree, lab.keypoints, lab.grasp, lab.pickable
        sort_pos, area = lab.sorting_position_px, lab.complete_area_px
    sorting_face = SortingFace(
        visible=masks.encode(face.visible), complete=masks.encode(face.complete), complete_area_px=area,
        normal_cam=None if normal_cam is None else tuple(float(x) for x in normal_cam),
        normal_world=normal_world, source=face.source)
    parcel = Parcel(
        instance_id=int(inst.instance_id), category=inst.category, bbox=masks.bbox_of_mask(visible),
        area=int(visible.sum()), visible_mask=masks.encode(visible),
        amodal_mask=None if inst.amodal is None else masks.encode(inst.amodal.astype(bool) | visible),
        sorting_face=sorting_face, occlusion_degree=occ, pickable=bool(pickable), keypoints=keypoints,
        sorting_position_px=sort_pos, grasp=grasp)
    return parcel, face.visible


def derive_scene(instances: list[Instance], shape: tuple[int, int], depth_m: np.ndarray | None,
                 K: np.ndarray, T_world_cam: np.ndarray | None, rng: np.random.Generator, cfg: DeriveConfig
                 ) -> tuple[list[Parcel], np.ndarray]:
    """Derive every parcel of a capture and the regions map (``shape`` = (H, W), uint8, 0/1/2).

    ``instances`` must have disjoint visible masks (the importers paint them into one id map first).
    """
    parcels: list[Parcel] = []
    faces: dict[int, np.ndarray] = {}
    ids = np.zeros(shape, np.uint16)
    for inst in instances:
        if not inst.visible.any():
            continue
        parcel, face = derive_parcel(inst, depth_m, K, T_world_cam, rng, cfg)
        parcels.append(parcel)
        faces[inst.instance_id] = face
        ids[inst.visible] = inst.instance_id
    return parcels, labels.regions_map(ids, faces)
