"""Helpers shared by the folder exporters (yolo, labelme, grayscale)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from parceldata import io
from parceldata.errors import ParcelDataError
from parceldata.progress import progress
from parceldata.schema import Scene

MARKER = ".parceldata-export"


def refuse_inside_dataset(out: str | Path) -> None:
    """An export never writes into a ParcelData dataset folder (its own or another's)."""
    out = Path(out).resolve()
    for d in (out, *out.parents):
        if (d / io.MANIFEST).is_file():
            raise ParcelDataError(f"--out lies inside the ParcelData dataset {d}", file=out, field="--out",
                                  hint=f"write exports outside a dataset, e.g. --out {d.parent / (d.name + '_export')}")


def prepare_out(out: str | Path, fmt: str, *, force: bool = False) -> Path:
    """A new or empty output folder, or one an earlier export of the same format wrote (cleared only
    with ``force``, so an earlier export is never replaced without notice)."""
    out = Path(out)
    refuse_inside_dataset(out)
    if out.exists() and not out.is_dir():
        raise ParcelDataError("output exists and is not a folder", file=out)
    if out.is_dir() and any(out.iterdir()):
        marker = out / MARKER
        if not marker.is_file() or marker.read_text().strip() != fmt:
            raise ParcelDataError("output folder is not empty and is not an earlier export of this format",
                                  file=out, hint="choose a new or empty --out folder")
        if not force:
            raise ParcelDataError(f"output folder holds an earlier {fmt} export", file=out,
                                  hint="pass --force to replace it, or choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    io.atomic_write_bytes(out / MARKER, (fmt + "\n").encode())
    return out


def scenes(root: str | Path, split: str | None) -> Iterator[tuple[io.Dataset, str, Scene]]:
    """(dataset, split name, scene) for every scene of ``split`` (all splits if None)."""
    ds = io.Dataset(root)
    names = [split] if split else sorted(ds.manifest.splits, key=io.split_key)
    for name in names:
        for sid in progress(ds.split(name), desc=f"export {name}", unit="scene"):
            yield ds, name, ds.scene(sid)


def link_or_copy(src: Path, dst: Path) -> None:
    """Hard-link ``src`` to ``dst`` (same file system), else copy it."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def scene_file(root: str | Path, scene: Scene, rel: str) -> Path:
    d = io.scene_dir(root, scene.scene_id)
    return io.safe_join(d, rel, file=d / io.SCENE_JSON, field="files")


def contours(mask: np.ndarray) -> list[np.ndarray]:
    """Outer contours of a boolean mask as (N >= 3, 2) pixel-centre (u, v) polygons, largest first.

    Holes are not kept (Labelme and YOLO polygons have none); specks of 1-2 boundary points are dropped.
    """
    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    polys = [c[:, 0, :].astype(np.float64) for c in cs if len(c) >= 3]
    return sorted(polys, key=lambda p: -abs(cv2.contourArea(p.astype(np.float32))))
