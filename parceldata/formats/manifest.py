"""The one builder of ``dataset.json`` (the manifest, ``datasets/README.md``), used by the generator,
the importers, ``split``/``merge`` and the toy datasets of :mod:`parceldata.testing`.

Reading and writing the file is :func:`parceldata.io.read_manifest` / :func:`parceldata.io.write_manifest`;
this module decides what goes in it, so that every producer writes the same shape:

- ``absent_fields``: the parcel fields that are null in every parcel, dotted for the nested ones
  (``grasp.point_cam``); a nested field is listed only when its parent is present somewhere. With no
  parcel at all nothing is listed (nothing is known to be absent);
- ``code_version``: :data:`CODE_VERSION`, ``"parceldata <version>"``;
- ``counts.per_category``: every category, in the order of ``categories``, zeros included;
- ``splits``: in the order train, val, test, then any other split by name.

The generator streams per-scene summaries from its workers instead of re-reading the scenes, so the
totals come in a :class:`Totals` that both :meth:`Totals.add_scene` and :meth:`Totals.add` fill.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from parceldata import __version__, io, records
from parceldata.schema import (
    CATEGORIES,
    FORMAT_NAME,
    FORMAT_VERSION,
    Counts,
    Manifest,
    Parcel,
    Scene,
    Source,
    default_categories,
)

CODE_VERSION = f"parceldata {__version__}"

# The nullable parcel fields, and the nullable fields of the nested records, in schema order.
NULLABLE_FIELDS = ("amodal_mask", "sorting_face", "occlusion_degree", "keypoints", "grasp", "size_m",
                   "pose_world", "support", "disturbance_if_removed", "safe_to_pick")
NESTED_FIELDS = {"sorting_face": ("complete", "normal_cam", "normal_world"),
                 "grasp": ("point_cam", "normal_cam", "euler_deg")}
ALL_FIELDS = tuple(f for name in NULLABLE_FIELDS for f in (name, *(f"{name}.{s}" for s in NESTED_FIELDS.get(name, ()))))


def present_fields(parcels: Iterable[Parcel]) -> tuple[str, ...]:
    """The fields of :data:`ALL_FIELDS` that are not null in at least one of ``parcels``."""
    present: set[str] = set()
    for p in parcels:
        for name in NULLABLE_FIELDS:
            v = getattr(p, name)
            if v is None:
                continue
            present.add(name)
            present.update(f"{name}.{s}" for s in NESTED_FIELDS.get(name, ()) if getattr(v, s) is not None)
    return tuple(f for f in ALL_FIELDS if f in present)


def absent_fields(present: Iterable[str], n_parcels: int) -> tuple[str, ...]:
    """The complement of ``present``: a nested field only when its parent is present; () without parcels."""
    if n_parcels == 0:
        return ()
    present = set(present)
    return tuple(f for f in ALL_FIELDS if f not in present and ("." not in f or f.split(".", 1)[0] in present))


@dataclass
class Totals:
    """What the manifest counts, summed over the scenes."""

    scenes: int = 0
    parcels: int = 0
    resamples: int = 0  # scenes the generator rejected and drew again (sim.attempts - 1)
    per_category: Counter = field(default_factory=Counter)
    present: set[str] = field(default_factory=set)

    def add(self, *, parcels: int, per_category: Mapping[str, int], resamples: int,
            present: Iterable[str]) -> None:
        """Add one scene's summary."""
        self.scenes += 1
        self.parcels += int(parcels)
        self.resamples += int(resamples)
        self.per_category.update(dict(per_category))
        self.present.update(present)

    def add_scene(self, scene: Scene) -> None:
        """Add a scene record."""
        self.add(parcels=len(scene.parcels), per_category=Counter(p.category for p in scene.parcels),
                 resamples=scene.sim.attempts - 1 if scene.sim is not None else 0,
                 present=present_fields(scene.parcels))


def build_manifest(*, name: str, kind: str, config: Mapping[str, Any], splits: Mapping[str, list[str]],
                   totals: Totals) -> Manifest:
    """The manifest of a dataset whose scenes are listed in ``splits`` and summed in ``totals``.

    ``kind`` is ``synth``, ``import``, ``merge`` or ``split``; ``config`` is the resolved config that
    made it (hashed into ``source.config_hash``).
    """
    config = records.to_dict(dict(config))
    n_scenes = sum(len(v) for v in splits.values())
    per_cat = {c: int(totals.per_category.get(c, 0)) for c in CATEGORIES}
    return Manifest(format=FORMAT_NAME, format_version=FORMAT_VERSION, name=name,
                    categories=default_categories(),
                    splits={k: list(v) for k, v in sorted(splits.items(), key=lambda kv: io.split_key(kv[0]))},
                    counts=Counts(scenes=n_scenes, parcels=totals.parcels, per_category=per_cat,
                                  resamples=totals.resamples),
                    source=Source(kind=kind, config=config, config_hash=io.config_hash(config)),
                    code_version=CODE_VERSION, absent_fields=absent_fields(totals.present, totals.parcels))


def write_manifest_for(root: str | Path, *, name: str, kind: str, config: Mapping[str, Any],
                       splits: Mapping[str, list[str]]) -> Manifest:
    """Build the manifest of the scenes in ``root`` listed in ``splits`` (re-read from their
    ``scene.json``) and write it atomically; returns it."""
    root = Path(root)
    totals = Totals()
    for ids in splits.values():
        for sid in ids:
            totals.add_scene(io.load_scene_record(root, sid))
    manifest = build_manifest(name=name, kind=kind, config=config, splits=splits, totals=totals)
    io.write_manifest(root, manifest)
    return manifest
