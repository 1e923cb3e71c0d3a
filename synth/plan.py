"""Planning a generation run: the split of each scene, its seed, and the shards of the scenes to make.

Scene ``index`` has id ``f"{index:06d}"`` and the seed :mod:`parceldata.synth.seeds` derives from
``(base seed, split, index)``; the plan depends only on the run spec and the scene count.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

from parceldata.synth.seeds import assign_splits, scene_seed
from parceldata.synth.shard import RunSpec, SceneTask, scene_id_of

MAX_SHARD = 32  # scenes per worker process, at most


def plan_splits(n_scenes: int, spec: RunSpec) -> list[str]:
    return assign_splits(n_scenes, spec.split_fractions)


def task_of(index: int, split: str, spec: RunSpec) -> SceneTask:
    return SceneTask(index=index, scene_id=scene_id_of(index), split=split,
                     seed=scene_seed(spec.base_seed, split, index))


def shard_size_for(todo: int, workers: int) -> int:
    """About 4 shards per worker for short runs (load balance), at most ``MAX_SHARD`` scenes each."""
    return max(1, min(MAX_SHARD, math.ceil(todo / max(1, 4 * workers))))




def shards(n_scenes: int, splits: list[str], done: bytearray, spec: RunSpec, size: int
           ) -> Iterator[list[SceneTask]]:
    """The scenes not yet ``done``, in index order, as shards of at most ``size`` tasks."""
    batch: list[SceneTask] = []
    for i in range(n_scenes):
        if not done[i]:
            batch.append(task_of(i, splits[i], spec))
            if len(batch) == size:
                yield batch
                batch = []
    if batch:
        yield batch
