"""Import COCO instances (any standard file, and ParcelData's own COCO export back).

* ``images[].file_name`` is relative to ``--images DIR`` and must stay inside it;
* ``segmentation`` may be polygons (pixel-edge coordinates, rasterised by pycocotools), an
  uncompressed or a compressed RLE; without one the ``bbox`` is filled;
* ``iscrowd: 1`` regions are skipped (they are not single parcels);
* category names must be parcel categories, or be mapped with ``--label-map``;
* ParcelData's extension fields are used when present: ``images[].depth_file``, ``scene_id`` and
  ``camera {K, T_world_cam, depth_scale}``, and ``annotations[].amodal_segmentation`` and
  ``sorting_face.complete``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from pycocotools import mask as mask_utils

from parceldata.errors import AnnotationError
from parceldata.formats import camerafile
from parceldata.importers import capture, categories, fields
from parceldata.importers.capture import Annotated, Capture
from parceldata.importers.fields import check_type, need
from parceldata.importers.writer import ImportWriter
from parceldata.progress import progress


def _rle_string_counts(s: str) -> list[int]:
    """Decode a compressed COCO RLE string (pycocotools' rleFrString, re-written in Python).

    We decode it ourselves only to check it before pycocotools sees it: its C decoder writes
    ``sum(counts)`` pixels without a bounds check, so a corrupt string would overrun the buffer.
    """
    counts: list[int] = []
    p = 0
    n = len(s)
    while p < n:
        x, k, more = 0, 0, True
        while more:
            if p >= n:
                raise ValueError("truncated RLE string")
            c = ord(s[p]) - 48
            if c < 0 or c > 63:
                raise ValueError(f"invalid RLE character {s[p]!r}")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
            if k > 12:
                raise ValueError("RLE count too long")
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def rle_mask(seg: Any, h: int, w: int, *, file: Path, field: str) -> np.ndarray:
    """COCO segmentation (polygons, uncompressed or compressed RLE) -> (H, W) bool, checked first."""
    if isinstance(seg, list):
        if not seg:
            raise AnnotationError("empty segmentation list", file=file, field=field)
        polys = []
        for i, poly in enumerate(seg):
            if not isinstance(poly, list) or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) and abs(x) < 1e6
                    for x in poly):
                raise AnnotationError("a polygon is a flat list of numbers [x1, y1, x2, y2, ...]", file=file,
                                      field=f"{field}[{i}]")
            if len(poly) % 2 or len(poly) < 6:
                raise AnnotationError(f"a polygon needs at least 3 points (6 numbers), got {len(poly)} numbers",
                                      file=file, field=f"{field}[{i}]")
            polys.append([float(x) for x in poly])
        rles = mask_utils.frPyObjects(polys, h, w)
        return mask_utils.decode(mask_utils.merge(rles)).astype(bool)
    if isinstance(seg, dict):
        size = need(seg, "size", list, file=file, field=f"{field}.size")
        counts = need(seg, "counts", (str, list), file=file, field=f"{field}.counts")
        if len(size) != 2 or [check_type(x, int, file=file, field=f"{field}.size") for x in size] != [h, w]:
            raise AnnotationError(f"RLE size {size!r:.40} does not match the image's [{h}, {w}]", file=file,
                                  field=f"{field}.size")
        if isinstance(counts, str):
            try:
                runs = _rle_string_counts(counts)
            except ValueError as e:
                raise AnnotationError(f"corrupt RLE: {e}", file=file, field=f"{field}.counts") from None
            rle = {"size": [h, w], "counts": counts.encode("ascii")}
        else:
            if not all(isinstance(x, int) and not isinstance(x, bool) for x in counts):
                raise AnnotationError("uncompressed RLE counts must be integers", file=file, field=f"{field}.counts")
            runs = counts
            rle = mask_utils.frPyObjects({"size": [h, w], "counts": list(counts)}, h, w) if sum(
                counts) == h * w and min(counts, default=0) >= 0 else None
        if any(r < 0 for r in runs) or sum(runs) != h * w:
            raise AnnotationError(f"corrupt RLE: its runs cover {sum(runs)} pixels, the image has {h * w}",
                                  file=file, field=f"{field}.counts")
        return mask_utils.decode(rle).astype(bool)
    raise AnnotationError(f"segmentation must be polygons or an RLE object, got {type(seg).__name__}", file=file,
                          field=field)


def _bbox_mask(bbox: Any, h: int, w: int, *, file: Path, field: str) -> np.ndarray:
    if not isinstance(bbox, list) or len(bbox) != 4 or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) and abs(x) < 1e6 for x in bbox):
        raise AnnotationError("bbox must be [x, y, width, height]", file=file, field=field)
    x, y, bw, bh = (float(v) for v in bbox)
    if bw <= 0 or bh <= 0:
        raise AnnotationError(f"bbox has no area: {bbox}", file=file, field=field)
    # COCO boxes measure pixel edges: pixel (r, c) is covered if its centre (c + .5, r + .5) is inside.
    c0, r0 = max(int(np.floor(x + 0.5)), 0), max(int(np.floor(y + 0.5)), 0)
    c1, r1 = min(int(np.ceil(x + bw - 0.5)) - 1, w - 1), min(int(np.ceil(y + bh - 0.5)) - 1, h - 1)
    m = np.zeros((h, w), bool)
    if c1 >= c0 and r1 >= r0:
        m[r0:r1 + 1, c0:c1 + 1] = True
    return m


def import_file(coco_file: str | Path, out: str | Path, *, images: str | Path,
                label_map: dict[str, str] | None = None, depth_dir: str | Path | None = None,
                intrinsics: str | Path | None = None, depth_scale: float | None = None,
                T_world_cam: str | Path | None = None, seed: int = 0, split: str | None = None,
                append: bool = False, allow_duplicates: bool = False) -> dict[str, Any]:
    """Import a COCO instances file whose images lie under ``images``; returns a summary."""
    path = Path(coco_file)
    root = Path(images)
    if not root.is_dir():
        raise AnnotationError("--images folder does not exist", file=root)
    data = fields.read_json(path)
    if not isinstance(data, dict):
        raise AnnotationError(f"a COCO file is a JSON object, got {type(data).__name__}", file=path)
    imgs = need(data, "images", list, file=path, field="images")
    anns = need(data, "annotations", list, file=path, field="annotations")
    cats = need(data, "categories", list, file=path, field="categories")
    label_map = label_map or {}
    cat_of: dict[int, str] = {}
    for i, c in enumerate(cats):
        f = f"categories[{i}]"
        cid = need(c, "id", int, file=path, field=f"{f}.id")
        cat_of[cid] = categories.category_of(need(c, "name", str, file=path, field=f"{f}.name"), label_map, file=path,
                                         field=f"{f}.name")
    by_image: dict[int, list[tuple[int, dict]]] = {}
    for i, a in enumerate(anns):
        f = f"annotations[{i}]"
        iid = need(a, "image_id", int, file=path, field=f"{f}.image_id")
        by_image.setdefault(iid, []).append((i, a))
    K_cli, K_size = None, None
    if intrinsics is not None:
        K_cli, kw, kh = camerafile.read_intrinsics(intrinsics)
        K_size = (kw, kh)
    T_cli = camerafile.read_pose(T_world_cam) if T_world_cam is not None else None
    options = {"source": str(path), "images": str(root), "label_map": label_map,
               "depth_dir": None if depth_dir is None else str(depth_dir),
               "intrinsics": None if intrinsics is None else str(intrinsics), "depth_scale": depth_scale,
               "T_world_cam": None if T_world_cam is None else str(T_world_cam)}
    seen_ids: set[int] = set()
    for i, im in enumerate(imgs):
        iid = need(im, "id", int, file=path, field=f"images[{i}].id")
        if iid in seen_ids:
            raise AnnotationError(f"image id {iid} appears twice", file=path, field=f"images[{i}].id")
        seen_ids.add(iid)
    unknown = sorted(set(by_image) - seen_ids)
    if unknown:
        raise AnnotationError(f"annotations refer to image_id {unknown[0]}, which is not in images[]", file=path,
                              field="annotations")
    writer = ImportWriter(out, importer="coco", options=options, seed=seed, split=split, append=append,
                          allow_duplicates=allow_duplicates)
    with writer:
        crowd = _import_images(writer, path, root, imgs, by_image, cat_of, K_cli, K_size, T_cli, depth_scale,
                               depth_dir)
        writer.finish()
    return writer.summary(**{"crowd skipped": crowd})


def _import_images(writer: ImportWriter, path: Path, root: Path, imgs: list[Any],
                   by_image: dict[int, list[tuple[int, dict]]], cat_of: dict[int, str], K_cli: np.ndarray | None,
                   K_size: tuple[int, int] | None, T_cli: np.ndarray | None, depth_scale: float | None,
                   depth_dir: str | Path | None) -> int:
    crowd = 0
    for i, im in progress(list(enumerate(imgs)), desc="import coco", unit="image"):
        f = f"images[{i}]"
        iid = im["id"]
        fname = need(im, "file_name", str, file=path, field=f"{f}.file_name")
        img_file = fields.source_path(root, fname, file=path, field=f"{f}.file_name")
        if not img_file.is_file():
            raise AnnotationError(f"image {img_file} does not exist", file=path, field=f"{f}.file_name",
                                  hint="--images must be the folder file_name is relative to")
        rgb = capture.load_rgb(img_file, file=path, field=f"{f}.file_name")
        h, w = rgb.shape[:2]
        for key, val in (("height", h), ("width", w)):
            if im.get(key) is not None and check_type(im[key], int, file=path, field=f"{f}.{key}") != val:
                raise AnnotationError(f"{key} is {im[key]} but the image is {w}x{h}", file=path, field=f"{f}.{key}")
        K, T, scale = K_cli, T_cli, depth_scale
        cam = im.get("camera")
        if cam is not None:
            check_type(cam, dict, file=path, field=f"{f}.camera")
            if K is None and cam.get("K") is not None:
                K = fields.matrix(cam["K"], 3, 3, file=path, field=f"{f}.camera.K")
            if T is None and cam.get("T_world_cam") is not None:
                T = fields.matrix(cam["T_world_cam"], 4, 4, file=path, field=f"{f}.camera.T_world_cam")
            if scale is None and cam.get("depth_scale") is not None:
                scale = float(check_type(cam["depth_scale"], (int, float), file=path, field=f"{f}.camera.depth_scale"))
                if scale <= 0:
                    raise AnnotationError("depth_scale must be positive", file=path, field=f"{f}.camera.depth_scale")
        if K is not None and K_cli is not None and K_size != (w, h):
            raise AnnotationError(f"intrinsics are for {K_size[0]}x{K_size[1]} but the image is {w}x{h}",
                                  file=path, field=f"{f}.file_name")
        depth_file = None
        if im.get("depth_file") is not None:
            depth_file = fields.source_path(root, im["depth_file"], file=path, field=f"{f}.depth_file")
            if not depth_file.is_file():
                raise AnnotationError(f"depth file {depth_file} does not exist", file=path, field=f"{f}.depth_file")
        else:
            depth_file = capture.find_depth(img_file, Path(depth_dir) if depth_dir else None)
        depth = None
        if depth_file is not None:
            if K is None:
                raise AnnotationError(f"found depth {depth_file} but no camera intrinsics", file=path, field=f,
                                      hint="pass --intrinsics K.json ({width, height, fx, fy, cx, cy})")
            depth = capture.load_depth(depth_file, scale if scale is not None else 0.001, (h, w))
        parcels = []
        for j, a in by_image.get(iid, []):
            fa = f"annotations[{j}]"
            crowd_flag = a.get("iscrowd", 0)
            check_type(crowd_flag, (int, bool), file=path, field=f"{fa}.iscrowd")
            if crowd_flag:
                crowd += 1
                continue
            cid = need(a, "category_id", int, file=path, field=f"{fa}.category_id")
            if cid not in cat_of:
                raise AnnotationError(f"category_id {cid} is not in categories[]", file=path, field=f"{fa}.category_id")
            seg = a.get("segmentation")
            if seg is None or seg == []:
                mask = _bbox_mask(a.get("bbox"), h, w, file=path, field=f"{fa}.bbox")
            else:
                mask = rle_mask(seg, h, w, file=path, field=f"{fa}.segmentation")
            amodal = None
            if a.get("amodal_segmentation") is not None:
                amodal = rle_mask(a["amodal_segmentation"], h, w, file=path, field=f"{fa}.amodal_segmentation")
            face = None
            sf = a.get("sorting_face")
            if sf is not None:
                check_type(sf, dict, file=path, field=f"{fa}.sorting_face")
                if sf.get("complete") is not None:
                    face = rle_mask(sf["complete"], h, w, file=path, field=f"{fa}.sorting_face.complete")
            inst = a.get("instance_id")
            if inst is not None:
                check_type(inst, int, file=path, field=f"{fa}.instance_id")
            parcels.append(Annotated(category=cat_of[cid], mask=mask, amodal=amodal, face_mask=face,
                                     instance_id=inst, source_key=fa))
        sid = im.get("scene_id")
        stem = sid if isinstance(sid, str) and sid else Path(fname.replace("\\", "/")).stem
        # This image's part of the shared COCO file (its entry and its annotations, ids left out) is
        # hashed with the image and depth files.
        own = {"image": {k: v for k, v in im.items() if k != "id"},
               "annotations": [{k: v for k, v in a.items() if k not in ("id", "image_id")}
                               for _, a in by_image.get(iid, [])]}
        writer.add(Capture(scene_id=writer.new_scene_id(stem), source_file=str(path), rgb=rgb, depth_mm=depth,
                           K=K, T_world_cam=T, parcels=parcels,
                           source_files=[img_file] + ([depth_file] if depth_file is not None else []),
                           source_extra=json.dumps(own, sort_keys=True, separators=(",", ":")).encode()))
    return crowd
