"""The one label pipeline of the generator (from simulation ground truth) and the importers (from
annotated masks and real depth).

:func:`face_labels` turns a parcel's sorting face, as its source knows it (:class:`FaceGeometry`:
synth passes the exact geometry of the posed mesh, ``parceldata.derive`` the RANSAC plane fit), into
its labels: occlusion degree, keypoints P1..P4, grasp (pixel, camera point, normal, frame) and the
pickable flag. :func:`regions_map` then paints the scene's regions. Both sources call these and
nothing else decides a label, so a rule changes in one place. The building blocks (keypoint order,
picking rectangle, cup radius, grasp pixel, the pickable rule) are public for the tests and the
toy-scene builder.

The rules are written in datasets/README.md ("Label rules"); the constants here are their defaults.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from parceldata import camera, geometry
from parceldata.geometry import Plane
from parceldata.schema import REGION_BACKGROUND, REGION_PICKABLE, REGION_UNPICKABLE, Grasp, Keypoint


@dataclass(frozen=True)
class PickRule:
    """When a parcel counts as ``pickable`` (datasets/README.md, "The pickable rule").

    The same dataclass is the generator's ``labels`` config section (``synth/config.py``), so the
    YAML keys are these field names.
    """

    cup_diameter_m: float = 0.03  # suction cup diameter
    min_occlusion_degree: float = 0.5  # at least this share of the sorting face must be visible
    max_face_tilt_deg: float = 60.0  # the face normal within this angle of world up (or of -z_cam)
    picking_rect_scale: float = 0.5  # picking rectangle = central rectangle at this share of the face


def occlusion_degree(face_visible: np.ndarray, face_complete: np.ndarray) -> float:
    """Seed 001, section 2.3: visible face pixels / complete face pixels (1 = fully visible).

    Visible pixels outside the complete face are not counted.
    """
    complete = int(face_complete.sum())
    if complete == 0:
        return 0.0
    return float(np.logical_and(face_visible, face_complete).sum()) / complete


def regions_map(instances: np.ndarray, faces_visible: dict[int, np.ndarray]) -> np.ndarray:
    """(H, W) uint8: 0 background, 1 pickable (a visible sorting face), 2 other visible parcel surface.

    ``faces_visible`` maps instance id -> visible sorting-face mask; every parcel's face counts as
    region 1 whether or not the parcel passes the pickable rule (seed 001, Fig. 4: the face is the
    pickable *region*; the per-parcel ``pickable`` flag is a separate decision).
    """
    out = np.where(instances > 0, REGION_UNPICKABLE, REGION_BACKGROUND).astype(np.uint8)
    for iid, face in faces_visible.items():
        out[face & (instances == iid)] = REGION_PICKABLE
    return out


def cup_radius_px(K: np.ndarray, depth_m: float, cup_diameter_m: float) -> float:
    """Radius in pixels of a cup of ``cup_diameter_m`` seen fronto-parallel at ``depth_m``."""
    f = 0.5 * (float(K[0][0]) + float(K[1][1]))
    return 0.5 * cup_diameter_m * f / max(depth_m, 1e-6)


def clearance_px(mask: np.ndarray) -> np.ndarray:
    """Distance in pixels from each mask pixel to the nearest pixel outside it (0 outside)."""
    padded = np.pad(mask.astype(np.uint8), 1)  # the image border counts as outside
    return cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1]


def order_corners(corners: np.ndarray) -> np.ndarray:
    """Order 4 rectangle corners (4, 2) as P1..P4 (DESIGN "Sorting face", seed 000 eqs. 9-10).

    P1->P2 runs along a long edge and P4->P3 is parallel to it; P1-P2-P3-P4 goes round the
    rectangle. Fixed choice: the long-edge direction d is taken with d_u > 0 (or d_v > 0 if it is
    vertical); P1-P2 is the long edge whose points have the smaller projection on (-d_v, d_u)
    (for a horizontal edge: the upper one).
    """
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    return c[corner_order(c)]


def corner_order(corners: np.ndarray) -> np.ndarray:
    """The permutation (4,) of :func:`order_corners`: ``corners[corner_order(corners)]`` is P1..P4.

    Used to restore the canonical order after an augmentation (a flip mirrors it)."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    centre = c.mean(axis=0)
    idx = np.argsort(np.arctan2(c[:, 1] - centre[1], c[:, 0] - centre[0]), kind="stable")  # round the polygon
    if np.linalg.norm(c[idx[2]] - c[idx[1]]) > np.linalg.norm(c[idx[1]] - c[idx[0]]) + 1e-9:
        idx = np.roll(idx, -1)  # make idx0 -> idx1 a long edge
    d = c[idx[1]] - c[idx[0]]
    d = d / max(np.linalg.norm(d), 1e-12)
    if d[0] < -1e-9 or (abs(d[0]) <= 1e-9 and d[1] < 0):
        d = -d
    n = np.array([-d[1], d[0]])
    edges = [(idx[0], idx[1]), (idx[3], idx[2])]  # the two long edges, as index pairs
    first = min(edges, key=lambda e: float((c[e[0]] + c[e[1]]) @ n))
    other = edges[1] if first == edges[0] else edges[0]
    i1, i2 = first if float((c[first[1]] - c[first[0]]) @ d) > 0 else first[::-1]
    # P4 is the corner of the other long edge adjacent to P1.
    i4, i3 = other if np.linalg.norm(c[other[0]] - c[i1]) < np.linalg.norm(c[other[1]] - c[i1]) else other[::-1]
    return np.array([i1, i2, i3, i4])


def picking_rectangle_3d(face_corners: np.ndarray, scale: float) -> np.ndarray:
    """The central picking rectangle of a planar face: its corners shrunk towards the centre.

    (4, 3) in -> (4, 3) out, corner order kept.
    """
    c = np.asarray(face_corners, dtype=np.float64)
    centre = c.mean(axis=0)
    return centre + scale * (c - centre)


def diagonal_intersection(p: np.ndarray) -> np.ndarray:
    """Where the diagonals P1-P3 and P2-P4 of (4, 2) keypoints cross: the sorting position."""
    p = np.asarray(p, dtype=np.float64)
    a, b, c, d = p
    r, s = c - a, d - b
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-12:
        return p.mean(axis=0)
    t = ((b - a)[0] * s[1] - (b - a)[1] * s[0]) / denom
    return a + t * r


def keypoints_from_px(points_uv: np.ndarray, face_visible: np.ndarray) -> tuple[Keypoint, ...]:
    """(4, 2) ordered pixel points -> Keypoints with COCO visibility: 2 when the keypoint's pixel is on
    the visible sorting face, 1 when it is inside the image but hidden, 0 (not labelled, the projected
    coordinates kept) when it projects outside the image."""
    h, w = face_visible.shape
    out = []
    for u, v in np.asarray(points_uv, dtype=np.float64):
        r, c = int(round(v)), int(round(u))
        if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
            vis = 0
        elif 0 <= r < h and 0 <= c < w and face_visible[r, c]:
            vis = 2
        else:
            vis = 1
        out.append(Keypoint(u=float(u), v=float(v), visibility=vis))
    return tuple(out)


def choose_grasp_pixel(face_visible: np.ndarray, preferred_uv: np.ndarray | None, radius_px: float
                       ) -> tuple[tuple[float, float], float]:
    """Where the cup goes: the sorting position ``preferred_uv`` when the cup fits there inside the
    visible face, otherwise the visible-face pixel farthest from the face border.

    Returns ((u, v), clearance in pixels at that point).
    """
    clear = clearance_px(face_visible)
    if preferred_uv is not None:
        c, r = int(round(preferred_uv[0])), int(round(preferred_uv[1]))
        if 0 <= r < clear.shape[0] and 0 <= c < clear.shape[1] and clear[r, c] >= radius_px:
            return (float(c), float(r)), float(clear[r, c])
    idx = int(np.argmax(clear))
    r, c = divmod(idx, clear.shape[1])
    return (float(c), float(r)), float(clear[r, c])


def grasp_from_face(point_px: tuple[float, float], depth_m: np.ndarray | None, K: np.ndarray,
                    normal_cam: np.ndarray | None, long_axis_cam: np.ndarray | None) -> Grasp:
    """Build the grasp record. 3-D fields are None where depth or the normal is missing.

    ``point_cam`` back-projects the grasp pixel from ``depth_m`` (metres, 0 = no reading).
    """
    u, v = point_px
    point_cam = None
    if depth_m is not None:
        z = float(depth_m[int(round(v)), int(round(u))])
        if z > 0 and np.isfinite(z):
            point_cam = tuple(float(x) for x in camera.backproject(np.array([[u, v]]), np.array([z]), K)[0])
    euler = None
    normal = None
    if normal_cam is not None:
        n = np.asarray(normal_cam, dtype=np.float64)
        n = n / np.linalg.norm(n)
        normal = tuple(float(x) for x in n)
        euler = geometry.euler_deg(geometry.grasp_rotation(n, long_axis_cam))
    return Grasp(point_px=(float(u), float(v)), point_cam=point_cam, normal_cam=normal, euler_deg=euler)


def face_tilt_deg(normal_cam: np.ndarray, T_world_cam: np.ndarray | None) -> float:
    """Angle between the outward face normal and world up (or the camera's -z without extrinsics)."""
    n = np.asarray(normal_cam, dtype=np.float64)
    if T_world_cam is not None:
        return geometry.angle_between_deg(camera.rotate(T_world_cam, n)[0], np.array([0.0, 0.0, 1.0]))
    return geometry.angle_between_deg(n, np.array([0.0, 0.0, -1.0]))


def is_pickable(rule: PickRule, occ_degree: float | None, clearance: float, radius_px: float,
                tilt_deg: float | None) -> bool:
    """The documented pickable rule: enough of the face visible, the cup fits, the face not too steep.

    Without an occlusion degree or a tilt (no complete face, no depth) that part of the rule is
    skipped, so imports without depth decide on visibility of the cup seat alone.
    """
    if occ_degree is not None and occ_degree < rule.min_occlusion_degree:
        return False
    if clearance < radius_px:
        return False
    if tilt_deg is not None and tilt_deg > rule.max_face_tilt_deg:
        return False
    return True


# ----------------------------------------------------------------------- the one pipeline ---

@dataclass(frozen=True)
class FaceGeometry:
    """A parcel's sorting face as its source knows it: the input of :func:`face_labels`.

    Masks are (H, W) bool. ``picking_rect_px`` is the central picking rectangle's 4 corners
    projected to (u, v), in any order (the source builds it: on the mesh surface for synth, on the
    fitted plane for imports). Everything 3-D is in the camera frame and may be absent (None) when
    the source has no depth: then no 3-D label is invented.

    How the 3-D fields are used:

    * ``normal_cam``: the outward face normal (grasp normal, Euler angles, face tilt).
    * ``plane``: the face plane (``parceldata.geometry.Plane``, camera frame). Pixels are lifted
      onto it (ray-plane intersection) for the grasp x axis, the cup depth and the grasp point
      wherever the fields below do not give them.
    * ``long_axis_cam``: the grasp frame's x axis; None = P1->P2 lifted onto ``plane``.
    * ``cup_depth_m``: the depth at which the cup's pixel radius is measured; None = the plane's
      depth at the sorting position (its centroid's depth if the ray misses), or, without a plane, a
      1 px radius (the cup size in pixels is unknown; the seat must be a face interior pixel).
    * ``depth_m``: (H, W) metres, 0 = no reading; when given, the grasp point back-projects the
      grasp pixel's reading; otherwise it is the grasp pixel lifted onto ``plane``.
    """

    visible: np.ndarray
    complete: np.ndarray
    picking_rect_px: np.ndarray
    normal_cam: np.ndarray | None = None
    plane: Plane | None = None
    long_axis_cam: np.ndarray | None = None
    cup_depth_m: float | None = None
    depth_m: np.ndarray | None = None


@dataclass(frozen=True)
class FaceLabels:
    """The labels :func:`face_labels` derives for one parcel."""

    occlusion_degree: float
    keypoints: tuple[Keypoint, Keypoint, Keypoint, Keypoint]
    grasp: Grasp | None  # None when no part of the face is visible
    pickable: bool


def face_labels(face: FaceGeometry, K: np.ndarray, T_world_cam: np.ndarray | None, rule: PickRule) -> FaceLabels:
    """A parcel's labels from its sorting face (datasets/README.md, "Label rules").

    Occlusion degree = visible / complete face pixels; keypoints = the picking rectangle's corners in
    the P1..P4 order of :func:`order_corners`, with COCO visibility; the cup goes to the diagonals'
    crossing when it fits there, else to the visible pixel farthest from the face border; the grasp
    frame has z against the outward normal and x along the long axis; pickable by
    :func:`is_pickable`. ``K`` 3x3; ``T_world_cam`` 4x4, or None (the tilt is then measured from the
    camera's -z axis).
    """
    K = np.asarray(K, dtype=np.float64)
    occ = occlusion_degree(face.visible, face.complete)
    kp_uv = order_corners(face.picking_rect_px)
    keypoints = keypoints_from_px(kp_uv, face.visible)
    grasp, pickable = None, False
    if face.visible.any():
        preferred = diagonal_intersection(kp_uv)
        depth = _cup_depth_m(face, preferred, K)
        radius = 1.0 if depth is None else cup_radius_px(K, depth, rule.cup_diameter_m)
        (u, v), clearance = choose_grasp_pixel(face.visible, preferred, radius)
        grasp = grasp_from_face((u, v), face.depth_m, K, face.normal_cam, _grasp_x_axis(face, kp_uv, K))
        if face.depth_m is None and face.plane is not None:
            pc = camera.intersect_plane(np.array([[u, v]]), K, face.plane)[0]
            if np.isfinite(pc).all():
                grasp = dataclasses.replace(grasp, point_cam=tuple(float(x) for x in pc))
        tilt = face_tilt_deg(face.normal_cam, T_world_cam) if face.normal_cam is not None else None
        pickable = is_pickable(rule, occ, clearance, radius, tilt)
    return FaceLabels(occlusion_degree=float(occ), keypoints=keypoints,  # type: ignore[arg-type]
                      grasp=grasp, pickable=bool(pickable))


def _cup_depth_m(face: FaceGeometry, preferred_uv: np.ndarray, K: np.ndarray) -> float | None:
    if face.cup_depth_m is not None:
        return float(face.cup_depth_m)
    if face.plane is None:
        return None
    p = camera.intersect_plane(np.asarray(preferred_uv, dtype=np.float64)[None], K, face.plane)[0]
    return float(p[2]) if np.isfinite(p).all() else float(face.plane.centroid[2])


def _grasp_x_axis(face: FaceGeometry, kp_uv: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    if face.long_axis_cam is not None:
        return face.long_axis_cam
    if face.plane is None:
        return None
    kp3 = camera.intersect_plane(kp_uv, K, face.plane)
    return kp3[1] - kp3[0] if np.isfinite(kp3).all() else None
