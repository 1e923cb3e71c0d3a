"""Dataset housekeeping: ``split`` (deterministic, by scene, stratified) and ``merge`` (re-indexed).

Both write only through :mod:`parceldata.io` (atomic JSON writes; scene folders copied into a
temporary folder and renamed), and both record what they did in the manifest's ``source``.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from parceldata import io, records
from parceldata.errors import ParcelDataError
from parceldata.formats.manifest import write_manifest_for
from parceldata.schema import SPLITS, Scene


def parse_ratios(text: str) -> tuple[float, float, float]:
    """``"0.8,0.1,0.1"`` -> (train, val, test) shares; they must be >= 0 and sum to 1."""
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ParcelDataError(f"--ratios {text!r} must be three numbers like 0.8,0.1,0.1", field="--ratios") from None
    if len(vals) != 3 or any(not np.isfinite(v) or v < 0 for v in vals) or abs(sum(vals) - 1) > 1e-6:
        raise ParcelDataError(f"--ratios {text!r} must be three shares >= 0 that sum to 1", field="--ratios")
    return vals  # type: ignore[return-value]


def allocate(n: int, ratios: tuple[float, ...]) -> list[int]:
    """Split ``n`` items by ``ratios`` with the largest-remainder method (ties: the earlier split)."""
    raw = np.asarray(ratios, dtype=np.float64) * n
    counts = np.floor(raw).astype(int)
    rest = n - int(counts.sum())
    order = sorted(range(len(ratios)), key=lambda i: (-(raw[i] - counts[i]), i))
    for i in order[:rest]:
        counts[i] += 1
    return [int(c) for c in counts]


def stratum(scene: Scene) -> tuple[str, str]:
    """The stratification key: (layout, condition suite)."""
    return (scene.conditions.layout, scene.conditions.suite)


def assign_splits(scenes: list[Scene], ratios: tuple[float, float, float], seed: int) -> dict[str, list[str]]:
    """Deterministic split by scene, stratified by layout and condition.

    Within each stratum (in sorted order) the sorted scene ids are shuffled with one generator made
    from ``seed`` and cut by :func:`allocate`; the result does not depend on the input order.
    """
    rng = np.random.default_rng(seed)
    groups: dict[tuple[str, str], list[str]] = {}
    for s in scenes:
        groups.setdefault(stratum(s), []).append(s.scene_id)
    out: dict[str, list[str]] = {name: [] for name in SPLITS}
    for key in sorted(groups):
        ids = sorted(groups[key])
        perm = [ids[i] for i in rng.permutation(len(ids))]
        counts = allocate(len(ids), ratios)
        start = 0
        for name, c in zip(SPLITS, counts):
            out[name].extend(perm[start:start + c])
            start += c
    return {k: sorted(v) for k, v in out.items() if v}


def split_dataset(root: str | Path, ratios: tuple[float, float, float], seed: int) -> dict[str, list[str]]:
    """Re-split the dataset at ``root`` in place: each scene.json's ``split`` and dataset.json."""
    ds = io.Dataset(root)
    scenes = [ds.scene(sid) for sid in ds.scene_ids]
    if not scenes:
        raise ParcelDataError("the dataset has no scenes to split", file=Path(root) / io.MANIFEST)
    splits = assign_splits(scenes, ratios, seed)
    where = {sid: name for name, ids in splits.items() for sid in ids}
    for s in scenes:
        if s.split != where[s.scene_id]:
            io.atomic_write_json(io.scene_dir(root, s.scene_id) / io.SCENE_JSON,
                                 dataclasses.replace(s, split=where[s.scene_id]))
    m = ds.manifest
    config = {"operation": "split", "ratios": list(ratios), "seed": seed, "stratified_by": ["layout", "suite"],
              "parent": records.to_dict(m.source)}
    write_manifest_for(Path(root), name=m.name, kind="split", config=config, splits=splits)
    return splits


def scene_content_hash(root: Path, scene: Scene) -> str:
    """The identity of a scene for the duplicate check: an imported scene's recorded
    ``source.content_hash`` (its source files), else the hash of its own image files."""
    if scene.source is not None:
        return scene.source.content_hash
    src = io.scene_dir(root, scene.scene_id)
    rels = [scene.files.rgb, scene.files.depth, scene.files.depth_clean, scene.files.instances, scene.files.regions]
    return io.content_hash([io.safe_join(src, r, file=src / io.SCENE_JSON, field="files") for r in rels if r])


def find_duplicates(dss: list[io.Dataset]) -> tuple[str, str, str] | None:
    """The first scene that repeats an earlier one, as (earlier, later, hash) of ``DIR/scenes/ID``."""
    seen: dict[str, str] = {}
    for ds in dss:
        for sid in ds.scene_ids:
            h = scene_content_hash(ds.root, ds.scene(sid))
            where = f"{ds.root}/{io.SCENES_DIR}/{sid}"
            if h in seen:
                return seen[h], where, h
            seen[h] = where
    return None


def merge_datasets(sources: list[str | Path], out: str | Path, *, allow_category_mismatch: bool = False,
                   allow_duplicates: bool = False) -> dict[str, Any]:
    """Merge datasets into ``out`` (new or empty), re-indexing scene ids as ``000000``, ``000001``, ...

    Scenes keep their split; instance ids are per scene and kept. Datasets whose category lists
    differ are refused unless ``allow_category_mismatch`` (then every category keeps its name and
    the standard ids are used). A dataset given twice, or a scene that repeats another (same
    content hash, :func:`scene_content_hash`), is refused unless ``allow_duplicates``.
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ParcelDataError("output folder exists and is not empty", file=out, hint="choose a new --out folder")
    dss = [io.Dataset(s) for s in sources]
    if not allow_duplicates:
        roots = [ds.root.resolve() for ds in dss]
        twice = next((r for i, r in enumerate(roots) if r in roots[:i]), None)
        if twice is not None:
            raise ParcelDataError("this dataset is given twice: merging it would repeat every scene", file=twice,
                                  hint="pass --allow-duplicates to merge it with itself anyway")
        dup = find_duplicates(dss)
        if dup is not None:
            raise ParcelDataError(f"{dup[1]} repeats {dup[0]} (same content hash {dup[2][:19]}...)",
                                  file=dup[1], hint="pass --allow-duplicates to keep both")
    cats0 = [(c.id, c.name) for c in dss[0].manifest.categories]
    for ds in dss[1:]:
        cats = [(c.id, c.name) for c in ds.manifest.categories]
        if cats != cats0 and not allow_category_mismatch:
            raise ParcelDataError(f"categories differ: {dss[0].root} has {cats0}, {ds.root} has {cats}",
                                  file=ds.root / io.MANIFEST, field="categories",
                                  hint="pass --allow-category-mismatch to merge by category name")
    out.mkdir(parents=True, exist_ok=True)
    splits: dict[str, list[str]] = {}
    mapping: list[dict[str, str]] = []
    k = 0
    for ds in dss:
        m: dict[str, str] = {}
        for sid in ds.scene_ids:
            scene = ds.scene(sid)
            new_id = f"{k:06d}"
            k += 1
            _copy_scene(ds.root, scene, out, new_id)
            splits.setdefault(scene.split, []).append(new_id)
            m[sid] = new_id
        mapping.append(m)
    config = {"operation": "merge", "sources": [{"path": str(ds.root), "name": ds.manifest.name,
                                                 "source": records.to_dict(ds.manifest.source),
                                                 "scene_ids": mp} for ds, mp in zip(dss, mapping)]}
    if allow_duplicates:
        config["allow_duplicates"] = True
    man = write_manifest_for(out, name=out.name, kind="merge", config=config, splits=splits)
    return {"scenes": man.counts.scenes, "parcels": man.counts.parcels, "sources": len(dss)}


def _copy_scene(src_root: Path, scene: Scene, out: Path, new_id: str) -> None:
    src = io.scene_dir(src_root, scene.scene_id)
    final = io.scene_dir(out, new_id)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{new_id}-", dir=final.parent))
    try:
        for rel in (scene.files.rgb, scene.files.depth, scene.files.depth_clean, scene.files.instances,
                    scene.files.regions):
            if rel is not None:
                dst = tmp / rel
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(io.safe_join(src, rel, file=src / io.SCENE_JSON, field="files"), dst)
        (tmp / io.SCENE_JSON).write_bytes(io.dumps(dataclasses.replace(scene, scene_id=new_id)))
        os.replace(tmp, final)
        os.chmod(final, 0o755)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
