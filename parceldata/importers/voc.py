"""Import Pascal VOC XML boxes, as LabelImg writes them (the tool seed 003 used).

A box gives no outline, so each parcel's visible mask is its box, painted farther-first when there
is depth (the nearer parcel keeps the shared pixels) and larger-first without; the sorting face is
then found by RANSAC inside the box. VOC coordinates are 1-based inclusive pixel indices
(``xmin = 1`` is the first column), so pixel columns ``xmin - 1 .. xmax - 1`` are filled.

XML with a DOCTYPE or entity declaration is refused (the standard-library parser would expand
entities; LabelImg never writes them).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from parceldata.errors import AnnotationError
from parceldata.formats import camerafile
from parceldata.importers import capture, categories, fields
from parceldata.importers.capture import Annotated, Capture
from parceldata.importers.writer import ImportWriter
from parceldata.progress import progress


def _text(el: ET.Element, tag: str, *, file: Path, field: str, required: bool = True) -> str | None:
    child = el.find(tag)
    if child is None or child.text is None or not child.text.strip():
        if required:
            raise AnnotationError("is missing", file=file, field=field)
        return None
    return child.text.strip()


def _number(el: ET.Element, tag: str, *, file: Path, field: str) -> float:
    t = _text(el, tag, file=file, field=field)
    try:
        v = float(t)
    except (TypeError, ValueError):
        raise AnnotationError(f"expected a number, got {t!r:.40}", file=file, field=field) from None
    if not np.isfinite(v) or abs(v) > 1e6:
        raise AnnotationError(f"implausible coordinate {t!r:.40}", file=file, field=field)
    return v


def parse_xml(path: Path) -> ET.Element:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise AnnotationError(f"cannot read: {e.strerror}", file=path) from None
    if b"<!DOCTYPE" in data.upper() or b"<!ENTITY" in data.upper():
        raise AnnotationError("XML with a DOCTYPE or ENTITY declaration is refused", file=path,
                              hint="Pascal VOC files need neither; re-save the file from LabelImg")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise AnnotationError(f"malformed XML: {e}", file=path) from None
    except (ValueError, UnicodeError) as e:
        raise AnnotationError(f"malformed XML: {e}", file=path) from None
    if root.tag != "annotation":
        raise AnnotationError(f"root element is <{root.tag}>, a Pascal VOC file has <annotation>", file=path)
    return root


def read_capture(path: Path, root: Path, images_dir: Path | None, *, scene_id: str, label_map: dict[str, str],
                 depth_dir: Path | None, K: np.ndarray | None, K_size: tuple[int, int] | None, depth_scale: float,
                 T_world_cam: np.ndarray | None) -> Capture:
    ann = parse_xml(path)
    filename = _text(ann, "filename", file=path, field="annotation.filename")
    base = images_dir if images_dir is not None else path.parent
    img_file = fields.source_path(root, filename, base=base, file=path, field="annotation.filename")
    if not img_file.is_file():
        raise AnnotationError(f"image {img_file} does not exist", file=path, field="annotation.filename",
                              hint="pass --images DIR if the images are in another folder")
    rgb = capture.load_rgb(img_file, file=path, field="annotation.filename")
    h, w = rgb.shape[:2]
    size = ann.find("size")
    if size is not None and size.find("width") is not None and size.find("height") is not None:
        sw = _number(size, "width", file=path, field="annotation.size.width")
        sh = _number(size, "height", file=path, field="annotation.size.height")
        if (sw, sh) != (w, h) and (sw, sh) != (0, 0):
            raise AnnotationError(f"size is {sw:g}x{sh:g} but the image is {w}x{h}", file=path,
                                  field="annotation.size")
    depth_file = capture.find_depth(img_file, depth_dir)
    depth = capture.load_capture_depth(depth_file, K, K_size, depth_scale, (h, w), file=path)
    parcels = []
    for i, obj in enumerate(ann.findall("object")):
        f = f"annotation.object[{i}]"
        cat = categories.category_of(_text(obj, "name", file=path, field=f"{f}.name"), label_map, file=path,
                                 field=f"{f}.name")
        box = obj.find("bndbox")
        if box is None:
            raise AnnotationError("is missing", file=path, field=f"{f}.bndbox")
        x0, y0, x1, y1 = (_number(box, t, file=path, field=f"{f}.bndbox.{t}")
                          for t in ("xmin", "ymin", "xmax", "ymax"))
        if x1 < x0 or y1 < y0:
            raise AnnotationError(f"empty box: xmax < xmin or ymax < ymin ({x0:g}, {y0:g}, {x1:g}, {y1:g})",
                                  file=path, field=f"{f}.bndbox")
        c0, r0 = max(int(round(x0)) - 1, 0), max(int(round(y0)) - 1, 0)
        c1, r1 = min(int(round(x1)) - 1, w - 1), min(int(round(y1)) - 1, h - 1)
        mask = np.zeros((h, w), bool)
        if c1 >= c0 and r1 >= r0:
            mask[r0:r1 + 1, c0:c1 + 1] = True
        parcels.append(Annotated(category=cat, mask=mask, source_key=f))
    files = [path, img_file] + ([depth_file] if depth is not None else [])
    return Capture(scene_id=scene_id, source_file=str(path), rgb=rgb, depth_mm=depth, K=K,
                   T_world_cam=T_world_cam, parcels=capture.order_by_depth(parcels, depth), source_files=files)


def import_dir(src: str | Path, out: str | Path, *, images: str | Path | None = None,
               label_map: dict[str, str] | None = None, depth_dir: str | Path | None = None,
               intrinsics: str | Path | None = None, depth_scale: float = 0.001,
               T_world_cam: str | Path | None = None, seed: int = 0, split: str | None = None,
               append: bool = False, allow_duplicates: bool = False) -> dict[str, Any]:
    """Import every VOC ``*.xml`` under ``src`` (images beside them, or in ``images``)."""
    src = Path(src)
    if not src.is_dir():
        raise AnnotationError("source folder does not exist", file=src)
    files = sorted(p for p in src.rglob("*.xml") if p.is_file())
    if not files:
        raise AnnotationError("no Pascal VOC *.xml files found", file=src)
    K, K_size, T = camerafile.read_camera_files(intrinsics, T_world_cam)
    images_dir = Path(images) if images is not None else None
    root = src if images_dir is None else Path(images)
    options = {"source": str(src), "images": None if images is None else str(images), "label_map": label_map or {},
               "depth_dir": None if depth_dir is None else str(depth_dir),
               "intrinsics": None if intrinsics is None else str(intrinsics), "depth_scale": depth_scale,
               "T_world_cam": None if T_world_cam is None else str(T_world_cam)}
    writer = ImportWriter(out, importer="voc", options=options, seed=seed, split=split, append=append,
                          allow_duplicates=allow_duplicates)
    with writer:
        for path in progress(files, desc="import voc", unit="file"):
            cap = read_capture(path, root, images_dir, scene_id=writer.new_scene_id(path.stem),
                               label_map=label_map or {}, depth_dir=Path(depth_dir) if depth_dir else None, K=K,
                               K_size=K_size, depth_scale=depth_scale, T_world_cam=T)
            writer.add(cap)
        writer.finish()
    return writer.summary()
