"""All file I/O of the ParcelData format in one place (as bop_toolkit's ``inout.py``).

Data becomes typed arrays and records at this boundary; errors name the file and the field.
Writes are atomic: a scene is written into a hidden temporary folder and renamed into place, and
every JSON file is written to a temporary file and renamed, so a reader never sees half a scene and
an interrupted run leaves nothing that looks finished.

Layout (datasets/README.md has the full spec)::

    DIR/dataset.json
    DIR/scenes/<scene_id>/{rgb.png, depth.png, depth_clean.png, instances.png, regions.png, scene.json}
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from parceldata import records, schema
from parceldata.errors import FormatError, ParcelDataError
from parceldata.schema import Manifest, Scene

MANIFEST = "dataset.json"
SCENES_DIR = "scenes"
SCENE_JSON = "scene.json"
_TMP_PREFIX = ".tmp-"
_SCENE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")
# zlib's run-length strategy (Z_RLE) after PNG's row filters: measured on default 640x480 scenes it
# writes the five images of a scene in about 60 % of the time (51 against 83 ms) of level 3's default strategy, and
# smaller (the noisy RGB about 12 % smaller, the depth 4 % larger, the label maps less than half).
# Lossless either way; the same array always gives the same bytes.
_PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 3, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]


# --------------------------------------------------------------------------------------- JSON ---

def dumps(obj: Any) -> bytes:
    """Canonical JSON bytes: records in field order, 1-space indent, trailing newline."""
    return (json.dumps(records.to_dict(obj), indent=1, ensure_ascii=True, allow_nan=False) + "\n").encode()


def config_hash(config: dict[str, Any]) -> str:
    """sha256 of the sorted-key compact JSON of a config dict."""
    blob = json.dumps(records.to_dict(config), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "sha256:" + hashlib.sha256(blob.encode()).hexdigest()


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, fsync it and rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes 0600 files; datasets are meant to be shared read-only
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: str | Path, obj: Any) -> None:
    atomic_write_bytes(path, dumps(obj))


def read_json(path: str | Path, *, finite: bool = True) -> Any:
    """Parse a UTF-8 JSON file; ``finite`` refuses NaN and Infinity (a caller that checks each entry
    itself, naming it, passes False)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FormatError("file is missing", file=path) from None
    except IsADirectoryError:
        raise FormatError("is a folder, not a JSON file", file=path) from None
    except UnicodeDecodeError as e:
        raise FormatError(f"not UTF-8 text ({e.reason} at byte {e.start})", file=path) from None
    def refuse(name: str) -> None:
        raise FormatError(f"holds {name}; JSON numbers must be finite", file=path,
                          hint="write null for a missing value")

    try:
        return json.loads(text, parse_constant=refuse if finite else None)
    except json.JSONDecodeError as e:
        raise FormatError(f"malformed JSON: {e.msg} at line {e.lineno}, column {e.colno}", file=path) from None


# ----------------------------------------------------------------------------------- images ----

def encode_png(array: np.ndarray) -> bytes:
    """PNG bytes of an (H, W) uint8/uint16 or (H, W, 3) uint8 RGB array (deterministic)."""
    a = np.ascontiguousarray(array)
    if a.ndim == 3:
        if a.shape[2] != 3 or a.dtype != np.uint8:
            raise ValueError(f"colour images must be (H, W, 3) uint8, got {a.shape} {a.dtype}")
        a = a[:, :, ::-1]  # RGB -> OpenCV's BGR
    elif a.ndim != 2 or a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"single-channel images must be (H, W) uint8 or uint16, got {a.shape} {a.dtype}")
    ok, buf = cv2.imencode(".png", a, _PNG_PARAMS)
    if not ok:
        raise ValueError("OpenCV could not encode the PNG")
    return buf.tobytes()


def write_png(path: str | Path, array: np.ndarray) -> None:
    atomic_write_bytes(path, encode_png(array))


def read_image(path: str | Path, *, field: str, kind: str, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read and check one image of a scene.

    ``kind`` is one of ``rgb`` ((H, W, 3) uint8, returned as RGB), ``depth`` ((H, W) uint16 mm),
    ``instances`` ((H, W) uint16) or ``regions`` ((H, W) uint8). A file that is missing, truncated,
    corrupt or of the wrong dtype/size raises FormatError naming ``path`` and ``field``.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError("file is missing", file=path, field=field) from None
    except IsADirectoryError:
        raise FormatError("is a folder, not an image file", file=path, field=field) from None
    if path.suffix.lower() == ".png" and not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise FormatError("not a PNG file (bad signature)", file=path, field=field)
    if path.suffix.lower() == ".png" and not data.rstrip(b"\x00").endswith(b"IEND\xaeB`\x82"):
        raise FormatError("truncated PNG (no IEND chunk)", file=path, field=field,
                          hint="the file was cut short; re-export or re-generate it")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FormatError("corrupt or unreadable image", file=path, field=field)
    if kind == "rgb":
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        if img.ndim != 3 or img.dtype != np.uint8:
            raise FormatError(f"RGB must be 8-bit colour, got {img.dtype} with shape {img.shape}",
                              file=path, field=field)
        if img.shape[2] == 4:
            img = img[:, :, :3]
        img = np.ascontiguousarray(img[:, :, ::-1])
    elif kind == "depth":
        if img.ndim != 2:
            raise FormatError(f"depth must be single-channel, got shape {img.shape}", file=path, field=field)
        if img.dtype != np.uint16:
            raise FormatError(f"depth must be 16-bit in millimetres, got {img.dtype}", file=path, field=field,
                              hint="save depth as uint16 PNG in mm with 0 = no reading; "
                                   "an 8-bit depth image has lost its range")
    elif kind == "instances":
        if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
            raise FormatError(f"instance ids must be a single-channel 16-bit PNG, got {img.dtype} {img.shape}",
                              file=path, field=field)
        img = img.astype(np.uint16)
    elif kind == "regions":
        if img.ndim != 2 or img.dtype != np.uint8:
            raise FormatError(f"regions must be a single-channel 8-bit PNG, got {img.dtype} {img.shape}",
                              file=path, field=field)
    else:
        raise ValueError(kind)
    if shape is not None and img.shape[:2] != tuple(shape):
        raise FormatError(f"size {img.shape[1]}x{img.shape[0]} does not match the camera's "
                          f"{shape[1]}x{shape[0]}", file=path, field=field)
    return img


def content_hash(files: list[str | Path] | tuple[str | Path, ...], extra: bytes = b"") -> str:
    """``sha256:<hex>`` over the contents of ``files`` in order (not their names or places) and
    ``extra``: the same capture copied elsewhere hashes the same. The duplicate check of import and
    merge (``scene.json`` ``source.content_hash``)."""
    h = hashlib.sha256()
    for f in files:
        h.update(hashlib.sha256(Path(f).read_bytes()).digest())
    h.update(hashlib.sha256(extra).digest())
    return "sha256:" + h.hexdigest()


MIN_CAMERA_RANGE_MM = 250  # no RGB-D camera of this field reads nearer (RealSense D435 about 300 mm)


def check_depth_units(depth: np.ndarray, *, path: str | Path, field: str = "depth") -> None:
    """Refuse a depth map that is plainly not in millimetres (metres or centimetres written as
    uint16) or that holds no reading at all. No RGB-D camera of this field reads nearer than
    :data:`MIN_CAMERA_RANGE_MM`."""
    valid = depth[depth > 0]
    if not valid.size:
        raise FormatError("depth holds no reading at all (every pixel is 0)", file=path, field=field,
                          hint="check the export of the depth images; 0 means no reading")
    med = float(np.median(valid))
    if med < MIN_CAMERA_RANGE_MM:
        raise FormatError(f"depth median {med:.0f} is below {MIN_CAMERA_RANGE_MM} mm, nearer than any depth "
                          "camera reads: the depth looks like metres or "
                          "centimetres, not millimetres", file=path, field=field,
                          hint="save depth as uint16 millimetres, or pass the right --depth-scale")


# ----------------------------------------------------------------------------------- scenes ----

@dataclass(frozen=True)
class SceneArrays:
    """The images of one scene, checked and typed."""

    rgb: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray | None  # (H, W) uint16 mm, 0 = no reading (sensor-like)
    depth_clean: np.ndarray | None  # (H, W) uint16 mm, noise-free
    instances: np.ndarray  # (H, W) uint16, 0 = background, else instance_id
    regions: np.ndarray  # (H, W) uint8: 0 background, 1 pickable, 2 unpickable


def check_scene_id(scene_id: str) -> str:
    if not isinstance(scene_id, str) or not _SCENE_ID.match(scene_id):
        raise FormatError(f"scene id {scene_id!r} is not a safe folder name (letters, digits, _ . -)")
    return scene_id


def safe_join(root: str | Path, rel: Any, *, base: str | Path | None = None, file: str | Path | None = None,
              field: str | None = None, folder: str = "folder",
              error: type[ParcelDataError] = FormatError) -> Path:
    """``base / rel`` (``base`` defaults to ``root``) resolved, symlinks followed, refused unless it
    lies inside ``root``.

    ``rel`` comes from a file (``file``, ``field``): absolute paths, drive letters, NUL bytes and ``..``
    that escape ``root`` are refused; Windows separators are accepted. ``folder`` names ``root`` in the
    messages ("source folder"); ``error`` is the error type raised (an importer passes AnnotationError).
    """
    root_r = Path(root).resolve()
    if not isinstance(rel, str) or not rel.strip():
        raise error(f"expected a relative file path, got {rel!r:.60}", file=file, field=field)
    if "\x00" in rel:
        raise error("path contains a NUL byte", file=file, field=field)
    norm = rel.replace("\\", "/")
    if norm.startswith("/") or os.path.isabs(norm) or re.match(r"^[A-Za-z]:", norm):
        raise error(f"absolute path {rel!r} refused: paths must be relative to the {folder} {root_r}",
                    file=file, field=field)
    p = (Path(root_r if base is None else base) / norm).resolve()
    if p != root_r and root_r not in p.parents:
        raise error(f"path {rel!r} escapes the {folder} {root_r}", file=file, field=field,
                    hint=f"paths must stay inside the {folder}")
    return p


def scene_dir(root: str | Path, scene_id: str) -> Path:
    return Path(root) / SCENES_DIR / check_scene_id(scene_id)


def write_scene(root: str | Path, scene: Scene, arrays: SceneArrays) -> Path:
    """Write a whole scene atomically: into ``scenes/.tmp-<id>-*`` then renamed to ``scenes/<id>``.

    An existing finished scene of the same id is replaced.
    """
    final = scene_dir(root, scene.scene_id)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{_TMP_PREFIX}{scene.scene_id}-", dir=final.parent))
    try:
        files = scene.files
        h, w = arrays.rgb.shape[:2]
        if (scene.camera.width, scene.camera.height) != (w, h):
            raise ValueError(f"scene {scene.scene_id}: camera {scene.camera.width}x{scene.camera.height} "
                             f"but RGB {w}x{h}")
        outputs: list[tuple[str | None, np.ndarray | None]] = [
            (files.rgb, arrays.rgb), (files.depth, arrays.depth), (files.depth_clean, arrays.depth_clean),
            (files.instances, arrays.instances), (files.regions, arrays.regions)]
        for rel, arr in outputs:
            if (rel is None) != (arr is None):
                raise ValueError(f"scene {scene.scene_id}: file {rel!r} and its array disagree on presence")
            if rel is not None:
                (tmp / rel).write_bytes(encode_png(arr))
        (tmp / SCENE_JSON).write_bytes(dumps(scene))
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        if final.exists():
            old = final.with_name(f"{_TMP_PREFIX}old-{scene.scene_id}")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        os.chmod(final, 0o755)
        return final
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def clean_partial(root: str | Path) -> int:
    """Remove temporary folders/files a killed run left behind; return how many."""
    n = 0
    for base in (Path(root), Path(root) / SCENES_DIR):
        if not base.is_dir():
            continue
        for p in base.iterdir():
            if p.name.startswith(_TMP_PREFIX):
                shutil.rmtree(p) if p.is_dir() else p.unlink()
                n += 1
    return n


def finished_scene_ids(root: str | Path) -> list[str]:
    """Scene ids whose folder is complete (renamed into place), sorted."""
    d = Path(root) / SCENES_DIR
    if not d.is_dir():
        return []
    return sorted(p.name for p in d.iterdir()
                  if p.is_dir() and not p.name.startswith(_TMP_PREFIX) and (p / SCENE_JSON).is_file())


def load_scene_record(root: str | Path, scene_id: str) -> Scene:
    path = scene_dir(root, scene_id) / SCENE_JSON
    data = read_json(path)
    _check_version(data, path, "scene")
    scene = records.from_dict(Scene, data, file=str(path), path="scene")
    if scene.scene_id != scene_id:
        raise FormatError(f"scene_id {scene.scene_id!r} does not match its folder {scene_id!r}",
                          file=path, field="scene.scene_id")
    return scene


def load_scene_arrays(root: str | Path, scene: Scene, *, need: tuple[str, ...] | None = None) -> SceneArrays:
    """Read a scene's images (all, or those named in ``need``), checking dtype and size."""
    d = scene_dir(root, scene.scene_id)
    jpath = d / SCENE_JSON
    shape = (scene.camera.height, scene.camera.width)
    want = set(need) if need is not None else {"rgb", "depth", "depth_clean", "instances", "regions"}

    def read(name: str, kind: str) -> np.ndarray | None:
        rel = getattr(scene.files, name)
        if rel is None or name not in want:
            return None
        path = safe_join(d, rel, file=jpath, field=f"scene.files.{name}")
        return read_image(path, field=f"files.{name}", kind=kind, shape=shape)

    rgb = read("rgb", "rgb")
    return SceneArrays(
        rgb=rgb if rgb is not None else np.zeros((*shape, 3), np.uint8),
        depth=read("depth", "depth"), depth_clean=read("depth_clean", "depth"),
        instances=_or_zeros(read("instances", "instances"), shape, np.uint16),
        regions=_or_zeros(read("regions", "regions"), shape, np.uint8))


def _or_zeros(a: np.ndarray | None, shape: tuple[int, int], dtype: type) -> np.ndarray:
    return a if a is not None else np.zeros(shape, dtype)


# --------------------------------------------------------------------------------- datasets ----

_MAKE_ONE = "check the path, or create a dataset with `parceldata generate` or `parceldata import`"


class NotADatasetError(FormatError):
    """The folder a command was given holds no ParcelData dataset: one message for every command."""


def write_manifest(root: str | Path, manifest: Manifest) -> None:
    atomic_write_json(Path(root) / MANIFEST, manifest)


def read_manifest(root: str | Path) -> Manifest:
    root = Path(root)
    path = root / MANIFEST
    if not root.is_dir():
        what = "not a folder" if root.exists() else "no such folder"
        raise NotADatasetError(f"{what}: this is not a ParcelData dataset", file=root, hint=_MAKE_ONE)
    if not path.is_file():
        raise NotADatasetError("no dataset.json: this is not a ParcelData dataset", file=root, hint=_MAKE_ONE)
    data = read_json(path)
    _check_version(data, path, "dataset")
    return records.from_dict(Manifest, data, file=str(path), path="dataset")


def _check_version(data: object, path: Path, prefix: str) -> None:
    """Refuse another format version before the field checks (a version 1 record lacks version 2's
    fields, and "is missing" would hide the reason)."""
    if isinstance(data, dict) and "format_version" in data:
        err = schema.version_error(data["format_version"])
        if err:
            raise FormatError(err, file=path, field=f"{prefix}.format_version")


class Dataset:
    """Read access to a ParcelData dataset folder."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.manifest = read_manifest(self.root)

    @property
    def scene_ids(self) -> list[str]:
        """All scene ids, in split order (train, val, test, others) and then as listed."""
        out: list[str] = []
        for name in sorted(self.manifest.splits, key=split_key):
            out.extend(self.manifest.splits[name])
        return out

    def split(self, name: str) -> list[str]:
        if name not in self.manifest.splits:
            raise FormatError(f"no split {name!r}; this dataset has {sorted(self.manifest.splits)}",
                              file=self.root / MANIFEST, field="splits")
        return list(self.manifest.splits[name])

    def scene(self, scene_id: str) -> Scene:
        return load_scene_record(self.root, scene_id)

    def arrays(self, scene: Scene, need: tuple[str, ...] | None = None) -> SceneArrays:
        return load_scene_arrays(self.root, scene, need=need)

    def scenes(self, split: str | None = None) -> Iterator[Scene]:
        for sid in (self.split(split) if split else self.scene_ids):
            yield self.scene(sid)

    def __len__(self) -> int:
        return len(self.scene_ids)


def split_key(name: str) -> tuple[int, str]:
    order = {"train": 0, "val": 1, "test": 2}
    return (order.get(name, 3), name)
