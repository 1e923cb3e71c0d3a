"""Camera files given to the importers (``--intrinsics K.json``, ``--T-world-cam T.json``).

- intrinsics: ``{"width", "height", "fx", "fy", "cx", "cy"}`` or ``{"width", "height", "K": 3x3}``,
  pixels, OpenCV convention;
- extrinsics: a 4x4 ``T_world_cam`` (metres, OpenCV camera frame) as ``[[...], ...]`` or
  ``{"T_world_cam": [[...], ...]}``.

Every problem raises :class:`~parceldata.errors.FormatError` naming the file and the field.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from parceldata import camera, io
from parceldata.errors import FormatError


def matrix(value: Any, rows: int, cols: int, *, file: str | Path, field: str) -> np.ndarray:
    """A ``rows`` x ``cols`` list of finite numbers -> float64 array; FormatError otherwise."""
    ok = isinstance(value, list) and len(value) == rows and all(
        isinstance(r, list) and len(r) == cols and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in r) for r in value)
    if not ok:
        raise FormatError(f"must be a {rows}x{cols} list of numbers", file=file, field=field)
    return np.asarray(value, dtype=np.float64)


def _int(data: dict[str, Any], key: str, file: Path) -> int:
    if key not in data:
        raise FormatError("is missing", file=file, field=key)
    v = data[key]
    if not isinstance(v, int) or isinstance(v, bool):
        raise FormatError(f"expected int, got {v!r:.60}", file=file, field=key)
    return v


def _number(data: dict[str, Any], key: str, file: Path) -> float:
    if key not in data:
        raise FormatError("is missing", file=file, field=key)
    v = data[key]
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v):
        raise FormatError(f"expected a finite number, got {v!r:.60}", file=file, field=key)
    return float(v)


def parse_intrinsics(data: Any, *, file: str | Path) -> tuple[np.ndarray, int, int]:
    """A parsed intrinsics object -> (K, width, height)."""
    file = Path(file)
    if not isinstance(data, dict):
        raise FormatError("intrinsics must be a JSON object {width, height, fx, fy, cx, cy}", file=file)
    w, h = _int(data, "width", file), _int(data, "height", file)
    if w <= 0 or h <= 0:
        raise FormatError("width and height must be positive", file=file, field="width" if w <= 0 else "height")
    if "K" in data:
        K = matrix(data["K"], 3, 3, file=file, field="K")
    else:
        K = camera.intrinsics(*(_number(data, k, file) for k in ("fx", "fy", "cx", "cy")))
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FormatError("focal lengths must be positive", file=file, field="fx")
    return K, w, h


def read_intrinsics(path: str | Path) -> tuple[np.ndarray, int, int]:
    """An intrinsics file -> (K, width, height)."""
    return parse_intrinsics(io.read_json(path), file=path)


def parse_pose(data: Any, *, file: str | Path) -> np.ndarray:
    """A parsed ``T_world_cam`` (bare 4x4 list or ``{"T_world_cam": ...}``) -> (4, 4), checked rigid."""
    if isinstance(data, dict):
        if "T_world_cam" not in data:
            raise FormatError("is missing", file=file, field="T_world_cam")
        data = data["T_world_cam"]
    T = matrix(data, 4, 4, file=file, field="T_world_cam")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise FormatError("T_world_cam is not a rigid transform (rotation must be orthonormal, "
                          "last row 0 0 0 1)", file=file, field="T_world_cam")
    return T


def read_pose(path: str | Path) -> np.ndarray:
    """A ``T_world_cam`` file -> (4, 4)."""
    return parse_pose(io.read_json(path), file=path)


def write_intrinsics(path: str | Path, K: np.ndarray, width: int, height: int) -> None:
    """Write ``{"width", "height", "K"}`` atomically (what :func:`read_intrinsics` reads)."""
    io.atomic_write_json(path, {"width": int(width), "height": int(height),
                                "K": [[float(x) for x in row] for row in np.asarray(K)]})


def write_pose(path: str | Path, T_world_cam: np.ndarray) -> None:
    """Write ``{"T_world_cam": 4x4}`` atomically (what :func:`read_pose` reads)."""
    io.atomic_write_json(path, {"T_world_cam": [[float(x) for x in row] for row in np.asarray(T_world_cam)]})


def read_camera_files(intrinsics: str | Path | None, T_world_cam: str | Path | None
                      ) -> tuple[np.ndarray | None, tuple[int, int] | None, np.ndarray | None]:
    """(K, (width, height) of K, T_world_cam) from the optional intrinsics and ``T_world_cam`` files."""
    K = K_size = None
    if intrinsics is not None:
        K, kw, kh = read_intrinsics(intrinsics)
        K_size = (kw, kh)
    T = read_pose(T_world_cam) if T_world_cam is not None else None
    return K, K_size, T
