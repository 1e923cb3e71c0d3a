"""One annotated image to import (:class:`Capture`), the files it is read from, and the capture ->
scene step: the parcels are painted into one instance map and their labels derived
(:mod:`parceldata.derive`)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from parceldata import camera, io, labels, masks
from parceldata.derive import DeriveConfig, Instance, derive_scene
from parceldata.errors import AnnotationError, ParcelDataError
from parceldata.schema import (
    FORMAT_VERSION,
    Camera,
    Conditions,
    Lighting,
    Parcel,
    Scene,
    SceneFiles,
    SceneSource,
)

MIN_CAMERA_RANGE_M = io.MIN_CAMERA_RANGE_MM / 1000.0
"""No RGB-D camera of this field reads nearer than this (Kinect v1/v2 0.5 m, RealSense D435 about
0.3 m, Zivid and Photoneo 0.3 m and more): imported depth whose median lies below it is in the wrong
unit."""


@dataclass(frozen=True)
class Annotated:
    """One annotated parcel before painting: masks in image size."""

    category: str
    mask: np.ndarray  # (H, W) bool, the annotated outline (visible part)
    face_polygon: np.ndarray | None = None  # (N, 2) pixel (u, v), the complete sorting face
    amodal: np.ndarray | None = None  # (H, W) bool
    face_mask: np.ndarray | None = None  # (H, W) bool, the complete sorting face as a mask
    instance_id: int | None = None  # the id the annotation gave (Labelme group_id, COCO instance_id)
    source_key: str | None = None  # names the annotation in its file (mask file, "shapes[3]", ...)
    keypoints: np.ndarray | None = None  # (4, 2) pixel (u, v) P1..P4 as annotated, NaN where not given


@dataclass
class Capture:
    """One image to import. ``parcels`` are painted in order: a later one covers an earlier one."""

    scene_id: str
    source_file: str
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_mm: np.ndarray | None = None  # (H, W) uint16 mm, 0 = no reading
    K: np.ndarray | None = None
    T_world_cam: np.ndarray | None = None
    parcels: list[Annotated] = field(default_factory=list)
    source_files: list[Path] = field(default_factory=list)  # every file read; their contents are hashed
    source_extra: bytes = b""  # hashed with them: the part of a shared file that is this capture's (COCO)
    dropped: dict[str, str] = field(default_factory=dict)  # annotations refused before painting, with why
    split: str | None = None  # the split the annotation asks for (Labelme flags); None: the import's


content_hash = io.content_hash


def order_by_depth(parcels: list[Annotated], depth_mm: np.ndarray | None) -> list[Annotated]:
    """Paint order for overlapping annotations (boxes, say): the farther parcel first, so the nearer one
    (on top of a stack seen from above) keeps the shared pixels. Parcels without a depth reading (or
    all, without depth) go first, the larger before the smaller."""
    def key(a: Annotated) -> tuple[int, float]:
        if depth_mm is not None:
            d = depth_mm[a.mask & (depth_mm > 0)]
            if d.size:
                return (1, -float(np.median(d)))
        return (0, -float(a.mask.sum()))
    return sorted(parcels, key=key)


def build_scene(cap: Capture, rng: np.random.Generator, cfg: DeriveConfig, split: str, *,
                importer: str = "import", content: str | None = None) -> tuple[Scene, io.SceneArrays]:
    """Paint the capture's parcels into an instance map, derive the labels and make the scene."""
    h, w = cap.rgb.shape[:2]
    ids = np.zeros((h, w), np.uint16)
    if len(cap.parcels) > 65535:
        raise AnnotationError("more than 65535 parcels in one image", file=cap.source_file)
    for k, a in enumerate(cap.parcels, start=1):
        if a.mask.shape != (h, w):
            raise AnnotationError(f"mask is {a.mask.shape[1]}x{a.mask.shape[0]}, image is {w}x{h}",
                                  file=cap.source_file, field=f"parcel {k}")
        ids[a.mask] = k
    instances = []
    for k, a in enumerate(cap.parcels, start=1):
        vis = ids == k
        if vis.any():
            instances.append(Instance(instance_id=k, category=a.category, visible=vis, amodal=a.amodal,
                                      face_polygon=a.face_polygon, face_mask=a.face_mask))
    K = cap.K if cap.K is not None else nominal_K(w, h)
    depth_m = None if cap.depth_mm is None else camera.depth_png_to_metres(cap.depth_mm, 0.001).astype(np.float64)
    parcels, regions = derive_scene(instances, (h, w), depth_m, K, cap.T_world_cam, rng, cfg)
    # Instance ids: the annotation's own when every parcel has a distinct one in 1..65535, else
    # renumbered 1..n in paint order of the parcels that kept pixels.
    given = [cap.parcels[p.instance_id - 1].instance_id for p in parcels]
    keep = all(g is not None and 1 <= g <= 65535 for g in given) and len(set(given)) == len(given)
    remap = np.zeros(len(cap.parcels) + 1, np.uint16)
    final: list[Parcel] = []
    instance_of: dict[str, int] = {}
    for new, (p, g) in enumerate(zip(parcels, given), start=1):
        nid = int(g) if keep else new
        remap[p.instance_id] = nid
        a = cap.parcels[p.instance_id - 1]
        instance_of[_key(a, p.instance_id)] = nid
        if a.keypoints is not None:
            p = annotated_keypoints(p, a.keypoints)
        final.append(_replace_id(p, nid))
    final.sort(key=lambda p: p.instance_id)
    painted = {i.instance_id for i in instances}
    derived = {p.instance_id for p in parcels}
    dropped = dict(cap.dropped)
    for k, a in enumerate(cap.parcels, start=1):
        if k not in painted:
            dropped[_key(a, k)] = "no visible pixel left: later annotations cover all of it"
        elif k not in derived:
            dropped[_key(a, k)] = "no parcel could be derived from it"
    ids = remap[ids]
    source = SceneSource(importer=importer, files=tuple(str(f) for f in cap.source_files),
                         content_hash=content or content_hash(cap.source_files, cap.source_extra),
                         instances=instance_of, dropped=dropped)
    cam = Camera(K=_tup(K), width=w, height=h, T_world_cam=None if cap.T_world_cam is None else _tup(cap.T_world_cam),
                 depth_scale=0.001, model="custom" if cap.K is not None else "nominal")
    files = SceneFiles(rgb="rgb.png", depth="depth.png" if cap.depth_mm is not None else None, depth_clean=None,
                       instances="instances.png", regions="regions.png")
    tilt = None
    if cap.T_world_cam is not None:
        z_world = camera.rotate(cap.T_world_cam, np.array([0.0, 0.0, 1.0]))[0]
        tilt = float(np.degrees(np.arccos(np.clip(-z_world[2], -1.0, 1.0))))
    scene = Scene(format_version=FORMAT_VERSION, scene_id=cap.scene_id, split=split, seed=None, files=files,
                  camera=cam, conditions=Conditions(layout="real", suite="import", camera_tilt_deg=tilt,
                                                    lighting=Lighting(level="real")),
                  parcels=tuple(final), source=source)
    arrays = io.SceneArrays(rgb=cap.rgb, depth=cap.depth_mm, depth_clean=None, instances=ids, regions=regions)
    return scene, arrays


def _replace_id(p: Parcel, new: int) -> Parcel:
    return replace(p, instance_id=new)


def _key(a: Annotated, k: int) -> str:
    return a.source_key if a.source_key is not None else f"annotation {k}"


def annotated_keypoints(p: Parcel, points: np.ndarray) -> Parcel:
    """The parcel with its keypoints taken from an annotation (4, 2), NaN rows where a point was not
    annotated. With all four given they replace the derived ones; with fewer, the given points replace
    the derived points of the same name (and without derived keypoints the parcel keeps none). The
    result is put in the P1..P4 order of :func:`parceldata.labels.order_corners` and gets COCO
    visibilities against the visible sorting face; the sorting position becomes the annotated
    diagonals' crossing. The grasp, face and pickable flag stay derived."""
    pts = np.asarray(points, dtype=np.float64).reshape(4, 2).copy()
    given = ~np.isnan(pts).any(axis=1)
    if not given.all():
        if p.keypoints is None:
            return p
        derived = np.array([[k.u, k.v] for k in p.keypoints])
        pts[~given] = derived[~given]
    face = p.sorting_face.visible if p.sorting_face is not None else p.visible_mask
    ordered = labels.order_corners(pts)
    crossing = labels.diagonal_intersection(ordered)  # the sorting position follows the annotated keypoints
    return replace(p, keypoints=labels.keypoints_from_px(ordered, masks.decode(face)),
                   sorting_position_px=(float(crossing[0]), float(crossing[1])))


def _tup(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(m))


def load_rgb(path: Path, *, file: str | Path, field: str) -> np.ndarray:
    try:
        return io.read_image(path, field=field, kind="rgb")
    except ParcelDataError as e:
        raise AnnotationError(f"{path}: {e.reason}", file=file, field=field, hint=e.hint) from None


def load_depth(path: Path, depth_scale: float, shape: tuple[int, int]) -> np.ndarray:
    """A uint16 depth PNG in units of ``depth_scale`` metres -> (H, W) uint16 millimetres, 0 kept.

    The one depth reader of every importer. Depth whose valid median lies nearer than any depth
    camera reads (:data:`MIN_CAMERA_RANGE_M`) is refused, with the ``--depth-scale`` that would fit."""
    try:
        raw = io.read_image(path, field="depth", kind="depth", shape=shape)
    except ParcelDataError as e:
        raise AnnotationError(e.reason, file=path, field="depth", hint=e.hint) from None
    check_depth_range(raw, depth_scale, path=path)
    mm = raw if abs(depth_scale - 0.001) < 1e-12 else camera.metres_to_depth_png(
        camera.depth_png_to_metres(raw, depth_scale), 0.001)
    try:
        io.check_depth_units(mm, path=path)
    except ParcelDataError as e:
        raise AnnotationError(e.reason, file=path, field="depth",
                              hint=f"this depth was read with --depth-scale {depth_scale}; {e.hint}") from None
    return mm


def suggest_depth_scale(median_units: float) -> float | None:
    """The first of 0.0001, 0.001, 0.01, 0.1, 1 (metres per unit) that puts ``median_units`` between
    :data:`MIN_CAMERA_RANGE_M` and 20 m, or None."""
    for s in (0.0001, 0.001, 0.01, 0.1, 1.0):
        if MIN_CAMERA_RANGE_M <= median_units * s <= 20.0:
            return s
    return None


def check_depth_range(raw: np.ndarray, depth_scale: float, *, path: str | Path) -> None:
    """Refuse a depth PNG whose valid median, read at ``depth_scale`` metres per unit, lies nearer
    than :data:`MIN_CAMERA_RANGE_M` (centimetres read as millimetres, say)."""
    valid = raw[raw > 0]
    if not valid.size:
        return  # io.check_depth_units names that case
    med = float(np.median(valid))
    if med * depth_scale >= MIN_CAMERA_RANGE_M:
        return
    fit = suggest_depth_scale(med)
    unit = {0.0001: "tenths of a millimetre", 0.001: "millimetres", 0.01: "centimetres", 0.1: "decimetres",
            1.0: "metres"}
    hint = (f"if the PNG holds {unit[fit]}, pass --depth-scale {fit:g} (the median is then {med * fit:.2f} m)"
            if fit is not None else "check how the depth was exported")
    raise AnnotationError(
        f"depth median is {med:.0f} units x {depth_scale:g} m = {med * depth_scale:.3f} m, nearer than any depth "
        f"camera reads ({MIN_CAMERA_RANGE_M:g} m): the depth is not in units of {depth_scale:g} m",
        file=path, field="depth", hint=hint)


def load_capture_depth(depth_file: Path | None, K: np.ndarray | None, K_size: tuple[int, int] | None,
                       depth_scale: float, shape: tuple[int, int], *, file: str | Path,
                       field: str | None = None) -> np.ndarray | None:
    """A capture's depth (or None), refusing depth without intrinsics and intrinsics of another size."""
    h, w = shape
    depth = None
    if depth_file is not None:
        if K is None:
            raise AnnotationError(f"found depth {depth_file} but no camera intrinsics", file=file,
                                  hint="pass --intrinsics K.json ({width, height, fx, fy, cx, cy})")
        depth = load_depth(depth_file, depth_scale, (h, w))
    if K is not None and K_size is not None and K_size != (w, h):
        raise AnnotationError(f"intrinsics are for {K_size[0]}x{K_size[1]} but the image is {w}x{h}", file=file,
                              field=field)
    return depth


def find_depth(image: Path, depth_dir: Path | None) -> Path | None:
    """The depth PNG that goes with ``image``: ``DEPTH_DIR/<stem>.png``, else ``<dir>/depth/<stem>.png``,
    else ``<dir>/<stem>_depth.png``, else none."""
    cands = []
    if depth_dir is not None:
        cands.append(depth_dir / f"{image.stem}.png")
    cands += [image.parent / "depth" / f"{image.stem}.png", image.parent / f"{image.stem}_depth.png"]
    for c in cands:
        if c.is_file():
            return c
    return None


def nominal_K(width: int, height: int) -> np.ndarray:
    """Placeholder intrinsics for imports without a calibration: f = max(W, H), centred.

    No 3-D field is ever derived from it (there is no depth without ``--intrinsics``); the camera
    is marked ``model = "nominal"`` so that readers can tell.
    """
    f = float(max(width, height))
    return camera.intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def scene_id_of(stem: str, taken: set[str]) -> str:
    """A safe, unique scene id from a file stem."""
    base = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("._-")[:100] or "scene"
    if not base[0].isalnum():
        base = "s" + base
    sid, k = base, 1
    while sid in taken:
        k += 1
        sid = f"{base}_{k}"
    taken.add(sid)
    return sid
