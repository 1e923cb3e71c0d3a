"""The generation runner: plan, shard, run, resume and write the manifest.

A run writes scene ``index`` (id ``f"{index:06d}"``) from the seed that :mod:`parceldata.synth.seeds` derives
from ``(base seed, split, index)``. Each scene is a pure function of ``(config, seed)`` computed by the
scene function (``parceldata.synth.scene.generate_scene``), so the bytes of every file depend on neither the
worker count, nor the backend, nor the order in which shards finish, nor on interruptions.

Order of writes in ``DIR``::

    .generate.json      the run's identity (config hash); first, atomically; removed when the run completes
    config.yaml         the resolved config (also in the manifest's ``source.config``)
    scenes/<id>/        each one written into a hidden temporary folder and renamed into place
    dataset.json        last, atomically, once every scene is in place

A run killed at any moment (``kill -9``) leaves only finished scene folders and hidden temporary
files; started again with the same command it removes the leftovers, keeps the finished scenes
(after checking that their ``scene.json`` parses and carries the planned seed and split), makes the
missing ones and ends with the same bytes as an uninterrupted run. A folder holding a dataset (or an
interrupted run) of another config is refused.

This module is the runner's front: it checks the arguments, takes the folder, runs the plan on a
backend, shows progress and writes the manifest. The parent holds O(1) state per scene (a split
name and a done flag), aggregates counts as scenes finish, and builds the manifest from the plan.
The other jobs have their own modules:

* :mod:`parceldata.synth.shard`: the shard contract of every backend (``RunSpec``, ``SceneTask``,
  ``SceneSummary``, ``run_shard``);
* :mod:`parceldata.synth.plan`: splits, seeds and shards;
* :mod:`parceldata.synth.folder`: folder identity checks, the lock, the resume check;
* :mod:`parceldata.synth.local_pool`: the local backend (a fresh ``forkserver`` process per shard,
  at most ``workers`` at a time);
* :mod:`parceldata.synth.ray_backend`: the Ray backend.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from parceldata.synth import folder, local_pool, plan, ray_backend
from parceldata.synth.folder import CONFIG_FILE, STATE_FILE
from parceldata.synth.seeds import check_fractions
from parceldata.synth.shard import RunSpec, SceneSummary, SceneTask, run_shard, scene_id_of

from parceldata import io
from parceldata.errors import ParcelDataError
from parceldata.formats import manifest as manifest_format
from parceldata.schema import SPLITS, Manifest

__all__ = ["CONFIG_FILE", "DEFAULT_SCENE_FN", "STATE_FILE", "RunResult", "RunSpec", "SceneSummary", "SceneTask",
           "build_manifest", "generate_dataset", "run_shard"]

DEFAULT_SCENE_FN = "parceldata.synth.scene:generate_scene"


# --------------------------------------------------------------------------------- the run ---

@dataclass
class RunResult:
    out: Path
    scenes: int
    generated: int  # made by this run
    kept: int  # finished by an earlier, interrupted run and kept
    per_split: dict[str, int]
    parcels: int
    per_category: dict[str, int]
    resamples: int
    seconds: float
    manifest: Manifest


class _Totals(manifest_format.Totals):
    """The manifest's totals, fed with the workers' scene summaries."""

    def add_summary(self, s: SceneSummary) -> None:
        self.add(parcels=s.parcels, per_category=dict(s.per_category), resamples=s.resamples,
                 present=s.present_fields)


def build_manifest(spec: RunSpec, splits: list[str], totals: _Totals) -> Manifest:
    by_split: dict[str, list[str]] = {name: [] for name in SPLITS if name in spec.split_fractions}
    for i, s in enumerate(splits):
        by_split[s].append(scene_id_of(i))
    return manifest_format.build_manifest(name=spec.name, kind="synth", config=spec.source_config,
                                          splits=by_split, totals=totals)


def generate_dataset(out: str | Path, spec: RunSpec, n_scenes: int, *, workers: int = 1,
                     backend: str = "local", address: str | None = None, shard_size: int | None = None,
                     scene_fn: str = DEFAULT_SCENE_FN, progress: bool | None = None,
                     log: Callable[[str], None] | None = None) -> RunResult:
    """Generate (or finish) the dataset of ``spec`` with ``n_scenes`` scenes in ``out``.

    ``backend`` is ``"local"`` (``workers`` processes) or ``"ray"`` (the cluster at ``address``, or
    the Ray instance this process already started, or a local one with ``workers`` CPUs).
    ``progress``: a tqdm bar on stderr (None: only when stderr is a terminal).
    """
    t0 = time.perf_counter()
    out = Path(out)
    log = log or (lambda msg: print(msg, file=sys.stderr))
    if n_scenes < 1:
        raise ParcelDataError(f"--scenes must be at least 1, got {n_scenes}", field="scenes")
    if workers < 1:
        raise ParcelDataError(f"--workers must be at least 1, got {workers}", field="workers")
    if backend not in ("local", "ray"):
        raise ParcelDataError(f"unknown backend {backend!r}; use local or ray", field="backend")
    check_fractions(spec.split_fractions)
    if backend == "ray":
        ray_backend.import_ray()  # refuse before touching the folder when the extra is missing
    folder.check_folder(out, spec, n_scenes)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:  # a file on the path, no permission, a read-only filesystem, ...
        raise ParcelDataError(f"cannot create the output folder ({e.strerror or e})", file=out,
                              field="--out", hint="choose another --out") from None
    lock = folder.lock(out)
    try:
        folder.check_folder(out, spec, n_scenes)  # again, now that no other run can change the folder
        io.atomic_write_json(out / STATE_FILE, folder.state_record(spec))
        io.atomic_write_bytes(out / CONFIG_FILE, folder.config_yaml(spec))
        cleaned = io.clean_partial(out)
        if cleaned:
            log(f"removed {cleaned} half-written file(s) or folder(s) of an interrupted run")
        splits = plan.plan_splits(n_scenes, spec)
        done, kept = folder.verify_finished(out, n_scenes, splits, spec, log)
        totals = _Totals()
        for s in kept:
            totals.add_summary(s)
        todo = n_scenes - sum(done)
        if kept:
            log(f"resuming: {len(kept)} scene(s) already finished, {todo} to make")
        if todo:
            # Extending a finished run: its old manifest would list fewer scenes than the folder will hold
            # while this run works (or after it is interrupted); without one, the folder reads as unfinished.
            (out / io.MANIFEST).unlink(missing_ok=True)
        size = shard_size or plan.shard_size_for(todo, workers)

        if todo:
            if backend == "local":
                stream = local_pool.run_local(out, spec, plan.shards(n_scenes, splits, done, spec, size),
                                              workers=workers, scene_fn=scene_fn)
            else:
                stream = ray_backend.run_ray(out, spec, plan.shards(n_scenes, splits, done, spec, size),
                                             workers=workers, address=address, scene_fn=scene_fn)
            bar = _bar(todo, progress)
            lines = _Lines(todo, log) if progress is None and bar.disable else None
            try:
                for s in stream:
                    totals.add_summary(s)
                    bar.update(1)
                    if lines is not None:
                        lines.update()
            finally:
                bar.close()
        manifest = build_manifest(spec, splits, totals)
        io.write_manifest(out, manifest)
        (out / STATE_FILE).unlink(missing_ok=True)
    finally:
        os.close(lock)
    per_split = {k: len(v) for k, v in manifest.splits.items()}
    return RunResult(out=out, scenes=n_scenes, generated=todo, kept=len(kept), per_split=per_split,
                     parcels=totals.parcels, per_category=dict(manifest.counts.per_category),
                     resamples=totals.resamples, seconds=time.perf_counter() - t0, manifest=manifest)


def _bar(total: int, progress: bool | None) -> Any:
    from tqdm import tqdm

    disable = (not sys.stderr.isatty()) if progress is None else not progress
    return tqdm(total=total, desc="generate", unit="scene", disable=disable, dynamic_ncols=True,
                file=sys.stderr, smoothing=0.1)


class _Lines:
    """Progress as a log line every ``every_s`` seconds, for runs whose stderr is a file, not a terminal."""

    def __init__(self, total: int, log: Callable[[str], None], every_s: float = 30.0) -> None:
        self.total, self.log, self.every_s = total, log, every_s
        self.done = 0
        self.t0 = self.last = time.monotonic()

    def update(self) -> None:
        self.done += 1
        now = time.monotonic()
        if now - self.last < self.every_s and self.done < self.total:
            return
        self.last = now
        rate = self.done / max(now - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        self.log(f"generate: {self.done}/{self.total} scenes, {rate:.2f} scenes/s, ETA {_hms(eta)}")


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"
