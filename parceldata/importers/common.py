"""What every importer shares: safe paths, strict field access, camera/depth loading, the capture ->
scene step (label derivation) and the dataset writer.

An importer turns each annotated image into a :class:`Capture` (RGB, optional depth and camera,
and a list of annotated parcels in paint order) and hands it to :class:`ImportWriter`, which
derives the labels (:mod:`parceldata.derive`), writes the scene atomically and finally the manifest.
Every failure caused by the input raises :class:`AnnotationError` naming the file and the field.
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from parceldata import __version__, camera, io, records
from parceldata.derive import DeriveConfig, Instance, derive_scene
from parceldata.errors import AnnotationError, ParcelDataError
from parceldata.schema import (
    CATEGORIES,
    FORMAT_NAME,
    FORMAT_VERSION,
    SPLITS,
    Camera,
    Conditions,
    Counts,
    Lighting,
    Manifest,
    Parcel,
    Scene,
    SceneFiles,
    Source,
    default_categories,
)

# ------------------------------------------------------------------------------- safe paths ----


def resolve_inside(root: str | Path, base: str | Path, rel: Any, *, file: str | Path, field: str) -> Path:
    """``base / rel`` resolved (symlinks followed), refused unless it lies inside ``root``.

    ``rel`` comes from an annotation file: absolute paths, drive letters and ``..`` that escape
    ``root`` are refused; Windows separators (Labelme on Windows writes them) are accepted.
    """
    if not isinstance(rel, str) or not rel.strip():
        raise AnnotationError(f"expected a relative file path, got {rel!r:.60}", file=file, field=field)
    if "\x00" in rel:
        raise AnnotationError("path contains a NUL byte", file=file, field=field)
    norm = rel.replace("\\", "/")
    if norm.startswith("/") or os.path.isabs(norm) or re.match(r"^[A-Za-z]:", norm):
        raise AnnotationError(f"absolute path {rel!r} refused: paths must be relative to the source folder",
                              file=file, field=field)
    root_r = Path(root).resolve()
    p = (Path(base) / norm).resolve()
    if p != root_r and root_r not in p.parents:
        raise AnnotationError(f"path {rel!r} escapes the source folder {root_r}", file=file, field=field,
                              hint="annotation paths must stay inside the folder being imported")
    return p


# ------------------------------------------------------------------------ strict field access ---

def need(obj: Any, key: str, types: type | tuple[type, ...], *, file: str | Path, field: str) -> Any:
    """``obj[key]`` checked to be of ``types`` (bool is never accepted as a number)."""
    if not isinstance(obj, dict):
        raise AnnotationError(f"expected an object, got {type(obj).__name__}", file=file, field=field.rsplit(".", 1)[0])
    if key not in obj:
        raise AnnotationError("is missing", file=file, field=field)
    return check_type(obj[key], types, file=file, field=field)


def check_type(value: Any, types: type | tuple[type, ...], *, file: str | Path, field: str) -> Any:
    types = types if isinstance(types, tuple) else (types,)
    numeric = any(t in (int, float) for t in types) and bool not in types
    if (numeric and isinstance(value, bool)) or not isinstance(value, types):
        names = "/".join(t.__name__ for t in types)
        raise AnnotationError(f"expected {names}, got {value!r:.60}", file=file, field=field)
    if isinstance(value, float) and not np.isfinite(value):
        raise AnnotationError(f"expected a finite number, got {value!r}", file=file, field=field)
    return value


def points_array(value: Any, *, file: str | Path, field: str, min_points: int = 1) -> np.ndarray:
    """A list of [x, y] pairs -> (N, 2) float64, refusing malformed input."""
    if not isinstance(value, list):
        raise AnnotationError(f"expected a list of [x, y] points, got {type(value).__name__}", file=file, field=field)
    out = []
    for i, pt in enumerate(value):
        if not isinstance(pt, (list, tuple)) or len(pt) != 2:
            raise AnnotationError(f"point {i} must be [x, y], got {pt!r:.60}", file=file, field=f"{field}[{i}]")
        for j in (0, 1):
            check_type(pt[j], (int, float), file=file, field=f"{field}[{i}][{j}]")
        out.append((float(pt[0]), float(pt[1])))
    if len(out) < min_points:
        raise AnnotationError(f"a polygon needs at least {min_points} points, got {len(out)}", file=file,
                              field=field, hint="delete the shape or redraw it with 3 or more points")
    arr = np.asarray(out, dtype=np.float64).reshape(-1, 2)
    if np.abs(arr).max(initial=0.0) > 1e6:
        raise AnnotationError("point coordinates are implausibly large (> 1e6 px)", file=file, field=field)
    return arr


# ------------------------------------------------------------------------------ categories ----

def parse_label_map(text: str | None) -> dict[str, str]:
    """``"carton=box,bag=pouch"`` -> {"carton": "box", "bag": "pouch"} (keys lower-cased)."""
    out: dict[str, str] = {}
    if not text:
        return out
    for item in text.split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise ParcelDataError(f"--label-map item {item!r} must be LABEL=CATEGORY", field="--label-map")
        k, v = (s.strip() for s in item.split("=", 1))
        cat = _normal(v)
        if cat not in CATEGORIES:
            raise ParcelDataError(f"--label-map maps {k!r} to {v!r}, not a category ({', '.join(CATEGORIES)})",
                                  field="--label-map")
        out[k.lower()] = cat
    return out


def _normal(label: str) -> str:
    return re.sub(r"[\s\-]+", "_", label.strip().lower())


def category_of(label: Any, label_map: dict[str, str], *, file: str | Path, field: str) -> str:
    if not isinstance(label, str):
        raise AnnotationError(f"expected a label string, got {label!r:.60}", file=file, field=field)
    if label.strip().lower() in label_map:
        return label_map[label.strip().lower()]
    cat = _normal(label)
    if cat in CATEGORIES:
        return cat
    raise AnnotationError(f"label {label!r} is not a parcel category ({', '.join(CATEGORIES)})", file=file,
                          field=field, hint="map it with --label-map LABEL=CATEGORY, e.g. --label-map carton=box")


# -------------------------------------------------------------------------- camera and depth ---

def load_intrinsics(path: str | Path) -> tuple[np.ndarray, int, int]:
    """``{width, height, fx, fy, cx, cy}`` or ``{width, height, K: 3x3}`` JSON -> (K, width, height)."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, dict):
        raise AnnotationError("intrinsics must be a JSON object {width, height, fx, fy, cx, cy}", file=path)
    w = need(data, "width", int, file=path, field="width")
    h = need(data, "height", int, file=path, field="height")
    if w <= 0 or h <= 0:
        raise AnnotationError("width and height must be positive", file=path, field="width")
    if "K" in data:
        K = _matrix(data["K"], 3, 3, file=path, field="K")
    else:
        vals = [float(need(data, k, (int, float), file=path, field=k)) for k in ("fx", "fy", "cx", "cy")]
        K = camera.intrinsics(*vals)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise AnnotationError("focal lengths must be positive", file=path, field="fx")
    return K, w, h


def load_camera_files(intrinsics: str | Path | None, T_world_cam: str | Path | None
                      ) -> tuple[np.ndarray | None, tuple[int, int] | None, np.ndarray | None]:
    """(K, (width, height) of K, T_world_cam) from the optional ``--intrinsics`` and ``--T-world-cam`` files."""
    K = K_size = None
    if intrinsics is not None:
        K, kw, kh = load_intrinsics(intrinsics)
        K_size = (kw, kh)
    T = load_pose(T_world_cam) if T_world_cam is not None else None
    return K, K_size, T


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


def load_pose(path: str | Path) -> np.ndarray:
    """A 4x4 ``T_world_cam`` (metres, OpenCV camera) from ``[[...]]`` or ``{"T_world_cam": [[...]]}``."""
    path = Path(path)
    data = _read_json(path)
    if isinstance(data, dict):
        data = need(data, "T_world_cam", list, file=path, field="T_world_cam")
    T = _matrix(data, 4, 4, file=path, field="T_world_cam")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise AnnotationError("T_world_cam is not a rigid transform (rotation must be orthonormal, "
                              "last row 0 0 0 1)", file=path, field="T_world_cam")
    return T


def _matrix(value: Any, rows: int, cols: int, *, file: str | Path, field: str) -> np.ndarray:
    ok = isinstance(value, list) and len(value) == rows and all(
        isinstance(r, list) and len(r) == cols and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in r) for r in value)
    if not ok:
        raise AnnotationError(f"must be a {rows}x{cols} list of numbers", file=file, field=field)
    return np.asarray(value, dtype=np.float64)


def _read_json(path: Path) -> Any:
    try:
        return io.read_json(path)
    except ParcelDataError as e:
        raise AnnotationError(e.reason, file=path, hint=e.hint) from None


def load_rgb(path: Path, *, file: str | Path, field: str) -> np.ndarray:
    try:
        return io.read_image(path, field=field, kind="rgb")
    except ParcelDataError as e:
        raise AnnotationError(f"{path}: {e.reason}", file=file, field=field, hint=e.hint) from None


def load_depth(path: Path, depth_scale: float, shape: tuple[int, int]) -> np.ndarray:
    """A uint16 depth PNG in units of ``depth_scale`` metres -> (H, W) uint16 millimetres, 0 kept."""
    try:
        raw = io.read_image(path, field="depth", kind="depth", shape=shape)
    except ParcelDataError as e:
        raise AnnotationError(e.reason, file=path, field="depth", hint=e.hint) from None
    mm = raw if abs(depth_scale - 0.001) < 1e-12 else camera.metres_to_depth_png(
        camera.depth_png_to_metres(raw, depth_scale), 0.001)
    try:
        io.check_depth_units(mm, path=path)
    except ParcelDataError as e:
        raise AnnotationError(e.reason, file=path, field="depth",
                              hint=f"this depth was read with --depth-scale {depth_scale}; {e.hint}") from None
    return mm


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


# ------------------------------------------------------------------------------- captures ----

@dataclass(frozen=True)
class Annotated:
    """One annotated parcel before painting: masks in image size."""

    category: str
    mask: np.ndarray  # (H, W) bool, the annotated outline (visible part)
    face_polygon: np.ndarray | None = None  # (N, 2) pixel (u, v), the complete sorting face
    amodal: np.ndarray | None = None  # (H, W) bool
    face_mask: np.ndarray | None = None  # (H, W) bool, the complete sorting face as a mask
    instance_id: int | None = None  # the id the annotation gave (Labelme group_id, COCO instance_id)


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


def build_scene(cap: Capture, rng: np.random.Generator, cfg: DeriveConfig, split: str
                ) -> tuple[Scene, io.SceneArrays]:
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
    for new, (p, g) in enumerate(zip(parcels, given), start=1):
        nid = int(g) if keep else new
        remap[p.instance_id] = nid
        final.append(_replace_id(p, nid))
    final.sort(key=lambda p: p.instance_id)
    ids = remap[ids]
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
                  parcels=tuple(final))
    arrays = io.SceneArrays(rgb=cap.rgb, depth=cap.depth_mm, depth_clean=None, instances=ids, regions=regions)
    return scene, arrays


def _replace_id(p: Parcel, new: int) -> Parcel:
    from dataclasses import replace

    return replace(p, instance_id=new)


def _tup(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(m))


# ---------------------------------------------------------------------------- dataset writer ---

_PARCEL_OPTIONAL = ("amodal_mask", "sorting_face", "occlusion_degree", "keypoints", "grasp", "size_m",
                    "pose_world", "support", "disturbance_if_removed", "safe_to_pick")
_NESTED = {"sorting_face": ("complete", "normal_cam", "normal_world"),
           "grasp": ("point_cam", "normal_cam", "euler_deg")}


def absent_fields(parcels: Iterable[Parcel]) -> tuple[str, ...]:
    """Parcel fields (dotted for nested ones) that are null in every parcel."""
    parcels = list(parcels)
    out = []
    for name in _PARCEL_OPTIONAL:
        values = [getattr(p, name) for p in parcels]
        if all(v is None for v in values):
            out.append(name)
            continue
        for sub in _NESTED.get(name, ()):
            if all(getattr(v, sub) is None for v in values if v is not None):
                out.append(f"{name}.{sub}")
    return tuple(out)


def prepare_out(out: Path, *, append: bool) -> io.Dataset | None:
    """Check the output folder: new or empty (returns None), or an existing dataset when appending."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParcelDataError("output exists and is not a folder", file=out)
    if out.is_dir() and any(out.iterdir()):
        if (out / io.MANIFEST).is_file():
            if append:
                return io.Dataset(out)
            raise ParcelDataError("output folder already holds a dataset", file=out,
                                  hint="pass --append to add scenes to it, or choose a new --out")
        raise ParcelDataError("output folder is not empty and is not a ParcelData dataset", file=out,
                              hint="choose a new or empty --out folder")
    return None


def write_manifest_for(root: Path, *, name: str, kind: str, config: dict[str, Any],
                       splits: dict[str, list[str]]) -> Manifest:
    """Write ``dataset.json`` for the scenes listed in ``splits`` (counts recomputed from the scenes)."""
    parcels: list[Parcel] = []
    resamples = 0  # as the generator counts them: sim.attempts - 1 per synthetic scene
    for ids in splits.values():
        for sid in ids:
            scene = io.load_scene_record(root, sid)
            parcels.extend(scene.parcels)
            resamples += scene.sim.attempts - 1 if scene.sim is not None else 0
    per_cat = {c: sum(p.category == c for p in parcels) for c in CATEGORIES}
    config = records.to_dict(config)
    manifest = Manifest(format=FORMAT_NAME, format_version=FORMAT_VERSION, name=name,
                        categories=default_categories(),
                        splits={k: list(v) for k, v in sorted(splits.items(), key=lambda kv: _split_rank(kv[0]))},
                        counts=Counts(scenes=sum(len(v) for v in splits.values()), parcels=len(parcels),
                                      per_category=per_cat, resamples=resamples),
                        source=Source(kind=kind, config=config, config_hash=io.config_hash(config)),
                        code_version=__version__, absent_fields=absent_fields(parcels))
    io.write_manifest(root, manifest)
    return manifest


def _split_rank(name: str) -> tuple[int, str]:
    return (SPLITS.index(name) if name in SPLITS else len(SPLITS), name)


class ImportWriter:
    """Writes captures as scenes of a new (or, with ``append``, an existing imported) dataset."""

    def __init__(self, out: str | Path, *, importer: str, options: dict[str, Any], seed: int,
                 split: str = "train", append: bool = False, cfg: DeriveConfig | None = None) -> None:
        self.out = Path(out)
        self.existing = prepare_out(self.out, append=append)
        self.cfg = cfg or DeriveConfig()
        self.rng = np.random.default_rng(seed)  # the one generator of this import (RANSAC draws)
        self.split = split
        self.splits: dict[str, list[str]] = {}
        self.taken: set[str] = set()
        self.sources: list[dict[str, Any]] = []
        if self.existing is not None:
            self.splits = {k: list(v) for k, v in self.existing.manifest.splits.items()}
            self.taken = {s for v in self.splits.values() for s in v}
            prev = self.existing.manifest.source
            self.sources = list(prev.config.get("imports", [prev.config])) if prev.kind == "import" else [
                {"previous": records.to_dict(prev)}]
        self.config = {"importer": importer, "options": options, "seed": seed, "split": split,
                       "derive": asdict(self.cfg)}
        self.n_scenes = 0
        self.n_parcels = 0

    def new_scene_id(self, stem: str) -> str:
        return scene_id_of(stem, self.taken)

    def add(self, cap: Capture) -> Scene:
        scene, arrays = build_scene(cap, self.rng, self.cfg, self.split)
        io.write_scene(self.out, scene, arrays)
        self.splits.setdefault(self.split, []).append(scene.scene_id)
        self.n_scenes += 1
        self.n_parcels += len(scene.parcels)
        return scene

    def finish(self, name: str | None = None) -> Manifest:
        if self.n_scenes == 0 and self.existing is None:
            shutil.rmtree(self.out / io.SCENES_DIR, ignore_errors=True)
            raise AnnotationError("nothing was imported: no annotated image found", file=self.out,
                                  hint="check the source folder and the file patterns")
        config = {"imports": self.sources + [self.config]} if self.sources else self.config
        return write_manifest_for(self.out, name=name or self.out.name, kind="import", config=config,
                                  splits=self.splits)
