"""Strict access to the fields of another tool's annotation files: every problem raises
:class:`~parceldata.errors.AnnotationError` naming the file and the field."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from parceldata import io
from parceldata.errors import AnnotationError, FormatError, ParcelDataError
from parceldata.formats import camerafile


def read_json(path: str | Path) -> Any:
    """An annotation file's JSON; a malformed file raises AnnotationError naming it."""
    try:
        return io.read_json(path)
    except ParcelDataError as e:
        raise AnnotationError(e.reason, file=path, hint=e.hint) from None


def source_path(root: str | Path, rel: Any, *, base: str | Path | None = None, file: str | Path,
                field: str) -> Path:
    """A path named in an annotation file, resolved and refused unless inside the source folder
    ``root`` (:func:`parceldata.io.safe_join`, raising AnnotationError)."""
    return io.safe_join(root, rel, base=base, file=file, field=field, folder="source folder", error=AnnotationError)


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


def matrix(value: Any, rows: int, cols: int, *, file: str | Path, field: str) -> np.ndarray:
    """A ``rows`` x ``cols`` list of finite numbers inside an annotation file -> float64 array."""
    try:
        return camerafile.matrix(value, rows, cols, file=file, field=field)
    except FormatError as e:
        raise AnnotationError(e.reason, file=file, field=field) from None
