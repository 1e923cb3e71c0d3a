"""Import per-instance mask PNGs (one non-zero PNG per parcel, as CVAT, SAM and many in-house tools
export them) with an RGB image, an optional depth PNG and the camera intrinsics.

One capture: ``--rgb RGB.png --masks 'masks/*.png' [--depth DEPTH.png]``. Many captures: give
``--rgb`` a folder or a glob and put ``{stem}`` (the RGB file's stem) in ``--masks`` and
``--depth``, e.g. ``--rgb 'rgb/*.png' --masks 'masks/{stem}_*.png' --depth 'depth/{stem}.png'``.

A mask's category is the category name found in its file name (``003_pouch.png``,
``bubble_mailer-2.png``, or a ``--label-map`` key), else ``--category``. Masks may overlap (SAM's
do): the nearer parcel (smaller median depth) keeps the shared pixels.

An all-zero mask gives no parcel: it is skipped with a warning and counted ("empty masks skipped").
Which mask file became which instance id is recorded in the scene's ``source.instances`` (the ids
are renumbered 1..n in paint order), the skipped ones in ``source.dropped``.
"""

from __future__ import annotations

import glob as globlib
import re
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from parceldata.errors import AnnotationError, ParcelDataError
from parceldata.formats import camerafile
from parceldata.importers import capture
from parceldata.importers.capture import Annotated, Capture
from parceldata.importers.writer import ImportWriter
from parceldata.progress import progress
from parceldata.schema import CATEGORIES


def category_from_name(stem: str, label_map: dict[str, str], default: str | None, *, file: Path) -> str:
    low = stem.lower()
    names = sorted(list(CATEGORIES) + list(label_map), key=len, reverse=True)
    for name in names:
        if re.search(rf"(^|[^a-z]){re.escape(name)}([^a-z]|$)", low):
            return label_map.get(name, name)
    if default is not None:
        return default
    raise AnnotationError(f"no category in the file name (looked for {', '.join(CATEGORIES)})", file=file,
                          hint="put the category in the mask file names or pass --category box")


def read_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    data = path.read_bytes()
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None:
        raise AnnotationError("corrupt or unreadable mask image", file=path)
    if img.shape[:2] != shape:
        raise AnnotationError(f"mask is {img.shape[1]}x{img.shape[0]}, the RGB is {shape[1]}x{shape[0]}", file=path)
    m = img != 0 if img.ndim == 2 else (img[..., :3] != 0).any(axis=2)
    return m


def _expand(pattern: str, stem: str | None) -> list[Path]:
    pat = pattern.replace("{stem}", glob_escape(stem)) if stem is not None else pattern
    return sorted(Path(p) for p in globlib.glob(pat, recursive=True) if Path(p).is_file())


def glob_escape(s: str) -> str:
    return globlib.escape(s)


def read_capture(rgb_file: Path, mask_files: list[Path], depth_file: Path | None, *, scene_id: str,
                 K: np.ndarray, K_size: tuple[int, int], depth_scale: float, T_world_cam: np.ndarray | None,
                 label_map: dict[str, str], category: str | None) -> Capture:
    if not rgb_file.is_file():
        raise AnnotationError("RGB image does not exist", file=rgb_file, field="--rgb")
    rgb = capture.load_rgb(rgb_file, file=rgb_file, field="--rgb")
    h, w = rgb.shape[:2]
    if K_size != (w, h):
        raise AnnotationError(f"intrinsics are for {K_size[0]}x{K_size[1]} but the image is {w}x{h}", file=rgb_file,
                              field="--intrinsics")
    depth = None
    if depth_file is not None:
        if not depth_file.is_file():
            raise AnnotationError("depth image does not exist", file=depth_file, field="--depth")
        depth = capture.load_depth(depth_file, depth_scale, (h, w))
    if not mask_files:
        raise AnnotationError("no mask files matched --masks", file=rgb_file, field="--masks")
    parcels = []
    empty: dict[str, str] = {}
    for mf in mask_files:
        m = read_mask(mf, (h, w))
        if not m.any():
            empty[str(mf)] = "the mask is all zero"
            continue
        parcels.append(Annotated(category=category_from_name(mf.stem, label_map, category, file=mf), mask=m,
                                 source_key=str(mf)))
    files = [rgb_file] + ([depth_file] if depth_file is not None else []) + list(mask_files)
    return Capture(scene_id=scene_id, source_file=str(rgb_file), rgb=rgb, depth_mm=depth, K=K,
                   T_world_cam=T_world_cam, parcels=capture.order_by_depth(parcels, depth), source_files=files,
                   dropped=empty)


def import_masks(out: str | Path, *, rgb: str, masks: str, intrinsics: str | Path, depth: str | None = None,
                 depth_scale: float = 0.001, T_world_cam: str | Path | None = None,
                 label_map: dict[str, str] | None = None, category: str | None = None, seed: int = 0,
                 split: str | None = None, append: bool = False, allow_duplicates: bool = False
                 ) -> dict[str, Any]:
    """Import one capture, or many with ``{stem}`` patterns (module docstring)."""
    if category is not None and category not in CATEGORIES:
        raise ParcelDataError(f"--category {category!r} is not one of {', '.join(CATEGORIES)}", field="--category")
    K, kw, kh = camerafile.read_intrinsics(intrinsics)
    T = camerafile.read_pose(T_world_cam) if T_world_cam is not None else None
    rgb_path = Path(rgb)
    if rgb_path.is_dir():
        rgb_files = sorted(p for p in rgb_path.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    elif any(ch in rgb for ch in "*?["):
        rgb_files = _expand(rgb, None)
    else:
        rgb_files = [rgb_path]
    if not rgb_files:
        raise AnnotationError("no RGB images matched", file=rgb, field="--rgb")
    many = len(rgb_files) > 1 or rgb_path.is_dir() or any(ch in rgb for ch in "*?[")
    if many and "{stem}" not in masks:
        raise ParcelDataError("with several RGB images, --masks must contain {stem} (the RGB file's stem)",
                              field="--masks", hint="e.g. --masks 'masks/{stem}_*.png'")
    if many and depth is not None and "{stem}" not in depth:
        raise ParcelDataError("with several RGB images, --depth must contain {stem}", field="--depth",
                              hint="e.g. --depth 'depth/{stem}.png'")
    options = {"rgb": rgb, "masks": masks, "depth": depth, "intrinsics": str(intrinsics), "depth_scale": depth_scale,
               "T_world_cam": None if T_world_cam is None else str(T_world_cam), "label_map": label_map or {},
               "category": category}
    writer = ImportWriter(out, importer="masks", options=options, seed=seed, split=split, append=append,
                          allow_duplicates=allow_duplicates)
    with writer:
        for f in progress(rgb_files, desc="import masks", unit="capture"):
            stem = f.stem
            mask_files = _expand(masks, stem)
            mask_files = [m for m in mask_files if m.resolve() != f.resolve()]
            dfile = Path(depth.replace("{stem}", stem)) if depth is not None else None
            cap = read_capture(f, mask_files, dfile, scene_id=writer.new_scene_id(stem), K=K, K_size=(kw, kh),
                               depth_scale=depth_scale, T_world_cam=T, label_map=label_map or {}, category=category)
            for name in cap.dropped:
                warn(f"warning: {name}: the mask is all zero (no parcel); skipped")
            writer.empty_masks += len(cap.dropped)
            writer.add(cap)
        writer.finish()
    return writer.summary()


def warn(msg: str) -> None:
    print(msg, file=sys.stderr)
