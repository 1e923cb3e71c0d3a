"""The shard contract: what every backend of the generation runner sends to a worker and gets back.

A run is cut into shards (lists of :class:`SceneTask`); a backend runs each with :func:`run_shard`
wherever its workers live (the local process pool of :mod:`parceldata.synth.local_pool`, or Ray
tasks in :mod:`parceldata.synth.ray_backend`) and streams back one :class:`SceneSummary` per scene.
:class:`RunSpec` is what the bytes of a run depend on. Both backends import this module and nothing
of each other, nor of the runner front (:mod:`parceldata.synth.runner`).
"""

from __future__ import annotations

import importlib
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from parceldata import io
from parceldata.formats import manifest as manifest_format
from parceldata.schema import Scene


@dataclass(frozen=True)
class RunSpec:
    """Everything the bytes of a run depend on, besides the code.

    ``config`` is the resolved generator config in JSON types; the manifest records it (with the base
    seed under ``base_seed``) as ``source.config`` and its hash identifies the run. ``cfg`` is the
    object handed to the scene function (a ``parceldata.synth.config.GeneratorConfig``); it must be picklable.
    """

    cfg: Any
    config: dict[str, Any]
    base_seed: int
    split_fractions: dict[str, float]
    name: str = "synth"

    @property
    def source_config(self) -> dict[str, Any]:
        if "base_seed" in self.config:
            raise ValueError("the resolved config must not hold a key 'base_seed'; the runner adds it")
        return {**self.config, "base_seed": int(self.base_seed)}

    @property
    def config_hash(self) -> str:
        return io.config_hash(self.source_config)


@dataclass(frozen=True)
class SceneTask:
    index: int
    scene_id: str
    split: str
    seed: int


@dataclass(frozen=True)
class SceneSummary:
    """What the manifest needs to know of one finished scene."""

    scene_id: str
    split: str
    parcels: int
    per_category: tuple[tuple[str, int], ...]
    resamples: int
    present_fields: tuple[str, ...]  # fields (dotted when nested) not null in at least one parcel

    @staticmethod
    def of(scene: Scene, resamples: int) -> SceneSummary:
        cats = Counter(p.category for p in scene.parcels)
        present = manifest_format.present_fields(scene.parcels)
        return SceneSummary(scene_id=scene.scene_id, split=scene.split, parcels=len(scene.parcels),
                            per_category=tuple(sorted(cats.items())), resamples=int(resamples),
                            present_fields=present)


def scene_id_of(index: int) -> str:
    return f"{index:06d}"


def resolve_scene_fn(path: str) -> Callable[..., Any]:
    """``"package.module:function"`` -> the function (strings travel to workers on any backend)."""
    mod, _, name = path.partition(":")
    if not mod or not name:
        raise ValueError(f"scene function must be 'module:function', got {path!r}")
    fn = importlib.import_module(mod)
    for part in name.split("."):
        fn = getattr(fn, part)
    return fn  # type: ignore[return-value]


def generate_one(out: str | Path, cfg: Any, task: SceneTask, scene_fn: Callable[..., Any],
                 guard: Callable[[], None] | None = None) -> SceneSummary:
    """Generate one scene, check it is the planned one, write it atomically and summarise it.

    ``guard`` runs just before the write; a worker uses it to stop when its run is gone.
    """
    gen = scene_fn(cfg, scene_id=task.scene_id, split=task.split, seed=task.seed)
    scene = gen.scene
    if (scene.scene_id, scene.split, scene.seed) != (task.scene_id, task.split, task.seed):
        raise RuntimeError(f"scene function returned scene {scene.scene_id!r} split {scene.split!r} seed "
                           f"{scene.seed!r} for task {task}")
    if resamples_of(scene) != gen.resamples:
        raise RuntimeError(f"scene {scene.scene_id}: {gen.resamples} resamples but scene.sim says "
                           f"{scene.sim!r}; they must agree (sim.attempts = 1 + resamples)")
    if guard is not None:
        guard()
    io.write_scene(out, scene, gen.arrays)
    return SceneSummary.of(scene, gen.resamples)


def resamples_of(scene: Scene) -> int:
    """Resamples a finished scene needed (``sim.attempts - 1``; 0 without sim metadata)."""
    return scene.sim.attempts - 1 if scene.sim is not None else 0


def run_shard(out: str, cfg: Any, tasks: Sequence[SceneTask], scene_fn: str,
              on_scene: Callable[[SceneSummary], None] | None = None,
              guard: Callable[[], None] | None = None) -> list[SceneSummary]:
    """Generate and write the scenes of one shard, in order; the unit of work of every backend."""
    fn = resolve_scene_fn(scene_fn)
    out_list = []
    for task in tasks:
        s = generate_one(out, cfg, task, fn, guard)
        out_list.append(s)
        if on_scene is not None:
            on_scene(s)
    return out_list
