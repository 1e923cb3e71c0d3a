"""Import Labelme JSON (polygons and rectangles), the annotation tool seed 002 used.

Rules (written in the README, "import labelme"):

* one ``*.json`` per image, anywhere under the source folder; ``imagePath`` is relative to the JSON
  file and must stay inside the source folder; ``imageData`` (base64) is used when the file is absent;
* a shape whose label is a category (or mapped by ``--label-map``) outlines the visible part of a
  parcel; shapes sharing a ``group_id`` form one parcel (a parcel split in two by an occluder);
* a shape labelled ``face`` with a parcel's ``group_id`` is that parcel's complete sorting face;
  ``amodal`` likewise gives its amodal outline;
* ``point`` shapes labelled ``p1`` .. ``p4`` with a parcel's ``group_id`` are its keypoints (as
  ``prelabel`` writes them): they replace the derived keypoints (see
  :func:`parceldata.importers.capture.annotated_keypoints`); other ``point``, ``line`` and
  ``linestrip`` shapes are skipped; later shapes cover earlier ones;
* the image ``flags`` ``{"train": true, "val": false, "test": false}`` (as ``export --format
  labelme`` writes them) give the scene's split unless ``--split`` is given;
* Labelme points are pixel-centre coordinates (u, v), as the format's own rasteriser uses them.
"""

from __future__ import annotations

import base64
import binascii
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from parceldata.derive import polygon_mask
from parceldata.errors import AnnotationError
from parceldata.formats import camerafile
from parceldata.importers import capture, categories, fields
from parceldata.importers.capture import Annotated, Capture
from parceldata.importers.fields import check_type, need, points_array
from parceldata.importers.writer import ImportWriter
from parceldata.progress import progress
from parceldata.schema import KEYPOINT_NAMES, SPLITS

FACE_LABELS = ("face", "sorting_face")
AMODAL_LABELS = ("amodal",)
SKIPPED_TYPES = ("point", "line", "linestrip")


def shape_mask(shape_type: str, pts: np.ndarray, size: tuple[int, int], *, file: Path, field: str) -> np.ndarray:
    """Rasterise one Labelme shape to an (H, W) bool mask."""
    if shape_type == "polygon":
        if len(pts) < 3:
            raise AnnotationError(f"a polygon needs at least 3 points, got {len(pts)}", file=file, field=field,
                                  hint="delete the shape or redraw it with 3 or more points")
        return polygon_mask(pts, size)
    if shape_type == "rectangle":
        if len(pts) != 2:
            raise AnnotationError(f"a rectangle needs 2 points, got {len(pts)}", file=file, field=field)
        (x0, y0), (x1, y1) = np.minimum(pts[0], pts[1]), np.maximum(pts[0], pts[1])
        return polygon_mask(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), size)
    if shape_type == "circle":
        if len(pts) != 2:
            raise AnnotationError(f"a circle needs 2 points (centre, rim), got {len(pts)}", file=file, field=field)
        m = np.zeros(size, np.uint8)
        r = float(np.linalg.norm(pts[1] - pts[0]))
        cv2.circle(m, (int(round(pts[0][0])), int(round(pts[0][1]))), int(round(min(r, 1e5))), 1, -1)
        return m.astype(bool)
    raise AnnotationError(f"shape_type {shape_type!r} is not supported (polygon, rectangle, circle)",
                          file=file, field=field)


def _decode_image_data(data: str, *, file: Path) -> np.ndarray:
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise AnnotationError("imageData is not valid base64", file=file, field="imageData") from None
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR) if raw else None
    if img is None:
        raise AnnotationError("imageData does not decode to an image", file=file, field="imageData")
    return np.ascontiguousarray(img[:, :, ::-1])


def read_capture(path: Path, root: Path, *, scene_id: str, label_map: dict[str, str], depth_dir: Path | None,
                 K: np.ndarray | None, K_size: tuple[int, int] | None, depth_scale: float,
                 T_world_cam: np.ndarray | None) -> tuple[Capture, int] | None:
    """One Labelme file -> (Capture, number of skipped shapes), or None for a JSON object that is
    plainly not a Labelme file (no ``shapes`` and no ``imagePath``: an intrinsics file, say)."""
    data = fields.read_json(path)
    if not isinstance(data, dict):
        raise AnnotationError(f"a Labelme file is a JSON object, got {type(data).__name__}", file=path)
    if "shapes" not in data and "imagePath" not in data:
        return None
    shapes = need(data, "shapes", list, file=path, field="shapes")
    image_path = data.get("imagePath")
    image_data = data.get("imageData")
    if image_data is not None:
        check_type(image_data, str, file=path, field="imageData")
    extra = data.get("parceldata")
    if extra is not None:
        check_type(extra, dict, file=path, field="parceldata")
    img_file = None
    if image_path is not None and image_path != "":
        img_file = fields.source_path(root, image_path, base=path.parent, file=path, field="imagePath")
    if img_file is not None and img_file.is_file():
        rgb = capture.load_rgb(img_file, file=path, field="imagePath")
    elif image_data:
        rgb = _decode_image_data(image_data, file=path)
    elif img_file is not None:
        raise AnnotationError(f"image {img_file} does not exist and there is no imageData", file=path,
                              field="imagePath")
    else:
        raise AnnotationError("no imagePath and no imageData", file=path, field="imagePath")
    h, w = rgb.shape[:2]
    for key, val in (("imageHeight", h), ("imageWidth", w)):
        if data.get(key) is not None and check_type(data[key], int, file=path, field=key) != val:
            raise AnnotationError(f"{key} is {data[key]} but the image is {w}x{h}", file=path, field=key)

    # Camera and depth: the CLI's --intrinsics / --T-world-cam win over what an export stored.
    if K is None and extra is not None and extra.get("K") is not None and extra.get("camera_model") != "nominal":
        K = fields.matrix(extra["K"], 3, 3, file=path, field="parceldata.K")
        K_size = (w, h)
    if T_world_cam is None and extra is not None and extra.get("T_world_cam") is not None:
        T_world_cam = fields.matrix(extra["T_world_cam"], 4, 4, file=path, field="parceldata.T_world_cam")
    depth_file = None
    if extra is not None and extra.get("depth_file") is not None:
        depth_file = fields.source_path(root, extra["depth_file"], base=path.parent, file=path,
                                           field="parceldata.depth_file")
        if not depth_file.is_file():
            raise AnnotationError(f"depth file {depth_file} does not exist", file=path, field="parceldata.depth_file")
    elif img_file is not None:
        depth_file = capture.find_depth(img_file, depth_dir)
    depth = capture.load_capture_depth(depth_file, K, K_size, depth_scale, (h, w), file=path, field="imagePath")

    groups: dict[Any, dict[str, Any]] = {}
    order: list[Any] = []
    keypoints: dict[int, np.ndarray] = {}
    skipped = 0
    for i, shp in enumerate(shapes):
        f = f"shapes[{i}]"
        if not isinstance(shp, dict):
            raise AnnotationError(f"expected an object, got {type(shp).__name__}", file=path, field=f)
        label = need(shp, "label", str, file=path, field=f"{f}.label")
        stype = shp.get("shape_type") or "polygon"
        check_type(stype, str, file=path, field=f"{f}.shape_type")
        gid = shp.get("group_id")
        if gid is not None:
            check_type(gid, int, file=path, field=f"{f}.group_id")
        if stype == "point" and label.strip().lower() in KEYPOINT_NAMES:
            if gid is None:
                raise AnnotationError(f"keypoint {label!r} needs the group_id of its parcel", file=path,
                                      field=f"{f}.group_id")
            pt = points_array(shp.get("points"), file=path, field=f"{f}.points")
            if len(pt) != 1:
                raise AnnotationError(f"a point shape has 1 point, got {len(pt)}", file=path, field=f"{f}.points")
            kp = keypoints.setdefault(gid, np.full((4, 2), np.nan))
            j = KEYPOINT_NAMES.index(label.strip().lower())
            if not np.isnan(kp[j]).any():
                raise AnnotationError(f"group {gid} has two {label!r} points", file=path, field=f)
            kp[j] = pt[0]
            continue
        if stype in SKIPPED_TYPES:
            skipped += 1
            continue
        pts = points_array(shp.get("points"), file=path, field=f"{f}.points")
        mask = shape_mask(stype, pts, (h, w), file=path, field=f"{f}.points")
        low = label.strip().lower()
        if low in FACE_LABELS or low in AMODAL_LABELS:
            if gid is None:
                raise AnnotationError(f"a {label!r} shape needs the group_id of its parcel", file=path,
                                      field=f"{f}.group_id")
            g = groups.setdefault(("g", gid), {"cats": [], "mask": np.zeros((h, w), bool)})
            if ("g", gid) not in order:
                order.append(("g", gid))
            if low in FACE_LABELS:
                if g.get("face") is not None:
                    raise AnnotationError(f"group {gid} has two face shapes", file=path, field=f)
                if stype == "rectangle":
                    (x0, y0), (x1, y1) = np.minimum(pts[0], pts[1]), np.maximum(pts[0], pts[1])
                    pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
                if stype == "circle":
                    raise AnnotationError("a face must be a polygon or a rectangle", file=path, field=f)
                g["face"] = pts
            else:
                g["amodal"] = mask | g.get("amodal", np.zeros((h, w), bool))
            continue
        cat = categories.category_of(label, label_map, file=path, field=f"{f}.label")
        key = ("g", gid) if gid is not None else ("s", i)
        g = groups.setdefault(key, {"cats": [], "mask": np.zeros((h, w), bool)})
        if key not in order:
            order.append(key)
        g["cats"].append(cat)
        g["mask"] = g["mask"] | mask
    orphans = sorted(set(keypoints) - {k[1] for k in order if k[0] == "g"})
    if orphans:
        raise AnnotationError(f"keypoints with group_id {orphans[0]} but no parcel outline of that group_id",
                              file=path, field="shapes")
    parcels = []
    for key in order:
        g = groups[key]
        if not g["cats"]:
            raise AnnotationError(f"group_id {key[1]} has a face/amodal shape but no parcel outline", file=path,
                                  field="shapes")
        if len(set(g["cats"])) > 1:
            raise AnnotationError(f"group_id {key[1]} mixes labels {sorted(set(g['cats']))}", file=path,
                                  field="shapes")
        parcels.append(Annotated(category=g["cats"][0], mask=g["mask"], face_polygon=g.get("face"),
                                 amodal=g.get("amodal"), instance_id=key[1] if key[0] == "g" else None,
                                 source_key=f"group_id {key[1]}" if key[0] == "g" else f"shapes[{key[1]}]",
                                 keypoints=keypoints.get(key[1]) if key[0] == "g" else None))
    files = [path] + ([img_file] if img_file is not None and img_file.is_file() else []) + (
        [depth_file] if depth is not None else [])
    return Capture(scene_id=scene_id, source_file=str(path), rgb=rgb, depth_mm=depth, K=K,
                   T_world_cam=T_world_cam, parcels=parcels, source_files=files,
                   split=split_from_flags(data.get("flags"), file=path)), skipped


def split_from_flags(flags: Any, *, file: Path) -> str | None:
    """The split named by Labelme image flags (``{"train": true, "val": false, "test": false}``), or
    None when the flags name none. Two splits set at once is an error."""
    if flags is None:
        return None
    check_type(flags, dict, file=file, field="flags")
    on = [name for name in SPLITS if flags.get(name) is True]
    if len(on) > 1:
        raise AnnotationError(f"flags set more than one split: {', '.join(on)}", file=file, field="flags",
                              hint="tick one of train, val and test in Labelme's flags")
    return on[0] if on else None


def import_dir(src: str | Path, out: str | Path, *, label_map: dict[str, str] | None = None,
               depth_dir: str | Path | None = None, intrinsics: str | Path | None = None,
               depth_scale: float = 0.001, T_world_cam: str | Path | None = None, seed: int = 0,
               split: str | None = None, append: bool = False, allow_duplicates: bool = False) -> dict[str, Any]:
    """Import every Labelme JSON under ``src`` into the dataset ``out``; returns a summary. Each
    scene goes to ``split`` when given, else to the split its image flags name, else to train."""
    src = Path(src)
    if not src.is_dir():
        raise AnnotationError("source folder does not exist", file=src)
    out_r = Path(out).resolve()
    files = sorted(p for p in src.rglob("*.json")
                   if p.is_file() and out_r not in p.resolve().parents)
    if not files:
        raise AnnotationError("no Labelme *.json files found", file=src)
    K, K_size, T = camerafile.read_camera_files(intrinsics, T_world_cam)
    options = {"source": str(src), "label_map": label_map or {}, "depth_dir": None if depth_dir is None else
               str(depth_dir), "intrinsics": None if intrinsics is None else str(intrinsics),
               "depth_scale": depth_scale, "T_world_cam": None if T_world_cam is None else str(T_world_cam)}
    writer = ImportWriter(out, importer="labelme", options=options, seed=seed, split=split, append=append,
                          allow_duplicates=allow_duplicates)
    skipped = not_labelme = 0
    with writer:
        for path in progress(files, desc="import labelme", unit="file"):
            got = read_capture(path, src, scene_id=writer.new_scene_id(path.stem), label_map=label_map or {},
                               depth_dir=Path(depth_dir) if depth_dir else None, K=K, K_size=K_size,
                               depth_scale=depth_scale, T_world_cam=T)
            if got is None:
                not_labelme += 1
                continue
            cap, n_skip = got
            skipped += n_skip
            if split is not None:
                cap.split = None  # --split given: it wins over the flags
            writer.add(cap)
        writer.finish()
    return writer.summary(**{"skipped shapes": skipped, "other json files": not_labelme})
