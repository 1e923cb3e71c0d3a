"""The dataset writer of every importer: checks the output folder, writes each capture as a scene
atomically, and finally the manifest (:mod:`parceldata.formats.manifest`)."""

from __future__ import annotations

import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from parceldata import io, records
from parceldata.derive import DeriveConfig
from parceldata.errors import AnnotationError, ParcelDataError
from parceldata.formats.manifest import write_manifest_for
from parceldata.importers.capture import Capture, build_scene, scene_id_of
from parceldata.schema import Manifest, Scene


def prepare_out(out: Path, *, append: bool) -> io.Dataset | None:
    """Check the output folder: new or empty (returns None), or an existing dataset when appending."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParcelDataError("output exists and is not a folder", file=out)
    if out.is_dir() and any(out.iterdir()):
        if (out / io.MANIFEST).is_file():
            if append:
                return io.Dataset(out)
            raise ParcelDataError("output folder already holds a dataset", file=out,
                                  hint="pass --append to add scenes to it, or choose a new --out")
        raise ParcelDataError("output folder is not empty and is not a ParcelData dataset", file=out,
                              hint="choose a new or empty --out folder")
    return None


class ImportWriter:
    """Writes captures as scenes of a new (or, with ``append``, an existing imported) dataset."""

    def __init__(self, out: str | Path, *, importer: str, options: dict[str, Any], seed: int,
                 split: str = "train", append: bool = False, cfg: DeriveConfig | None = None) -> None:
        self.out = Path(out)
        self.existing = prepare_out(self.out, append=append)
        self.cfg = cfg or DeriveConfig()
        self.rng = np.random.default_rng(seed)  # the one generator of this import (RANSAC draws)
        self.split = split
        self.splits: dict[str, list[str]] = {}
        self.taken: set[str] = set()
        self.sources: list[dict[str, Any]] = []
        if self.existing is not None:
            self.splits = {k: list(v) for k, v in self.existing.manifest.splits.items()}
            self.taken = {s for v in self.splits.values() for s in v}
            prev = self.existing.manifest.source
            self.sources = list(prev.config.get("imports", [prev.config])) if prev.kind == "import" else [
                {"previous": records.to_dict(prev)}]
        self.config = {"importer": importer, "options": options, "seed": seed, "split": split,
                       "derive": asdict(self.cfg)}
        self.n_scenes = 0
        self.n_parcels = 0

    def new_scene_id(self, stem: str) -> str:
        return scene_id_of(stem, self.taken)

    def add(self, cap: Capture) -> Scene:
        scene, arrays = build_scene(cap, self.rng, self.cfg, self.split)
        io.write_scene(self.out, scene, arrays)
        self.splits.setdefault(self.split, []).append(scene.scene_id)
        self.n_scenes += 1
        self.n_parcels += len(scene.parcels)
        return scene

    def finish(self, name: str | None = None) -> Manifest:
        if self.n_scenes == 0 and self.existing is None:
            shutil.rmtree(self.out / io.SCENES_DIR, ignore_errors=True)
            raise AnnotationError("nothing was imported: no annotated image found", file=self.out,
                                  hint="check the source folder and the file patterns")
        config = {"imports": self.sources + [self.config]} if self.sources else self.config
        return write_manifest_for(self.out, name=name or self.out.name, kind="import", config=config,
                                  splits=self.splits)
