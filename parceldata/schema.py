"""The ParcelData on-disk format, version 2 (labels v2), as frozen dataclasses.

``datasets/README.md`` is the written spec; this module is its executable form. Every record
converts with :func:`parceldata.records.to_dict` / :func:`parceldata.records.from_dict`, which refuse
missing and unknown fields. A field that could not be derived (anything 3-D without depth, say) is
``None`` in memory and ``null`` on disk: absent, never invented.

Units: metres and radians, except fields whose names say ``_mm`` or ``_deg``. Frames: world z-up;
camera OpenCV (x right, y down, z forward); poses are 4x4 ``T_parent_child``. Pixel points are
OpenCV (u, v) = (column, row) with pixel (r, c) centred at (c, r); COCO boxes measure pixel edges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

FORMAT_NAME = "parceldata"
FORMAT_VERSION = 2
"""Version 2 (labels v2, issue 9): ``sorting_position_px``, ``sorting_face.complete_area_px``, the
grasp frame's x along P1->P2, the bounded keypoint order, faces cut by the image border."""


def version_error(version: object) -> str | None:
    """Why a record of ``format_version`` ``version`` cannot be read (None when it can).

    Version 1 datasets carry labels made under other rules (keypoint order, grasp frame, occlusion of
    faces cut by the image border) and lack fields version 2 requires, so they are refused with how
    to make them again rather than read half right.
    """
    if version == FORMAT_VERSION:
        return None
    if version == 1:
        return ("format version 1 (labels v1) is no longer read: regenerate the dataset with "
                "`parceldata generate --out DIR --scenes N ...` or re-import it with `parceldata import ...` "
                f"(labels v{FORMAT_VERSION}); see datasets/README.md, \"Format versions\"")
    return f"format_version {version!r} is not supported (this code reads {FORMAT_VERSION})"

CATEGORIES: tuple[str, ...] = ("box", "pouch", "envelope", "bubble_mailer")
"""Category names; COCO ids are their 1-based positions."""

KEYPOINT_NAMES: tuple[str, ...] = ("p1", "p2", "p3", "p4")
KEYPOINT_SKELETON: tuple[tuple[int, int], ...] = ((1, 2), (2, 3), (3, 4), (4, 1))

REGION_BACKGROUND, REGION_PICKABLE, REGION_UNPICKABLE = 0, 1, 2
REGION_NAMES: tuple[str, ...] = ("background", "pickable", "unpickable")

SPLITS: tuple[str, ...] = ("train", "val", "test")

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Mat = tuple[tuple[float, ...], ...]


def _shape_error(name: str, m: Mat, rows: int, cols: int) -> str | None:
    if len(m) != rows or any(len(r) != cols for r in m):
        return f"'{name}' must be {rows}x{cols}"
    return None


def _unit_error(name: str, v: Vec3 | None, tol: float = 1e-3) -> str | None:
    if v is None:
        return None
    n = math.sqrt(sum(x * x for x in v))
    if abs(n - 1.0) > tol:
        return f"'{name}' must be a unit vector (norm {n:.4f})"
    return None


@dataclass(frozen=True)
class Rle:
    """A COCO run-length-encoded mask, as pycocotools writes it (``counts`` as an ASCII string)."""

    size: tuple[int, int]  # (height, width)
    counts: str


@dataclass(frozen=True)
class Category:
    id: int
    name: str
    supercategory: str = "parcel"


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics and pose of the camera that took a scene."""

    K: Mat  # 3x3, pixels; OpenCV convention
    width: int
    height: int
    T_world_cam: Mat | None  # 4x4, metres; None when the import gave no extrinsics
    depth_scale: float = 0.001  # metres per depth-PNG unit (1 mm)
    model: str = "custom"

    def _check(self) -> str | None:
        err = _shape_error("K", self.K, 3, 3)
        if err is None and self.T_world_cam is not None:
            err = _shape_error("T_world_cam", self.T_world_cam, 4, 4)
        if err is None and (self.width <= 0 or self.height <= 0):
            err = "width and height must be positive"
        if err is None and self.depth_scale <= 0:
            err = "'depth_scale' must be positive"
        return err


@dataclass(frozen=True)
class Lighting:
    """The renderer's light: a directional light with ambient, diffuse and specular terms."""

    level: str  # "dim", "normal", "bright" or "real"
    direction_world: Vec3 | None = None  # unit vector from the scene towards the light
    color: Vec3 | None = None  # RGB in [0, 1]
    ambient: float | None = None
    diffuse: float | None = None
    specular: float | None = None


@dataclass(frozen=True)
class Conditions:
    layout: str  # "bin", "pile", "pallet" or "real"
    suite: str = "default"  # named condition suite: default, dim, bright, occlusion50, tilt45, import
    camera_tilt_deg: float | None = None  # angle between the optical axis and world -z
    lighting: Lighting | None = None


@dataclass(frozen=True)
class SceneFiles:
    """Paths relative to the scene folder."""

    rgb: str
    depth: str | None  # sensor-like depth, uint16 mm; None when the capture had no depth
    depth_clean: str | None  # noise-free depth (synthetic only)
    instances: str
    regions: str


@dataclass(frozen=True)
class SimInfo:
    """How the simulator produced a scene (synthetic scenes only)."""

    attempts: int  # 1 + the number of deterministic resamples
    settle_steps: int
    rejected: tuple[str, ...] = ()  # why earlier attempts were rejected


@dataclass(frozen=True)
class SortingFace:
    """The face the suction cup picks from: visible part and complete (amodal) extent."""

    visible: Rle
    complete: Rle | None  # the complete face's pixels inside the image
    complete_area_px: int | None  # the complete face's pixel count incl. any part outside the image; None: unknown
    normal_cam: Vec3 | None = None  # outward unit normal, camera frame
    normal_world: Vec3 | None = None  # outward unit normal, world frame
    source: str = "simulation"  # simulation | annotated | ransac_rect | mask_rect

    def _check(self) -> str | None:
        if self.complete_area_px is not None and self.complete_area_px < 0:
            return "'complete_area_px' must be >= 0"
        return _unit_error("normal_cam", self.normal_cam) or _unit_error("normal_world", self.normal_world)


@dataclass(frozen=True)
class Keypoint:
    u: float
    v: float
    visibility: int  # COCO: 0 not labelled, 1 labelled but occluded, 2 visible

    def _check(self) -> str | None:
        if self.visibility not in (0, 1, 2):
            return "'visibility' must be 0, 1 or 2"
        return None


@dataclass(frozen=True)
class Grasp:
    """Suction grasp: the cup approaches along ``-normal_cam`` to ``point_cam``."""

    point_px: Vec2  # (u, v)
    point_cam: Vec3 | None  # metres, camera frame
    normal_cam: Vec3 | None  # outward unit normal of the face at the grasp
    euler_deg: Vec3 | None  # (alpha, beta, theta): extrinsic x-y-z Euler angles of R_cam_grasp

    def _check(self) -> str | None:
        return _unit_error("normal_cam", self.normal_cam)


@dataclass(frozen=True)
class Disturbance:
    """How far the other parcels moved when this one was lifted in simulation."""

    max_translation_mm: float
    max_rotation_deg: float


@dataclass(frozen=True)
class Parcel:
    instance_id: int  # >= 1; the value of this parcel's pixels in instances.png
    category: str
    bbox: tuple[float, float, float, float]  # COCO [x, y, w, h] tight on the visible mask, pixel edges
    area: int  # visible pixels
    visible_mask: Rle
    amodal_mask: Rle | None
    sorting_face: SortingFace | None
    occlusion_degree: float | None  # visible face pixels / complete face pixels incl. off-image (seed 001, 2.3)
    pickable: bool
    keypoints: tuple[Keypoint, Keypoint, Keypoint, Keypoint] | None
    sorting_position_px: Vec2 | None  # (u, v) where the diagonals P1-P3 and P2-P4 cross (seed 000, 2.3)
    grasp: Grasp | None
    size_m: Vec3 | None = None
    pose_world: Mat | None = None  # 4x4 T_world_parcel
    support: tuple[int, ...] | None = None  # instance ids this parcel rests on (0 = the ground/bin)
    disturbance_if_removed: Disturbance | None = None
    safe_to_pick: bool | None = None

    def _check(self) -> str | None:
        if self.instance_id < 1 or self.instance_id > 65535:
            return "'instance_id' must be in 1..65535"
        if self.category not in CATEGORIES:
            return f"'category' is {self.category!r}; known: {', '.join(CATEGORIES)}"
        if self.pose_world is not None:
            err = _shape_error("pose_world", self.pose_world, 4, 4)
            if err:
                return err
        if self.occlusion_degree is not None and not 0.0 <= self.occlusion_degree <= 1.0:
            return "'occlusion_degree' must lie in [0, 1]"
        if self.area < 0:
            return "'area' must be >= 0"
        return None


@dataclass(frozen=True)
class SceneSource:
    """Where an imported scene came from (``null`` for generated scenes)."""

    importer: str  # labelme | voc | coco | masks
    files: tuple[str, ...]  # the source files read, as the import was given them
    content_hash: str  # "sha256:<hex>" over the contents of ``files`` (and, for COCO, this image's entries)
    instances: dict[str, int] = field(default_factory=dict)  # annotation (mask file, shape, ...) -> instance_id
    dropped: dict[str, str] = field(default_factory=dict)  # annotation -> why it gave no parcel


@dataclass(frozen=True)
class Scene:
    format_version: int
    scene_id: str
    split: str
    seed: int | None
    files: SceneFiles
    camera: Camera
    conditions: Conditions
    parcels: tuple[Parcel, ...]
    pick_order: tuple[int, ...] | None = None  # instance ids, a physics-checked removal order
    sim: SimInfo | None = None
    source: SceneSource | None = None  # imported scenes: the source files, their content hash, instance ids

    def _check(self) -> str | None:
        err = version_error(self.format_version)
        if err:
            return err
        ids = [p.instance_id for p in self.parcels]
        if len(set(ids)) != len(ids):
            return "parcel instance_ids are not unique"
        return None


@dataclass(frozen=True)
class Counts:
    scenes: int
    parcels: int
    per_category: dict[str, int]
    resamples: int = 0


@dataclass(frozen=True)
class Source:
    kind: str  # synth | import | merge | split
    config: dict[str, Any]
    config_hash: str  # sha256 of the canonical JSON of ``config``


@dataclass(frozen=True)
class Manifest:
    format: str
    format_version: int
    name: str
    categories: tuple[Category, ...]
    splits: dict[str, list[str]]
    counts: Counts
    source: Source
    code_version: str
    absent_fields: tuple[str, ...] = field(default=())  # parcel fields that are null throughout

    def _check(self) -> str | None:
        if self.format != FORMAT_NAME:
            return f"'format' is {self.format!r}, expected {FORMAT_NAME!r}"
        return version_error(self.format_version)


def default_categories() -> tuple[Category, ...]:
    return tuple(Category(id=i + 1, name=n) for i, n in enumerate(CATEGORIES))


def category_id(name: str) -> int:
    return CATEGORIES.index(name) + 1
