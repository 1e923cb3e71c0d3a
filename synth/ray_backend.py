"""The Ray backend of the generation runner: the same shards, sent to a Ray cluster.

Each shard runs as one Ray task (``parceldata.synth.shard.run_shard``, the contract the local pool
runs too) in a fresh worker process (``max_calls=1``, which bounds memory as the local backend's
process-per-shard does). Tasks write
their scenes straight into the output folder, so on a multi-node cluster ``--out`` must be a path
that every node sees (a shared filesystem); the driver only aggregates the small per-scene summaries
and writes the manifest. Scenes are pure functions of (config, seed) and every write is atomic, so
Ray's retry of a task whose worker died rewrites the same bytes and the result does not depend on
the cluster, its size or its scheduling.

Ray is an optional extra: ``pip install 'parceldata[ray]'``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from parceldata.synth.shard import RunSpec, SceneSummary, SceneTask, run_shard

from parceldata.errors import ParcelDataError


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ParcelDataError("--backend ray needs the optional extra 'ray', which is not installed",
                              field="backend", hint="pip install 'parceldata[ray]', or use --backend local"
                              ) from None
    return ray


def run_ray(out: Path, spec: RunSpec, shards: Iterator[list[SceneTask]], *, workers: int,
            address: str | None, scene_fn: str) -> Iterator[SceneSummary]:
    """Run ``shards`` as Ray tasks and yield the scenes' summaries as shards finish.

    Uses the Ray instance this process already started (``ray.init`` before the call), else connects
    to ``address`` (``"auto"`` or ``"ray://host:10001"``), else starts a local instance with
    ``workers`` CPUs, which it shuts down at the end. At most twice the cluster's CPUs of shards are in
    flight, so a million-scene run does not hold a million task references in the driver.
    """
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING}
        try:
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=workers, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise ParcelDataError(f"could not start or reach Ray ({e})", field="address",
                                  hint="check --address (e.g. 'auto' on a cluster node, or ray://HOST:10001)"
                                  ) from None
        started = True
    inflight: list[Any] = []
    try:
        task = ray.remote(num_cpus=1, max_calls=1)(run_shard)
        cfg_ref = ray.put(spec.cfg)
        limit = max(2, 2 * int(ray.cluster_resources().get("CPU", workers)))
        shards = iter(shards)
        exhausted = False
        while True:
            while not exhausted and len(inflight) < limit:
                try:
                    tasks = next(shards)
                except StopIteration:
                    exhausted = True
                    break
                inflight.append(task.remote(str(Path(out).resolve()), cfg_ref, tasks, scene_fn))
            if not inflight:
                return
            ready, inflight = ray.wait(inflight, num_returns=1)
            try:
                summaries = ray.get(ready[0])
            except ray.exceptions.RayTaskError as e:
                cause = getattr(e, "cause", None)
                if isinstance(cause, ParcelDataError):
                    raise cause from None
                raise RuntimeError(f"a Ray task failed:\n{e}") from None
            yield from summaries
    finally:
        for ref in inflight:  # aborted (an error, Ctrl-C): stop writing into the folder
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
