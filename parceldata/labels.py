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

from parceldata import camera, geometry, masks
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


def occlusion_degree(face_visible: np.ndarray, face_complete: np.ndarray,
                     complete_area_px: float | None = None) -> float:
    """Seed 001, section 2.3: visible face pixels / complete face pixels (1 = fully visible).

    The complete face is the whole projected face, including any part outside the image:
    ``complete_area_px`` is its pixel count (:func:`projected_area_px`); None means the face lies
    inside the image, so the count of ``face_complete`` is its area. Visible pixels outside the
    complete face are not counted.
    """
    complete = int(face_complete.sum()) if complete_area_px is None else float(complete_area_px)
    if complete <= 0:
        return 0.0
    return min(1.0, float(np.logical_and(face_visible, face_complete).sum()) / complete)


MAX_CANVAS_SCALE = 8  # the off-image canvas of projected_area_px spans at most this many image sizes


def projected_area_px(tris_uv: np.ndarray, height: int, width: int) -> int:
    """The pixel count of projected triangles (T, 3, 2) over the whole image plane, inside and outside
    the ``height`` x ``width`` image, by the pixel-centre rule of
    :func:`parceldata.masks.rasterize_triangles` (so it equals that mask's count for a face inside the
    image).

    The triangles are rasterised on a canvas shifted by whole pixels to hold them all. Beyond
    ``MAX_CANVAS_SCALE`` image sizes the pixel count outside the image is taken as the continuous
    area there (a face almost at the camera; rare).
    """
    uv = np.asarray(tris_uv, dtype=np.float64).reshape(-1, 3, 2)
    if len(uv) == 0:
        return 0
    lo = np.floor(uv.reshape(-1, 2).min(axis=0)) - 1
    hi = np.ceil(uv.reshape(-1, 2).max(axis=0)) + 1
    cw, ch = int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1
    if cw <= MAX_CANVAS_SCALE * width and ch <= MAX_CANVAS_SCALE * height:
        return int(masks.rasterize_triangles(uv - lo, ch, cw).sum())
    inside = int(masks.rasterize_triangles(uv, height, width).sum())
    a, b, c = uv[:, 0], uv[:, 1], uv[:, 2]
    total = 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]).sum()
    return max(inside, int(round(total)))


def touches_border(mask: np.ndarray) -> bool:
    """Whether an (H, W) mask has a pixel in the image's first or last row or column."""
    m = np.asarray(mask, dtype=bool)
    return bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())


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
    """Order 4 corners of a (projected) rectangle (4, 2) as P1..P4 (DESIGN "Sorting face", seed 000
    eqs. 9-10; datasets/README.md, "Keypoint order").

    P1->P2 runs along the *more horizontal* pair of opposite edges, pointing right (u grows), and
    P4->P3 is the other edge of that pair, in the same direction; P1-P2-P3-P4 goes round the face
    (clockwise on screen). P1-P2 is the upper edge of the pair. So P1 is the top-left corner, P2 the
    top-right, P3 the bottom-right, P4 the bottom-left, and |slope(P1->P2)| <= 1 for a face seen
    fronto-parallel (perspective can tilt one edge of the pair slightly past 45 deg). The order
    must flip where the pair's mean direction crosses +-45 deg in the image: there P1 moves to the
    neighbouring corner (a rectangle's symmetry leaves no continuous choice).
    """
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    return c[corner_order(c)]


def _fold_deg(m: np.ndarray) -> float:
    """Angle of direction ``m`` from the image horizontal, folded into [0, 90] degrees."""
    a = abs(float(np.degrees(np.arctan2(m[1], m[0]))))
    return min(a, 180.0 - a)


def corner_order(corners: np.ndarray) -> np.ndarray:
    """The permutation (4,) of :func:`order_corners`: ``corners[corner_order(corners)]`` is P1..P4.

    Used to restore the canonical order after an augmentation (a flip mirrors it)."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    centre = c.mean(axis=0)
    idx = np.argsort(np.arctan2(c[:, 1] - centre[1], c[:, 0] - centre[0]), kind="stable")  # round the polygon
    # The two pairs of opposite edges, each as (edge a->b, edge d->c) running the same way.
    pairs = [((idx[0], idx[1]), (idx[3], idx[2])), ((idx[1], idx[2]), (idx[0], idx[3]))]
    dirs = [(c[e[1]] - c[e[0]]) + (c[f[1]] - c[f[0]]) for e, f in pairs]
    folds = [_fold_deg(d) for d in dirs]
    if abs(folds[0] - folds[1]) <= 1e-9:  # exactly 45 deg: the pair that runs down-right wins
        k = 0 if dirs[0][0] * dirs[0][1] >= 0 else 1
    else:
        k = int(np.argmin(folds))
    (e, f), d = pairs[k], dirs[k]
    d = d / max(np.linalg.norm(d), 1e-12)
    if d[0] < 0:
        d = -d
    n = np.array([-d[1], d[0]])  # points down the image for a rightward d
    first, other = (e, f) if float((c[e[0]] + c[e[1]]) @ n) <= float((c[f[0]] + c[f[1]]) @ n) else (f, e)
    i1, i2 = first if float((c[first[1]] - c[first[0]]) @ d) > 0 else first[::-1]
    i4, i3 = other if float((c[other[1]] - c[other[0]]) @ d) > 0 else other[::-1]
    return np.array([i1, i2, i3, i4])


def slope(p_from: np.ndarray, p_to: np.ndarray) -> float:
    """Image slope dv/du of the segment ``p_from -> p_to`` (seed 000 eqs. 9-10); +-inf if vertical."""
    du, dv = float(p_to[0] - p_from[0]), float(p_to[1] - p_from[1])
    if du == 0.0:
        return float("inf") if dv >= 0 else float("-inf")
    return dv / du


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


def grasp_x_axis(keypoints_uv: np.ndarray, K: np.ndarray, plane: Plane | None) -> np.ndarray | None:
    """The grasp frame's x axis (camera frame): the direction P1->P2 on the face plane
    (datasets/README.md, "Grasp frame"). The one rule for synthetic and imported data.

    P1 and P2 (rows 0 and 1 of ``keypoints_uv``, ordered by :func:`order_corners`) are lifted onto
    ``plane`` (ray-plane intersection); None without a plane or when a ray misses it.
    """
    if plane is None:
        return None
    p = camera.intersect_plane(np.asarray(keypoints_uv, dtype=np.float64)[:2], K, plane)
    if not np.isfinite(p).all():
        return None
    d = p[1] - p[0]
    n = np.linalg.norm(d)
    return d / n if n > 1e-12 else None


def grasp_from_face(point_px: tuple[float, float], depth_m: np.ndarray | None, K: np.ndarray,
                    normal_cam: np.ndarray | None, x_axis_cam: np.ndarray | None) -> Grasp:
    """Build the grasp record. 3-D fields are None where depth or the normal is missing.

    ``point_cam`` back-projects the grasp pixel from ``depth_m`` (metres, 0 = no reading); the frame
    has z = -normal and x = ``x_axis_cam`` (:func:`grasp_x_axis`) made orthogonal to it.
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
        euler = geometry.euler_deg(geometry.grasp_rotation(n, x_axis_cam))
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

    How the fields are used:

    * ``complete``: the complete face's pixels inside the image. ``complete_area_px``: its pixel
      count over the whole image plane, the part outside the image included (None = the face lies
      inside the image: the count of ``complete``). ``extent_unknown``: the source cannot know the
      complete face (an import whose face touches the image border): the occlusion degree is then
      None and the parcel is not pickable.
    * ``normal_cam``: the outward face normal (grasp normal, Euler angles, face tilt).
    * ``plane``: the face plane (``parceldata.geometry.Plane``, camera frame; synth passes the exact
      one, imports the RANSAC fit). P1 and P2 are lifted onto it for the grasp x axis
      (:func:`grasp_x_axis`); it gives the cup depth and the grasp point wherever the fields below
      do not.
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
    cup_depth_m: float | None = None
    depth_m: np.ndarray | None = None
    complete_area_px: int | None = None
    extent_unknown: bool = False


@dataclass(frozen=True)
class FaceLabels:
    """The labels :func:`face_labels` derives for one parcel."""

    occlusion_degree: float | None  # None when the complete face's extent is unknown
    complete_area_px: int | None  # the complete face's pixels, off-image part included; None: unknown
    keypoints: tuple[Keypoint, Keypoint, Keypoint, Keypoint]
    sorting_position_px: tuple[float, float]  # where P1-P3 and P2-P4 cross
    grasp: Grasp | None  # None when no part of the face is visible
    pickable: bool


def face_labels(face: FaceGeometry, K: np.ndarray, T_world_cam: np.ndarray | None, rule: PickRule) -> FaceLabels:
    """A parcel's labels from its sorting face (datasets/README.md, "Label rules").

    Occlusion degree = visible face pixels / the complete face's pixels, off-image part included;
    keypoints = the picking rectangle's corners in the P1..P4 order of :func:`order_corners`, with
    COCO visibility; sorting position = the diagonals' crossing; the cup goes there when it fits,
    else to the visible pixel farthest from the face border; the grasp frame has z against the
    outward normal and x along P1->P2 on the face plane (:func:`grasp_x_axis`); pickable by
    :func:`is_pickable`, never when the complete face's extent is unknown. ``K`` 3x3;
    ``T_world_cam`` 4x4, or None (the tilt is then measured from the camera's -z axis).
    """
    K = np.asarray(K, dtype=np.float64)
    if face.extent_unknown:
        occ, area = None, None
    else:
        area = int(face.complete.sum()) if face.complete_area_px is None else int(face.complete_area_px)
        occ = occlusion_degree(face.visible, face.complete, area)
    kp_uv = order_corners(face.picking_rect_px)
    keypoints = keypoints_from_px(kp_uv, face.visible)
    preferred = diagonal_intersection(kp_uv)
    grasp, pickable = None, False
    if face.visible.any():
        depth = _cup_depth_m(face, preferred, K)
        radius = 1.0 if depth is None else cup_radius_px(K, depth, rule.cup_diameter_m)
        (u, v), clearance = choose_grasp_pixel(face.visible, preferred, radius)
        grasp = grasp_from_face((u, v), face.depth_m, K, face.normal_cam, grasp_x_axis(kp_uv, K, face.plane))
        if face.depth_m is None and face.plane is not None:
            pc = camera.intersect_plane(np.array([[u, v]]), K, face.plane)[0]
            if np.isfinite(pc).all():
                grasp = dataclasses.replace(grasp, point_cam=tuple(float(x) for x in pc))
        tilt = face_tilt_deg(face.normal_cam, T_world_cam) if face.normal_cam is not None else None
        pickable = occ is not None and is_pickable(rule, occ, clearance, radius, tilt)
    return FaceLabels(occlusion_degree=occ, complete_area_px=area, keypoints=keypoints,  # type: ignore[arg-type]
                      sorting_position_px=(float(preferred[0]), float(preferred[1])),
                      grasp=grasp, pickable=bool(pickable))


def _cup_depth_m(face: FaceGeometry, preferred_uv: np.ndarray, K: np.ndarray) -> float | None:
    if face.cup_depth_m is not None:
        return float(face.cup_depth_m)
    if face.plane is None:
        return None
    p = camera.intersect_plane(np.asarray(preferred_uv, dtype=np.float64)[None], K, face.plane)[0]
    return float(p[2]) if np.isfinite(p).all() else float(face.plane.centroid[2])


def plane_through(point_cam: np.ndarray, normal_cam: np.ndarray) -> Plane:
    """The exact plane through a camera-frame point with an (outward) normal, as a ``Plane``."""
    n = np.asarray(normal_cam, dtype=np.float64)
    n = n / np.linalg.norm(n)
    c = np.asarray(point_cam, dtype=np.float64)
    return Plane(normal=n, offset=float(-n @ c), centroid=c, inliers=np.ones(1, dtype=bool))
