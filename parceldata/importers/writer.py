"""The dataset writer of every importer: checks the output folder, writes each capture as a scene
atomically, and finally the manifest (:mod:`parceldata.formats.manifest`)."""

from __future__ import annotations

import contextlib
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from parceldata import io, records
from parceldata.derive import DeriveConfig
from parceldata.errors import AnnotationError, ParcelDataError
from parceldata.formats.manifest import write_manifest_for
from parceldata.importers.capture import Capture, build_scene, content_hash, scene_id_of
from parceldata.schema import Manifest, Scene


def prepare_out(out: Path, *, append: bool) -> io.Dataset | None:
    """Check the output folder: new or empty (returns None), or an existing imported dataset when
    appending (a generated one is refused: merge makes a new dataset of both)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParcelDataError("output exists and is not a folder", file=out)
    if out.is_dir() and any(out.iterdir()):
        if (out / io.MANIFEST).is_file():
            if append:
                ds = io.Dataset(out)
                kind = ds.manifest.source.kind
                generated = kind == "synth" or any(ds.scene(sid).seed is not None for sid in ds.scene_ids)
                if generated:
                    what = "a generated dataset" if kind == "synth" else f"a {kind} dataset with generated scenes"
                    raise ParcelDataError(
                        f"--append adds to imported datasets only; this is {what}", file=out / io.MANIFEST,
                        field="source.kind",
                        hint=f"import into a new folder, then combine them: parceldata merge {out} NEW --out "
                             "MERGED")
                return ds
            raise ParcelDataError("output folder already holds a dataset", file=out,
                                  hint="pass --append to add scenes to it, or choose a new --out")
        raise ParcelDataError("output folder is not empty and is not a ParcelData dataset", file=out,
                              hint="choose a new or empty --out folder")
    return None


class ImportWriter:
    """Writes captures as scenes of a new (or, with ``append``, an existing imported) dataset.

    Each scene records its source files and their content hash (``scene.json`` ``source``); a
    capture whose hash is already in the dataset, or earlier in this import, is refused unless
    ``allow_duplicates``. Used as a context manager, a failed import removes the scenes it wrote."""

    def __init__(self, out: str | Path, *, importer: str, options: dict[str, Any], seed: int,
                 split: str | None = None, append: bool = False, cfg: DeriveConfig | None = None,
                 allow_duplicates: bool = False) -> None:
        self.out = Path(out)
        self.existed = self.out.exists()
        self.existing = prepare_out(self.out, append=append)
        self.importer = importer
        self.cfg = cfg or DeriveConfig()
        self.rng = np.random.default_rng(seed)  # the one generator of this import (RANSAC draws)
        self.split = split or "train"
        self.allow_duplicates = allow_duplicates
        self.splits: dict[str, list[str]] = {}
        self.taken: set[str] = set()
        self.sources: list[dict[str, Any]] = []
        self.hashes: dict[str, str] = {}  # content hash -> scene id
        self.written: list[str] = []
        self.before = (0, 0)
        if self.existing is not None:
            self.splits = {k: list(v) for k, v in self.existing.manifest.splits.items()}
            self.taken = {s for v in self.splits.values() for s in v}
            prev = self.existing.manifest.source
            self.sources = list(prev.config.get("imports", [prev.config])) if prev.kind == "import" else [
                {"previous": records.to_dict(prev)}]
            for sid in self.existing.scene_ids:
                sc = self.existing.scene(sid)
                if sc.source is not None:
                    self.hashes.setdefault(sc.source.content_hash, sid)
            self.before = (self.existing.manifest.counts.scenes, self.existing.manifest.counts.parcels)
        self.config = {"importer": importer, "options": options, "seed": seed, "split": split,
                       "derive": asdict(self.cfg), "allow_duplicates": allow_duplicates}
        self.n_scenes = 0
        self.n_parcels = 0
        self.empty_masks = 0

    def __enter__(self) -> ImportWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self.rollback()

    def rollback(self) -> None:
        """Remove the scenes this import wrote (and the output folder, if it made it and left it empty)."""
        for sid in self.written:
            shutil.rmtree(io.scene_dir(self.out, sid), ignore_errors=True)
        self.written.clear()
        if self.existing is None:
            with contextlib.suppress(OSError):
                (self.out / io.SCENES_DIR).rmdir()
        if not self.existed:
            with contextlib.suppress(OSError):
                self.out.rmdir()

    def new_scene_id(self, stem: str) -> str:
        return scene_id_of(stem, self.taken)

    def add(self, cap: Capture) -> Scene:
        digest = content_hash(cap.source_files, cap.source_extra)
        first = self.hashes.get(digest)
        if first is not None and not self.allow_duplicates:
            raise ParcelDataError(
                f"this capture is already in the dataset as scene {first} (same content hash {digest[:19]}...)",
                file=cap.source_file, hint="nothing was imported; pass --allow-duplicates to import it again")
        split = cap.split or self.split
        scene, arrays = build_scene(cap, self.rng, self.cfg, split, importer=self.importer, content=digest)
        io.write_scene(self.out, scene, arrays)
        self.written.append(scene.scene_id)
        self.hashes.setdefault(digest, scene.scene_id)
        self.splits.setdefault(split, []).append(scene.scene_id)
        self.n_scenes += 1
        self.n_parcels += len(scene.parcels)
        return scene

    def finish(self, name: str | None = None) -> Manifest:
        if self.n_scenes == 0 and self.existing is None:
            shutil.rmtree(self.out / io.SCENES_DIR, ignore_errors=True)
            raise AnnotationError("nothing was imported: no annotated image found", file=self.out,
                                  hint="check the source folder and the file patterns")
        config = {"imports": self.sources + [self.config]} if self.sources else self.config
        self.manifest = write_manifest_for(self.out, name=name or self.out.name, kind="import", config=config,
                                           splits={k: v for k, v in self.splits.items() if v})
        return self.manifest

    def summary(self, **extra: Any) -> dict[str, Any]:
        """What the import added and, when it appended, what the dataset now holds."""
        out: dict[str, Any] = {"scenes": self.n_scenes, "parcels": self.n_parcels}
        out.update(extra)
        if self.empty_masks:
            out["empty masks skipped"] = self.empty_masks
        out["absent fields"] = len(self.manifest.absent_fields)
        if self.existing is not None:
            out["total scenes"] = self.manifest.counts.scenes
            out["total parcels"] = self.manifest.counts.parcels
        return out
