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

Workers: the local backend runs each shard in a fresh process (``forkserver`` with the scene module
preloaded, so a process costs a fork, not an import), at most ``workers`` at a time. Restarting per
shard bounds the memory of long runs (PyBullet clients, renderer buffers, allocator fragmentation)
whatever the number of scenes. The parent holds O(1) state per scene (a split name and a done flag),
aggregates counts as scenes finish, and builds the manifest from the plan.
"""

from __future__ import annotations

import ctypes
import fcntl
import importlib
import math
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import pickle
import signal
import sys
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from parceldata.synth.seeds import assign_splits, check_fractions, scene_seed

from parceldata import io
from parceldata.errors import FormatError, ParcelDataError
from parceldata.formats import manifest as manifest_format
from parceldata.schema import FORMAT_VERSION, SPLITS, Manifest, Scene

STATE_FILE = ".generate.json"
CONFIG_FILE = "config.yaml"
DEFAULT_SCENE_FN = "parceldata.synth.scene:generate_scene"
MAX_SHARD = 32  # scenes per worker process, at most


# ------------------------------------------------------------------------------------- plan ---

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


def plan_splits(n_scenes: int, spec: RunSpec) -> list[str]:
    return assign_splits(n_scenes, spec.split_fractions)


def task_of(index: int, split: str, spec: RunSpec) -> SceneTask:
    return SceneTask(index=index, scene_id=scene_id_of(index), split=split,
                     seed=scene_seed(spec.base_seed, split, index))


def shard_size_for(todo: int, workers: int) -> int:
    """About 4 shards per worker for short runs (load balance), at most ``MAX_SHARD`` scenes each."""
    return max(1, min(MAX_SHARD, math.ceil(todo / max(1, 4 * workers))))


# ---------------------------------------------------------------------------- scene worker ---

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
    if _resamples_of(scene) != gen.resamples:
        raise RuntimeError(f"scene {scene.scene_id}: {gen.resamples} resamples but scene.sim says "
                           f"{scene.sim!r}; they must agree (sim.attempts = 1 + resamples)")
    if guard is not None:
        guard()
    io.write_scene(out, scene, gen.arrays)
    return SceneSummary.of(scene, gen.resamples)


def _resamples_of(scene: Scene) -> int:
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


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this worker when its parent (the fork server) dies: a backstop for the
    ``alive`` pipe check below, so a killed run leaves no writers behind."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


def _local_worker(out: str, cfg_blob: bytes, tasks: Sequence[SceneTask], scene_fn: str, conn: Any,
                  alive: Any) -> None:
    """Body of one local worker process: one shard, one message per scene on ``conn``, then exit.

    ``alive`` is the read end of a pipe whose only write end the main process holds: it reads as
    end-of-file the moment the main process dies (``kill -9`` included, zombie or not), and the worker
    checks it before each write, so it never writes into a folder that a restarted run may be cleaning.
    """
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and terminates us

    def guard() -> None:
        if alive.poll(0):  # EOF: the run we belong to is gone
            os._exit(1)

    try:
        guard()
        run_shard(out, pickle.loads(cfg_blob), tasks, scene_fn, on_scene=lambda s: conn.send(("scene", s)),
                  guard=guard)
    except BaseException as e:  # report everything; the parent decides
        tb = traceback.format_exc()
        try:
            blob = pickle.dumps(e)
            pickle.loads(blob)
        except Exception:
            blob = b""
        try:
            conn.send(("error", blob, tb))
        finally:
            os._exit(1)
    conn.close()


def _mp_context(scene_fn: str) -> mp.context.BaseContext:
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        # Preloading imports numpy, OpenCV, PyBullet and the scene code once, in the fork server. (On
        # Python 3.11 the server ignores the parent's sys.path, so a scene module that is importable only
        # through it, such as a test's, is imported again by each worker: slower, not wrong.)
        ctx.set_forkserver_preload(["parceldata.synth.runner", scene_fn.partition(":")[0]])
        return ctx
    return mp.get_context("spawn")


def run_local(out: Path, spec: RunSpec, shards: Iterator[list[SceneTask]], *, workers: int, scene_fn: str
              ) -> Iterator[SceneSummary]:
    """Run shards in fresh worker processes, at most ``workers`` at once; yield scenes as they finish.

    Each worker reports on its own pipe; the parent sleeps in ``multiprocessing.connection.wait`` on
    the pipes and the processes' sentinels, so a finished shard is replaced at once.
    """
    ctx = _mp_context(scene_fn)
    alive_r, alive_w = ctx.Pipe(duplex=False)  # only this process holds alive_w
    cfg_blob = pickle.dumps(spec.cfg)
    running: dict[int, _Shard] = {}
    shards = iter(shards)
    exhausted = False
    next_no = 0
    try:
        while True:
            while not exhausted and len(running) < workers:
                try:
                    tasks = next(shards)
                except StopIteration:
                    exhausted = True
                    break
                r, w = ctx.Pipe(duplex=False)
                p = ctx.Process(target=_local_worker, name=f"parceldata-shard-{next_no}",
                                args=(str(out), cfg_blob, tasks, scene_fn, w, alive_r), daemon=True)
                p.start()
                w.close()  # the worker holds the write end now
                running[next_no] = _Shard(p, r, len(tasks))
                next_no += 1
            if not running:
                return
            by_handle = {}
            for no, sh in running.items():
                by_handle[sh.conn] = no
                by_handle[sh.process.sentinel] = no
            for ready in mp_connection.wait(list(by_handle)):
                no = by_handle[ready]
                if no not in running:
                    continue
                sh = running[no]
                yield from sh.drain(no)
                if ready is sh.process.sentinel or sh.eof:
                    sh.process.join()
                    yield from sh.drain(no)
                    sh.finish(no)
                    del running[no]
    finally:
        for sh in running.values():
            if sh.process.is_alive():
                sh.process.terminate()
        for sh in running.values():
            sh.process.join(timeout=10)
            sh.conn.close()
        alive_r.close()
        alive_w.close()


class _Shard:
    """A running worker process, its result pipe and the scenes still to come from it."""

    def __init__(self, process: Any, conn: Any, n: int) -> None:
        self.process, self.conn, self.remaining, self.eof = process, conn, n, False

    def drain(self, no: int) -> Iterator[SceneSummary]:
        while not self.eof and self.conn.poll(0):
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                self.eof = True
                break
            if msg[0] == "scene":
                self.remaining -= 1
                yield msg[1]
            else:
                _raise_worker_error(no, msg[1], msg[2])

    def finish(self, no: int) -> None:
        code = self.process.exitcode
        self.conn.close()
        if self.remaining and code:
            raise RuntimeError(f"worker of shard {no} died with exit code {code} before it finished its scenes "
                               f"(out of memory or a simulator crash?); run the same command again to resume")
        if self.remaining:
            raise RuntimeError(f"worker of shard {no} exited without finishing its scenes")


def _raise_worker_error(shard_no: int, blob: bytes, tb: str) -> None:
    exc = None
    if blob:
        try:
            exc = pickle.loads(blob)
        except Exception:
            exc = None
    if isinstance(exc, ParcelDataError):
        raise exc
    if isinstance(exc, KeyboardInterrupt):
        raise exc
    raise RuntimeError(f"a worker failed in shard {shard_no}:\n{tb}")


# ------------------------------------------------------------------------------ the folder ---

def _state(spec: RunSpec) -> dict[str, Any]:
    return {"what": "an interrupted `parceldata generate` run; run the same command again to finish it",
            "format_version": FORMAT_VERSION, "config_hash": spec.config_hash}


def _refuse(out: Path, why: str) -> ParcelDataError:
    return ParcelDataError(f"{why}; refusing to mix two datasets in one folder", file=out,
                           hint="choose another --out, or delete the folder to start over")


def _check_folder(out: Path, spec: RunSpec, n_scenes: int) -> None:
    """Refuse a folder that holds anything but a dataset or an interrupted run of this very config."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ParcelDataError("exists and is not a folder", file=out, hint="choose another --out")
    ours = spec.config_hash
    manifest_path = out / io.MANIFEST
    state_path = out / STATE_FILE
    known = False
    if manifest_path.exists():
        try:
            m = io.read_manifest(out)
        except FormatError as e:
            raise _refuse(out, f"it holds a dataset.json that cannot be read ({e})") from None
        if m.source.kind != "synth":
            raise _refuse(out, f"it holds a dataset made by '{m.source.kind}', not by generate")
        if m.source.config_hash != ours:
            raise _refuse(out, f"it holds a dataset of another config ({m.source.config_hash[:19]}..., "
                               f"this run is {ours[:19]}...)")
        known = True
    if state_path.exists():
        try:
            st = io.read_json(state_path)
        except FormatError as e:
            raise _refuse(out, f"its {STATE_FILE} cannot be read ({e})") from None
        h = st.get("config_hash") if isinstance(st, dict) else None
        if h != ours:
            raise _refuse(out, f"it holds an interrupted run of another config ({str(h)[:19]}..., this run is "
                               f"{ours[:19]}...)")
        known = True
    config_path = out / CONFIG_FILE
    if config_path.exists():
        try:
            h = io.config_hash(yaml.safe_load(config_path.read_text(encoding="utf-8")))
        except (yaml.YAMLError, UnicodeDecodeError, ValueError, TypeError) as e:
            raise _refuse(out, f"its {CONFIG_FILE} cannot be read ({e})") from None
        if h != ours:
            raise _refuse(out, f"its {CONFIG_FILE} is of another config ({h[:19]}..., this run is {ours[:19]}...)")
        known = True
    if not known:
        others = sorted(p.name for p in out.iterdir() if not p.name.startswith(".tmp-"))
        if others:
            shown = ", ".join(others[:5]) + (", ..." if len(others) > 5 else "")
            raise _refuse(out, f"it is not empty ({shown}) and holds no generate run")
    extra = [sid for sid in io.finished_scene_ids(out) if not (sid.isdigit() and int(sid) < n_scenes)]
    if extra:
        raise ParcelDataError(f"holds {len(extra)} scene(s) beyond --scenes {n_scenes} (e.g. {extra[0]})",
                              file=out / io.SCENES_DIR,
                              hint="pass a --scenes at least as large as the earlier run's, or use another --out")


def _lock(out: Path) -> int:
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ParcelDataError("another `parceldata generate` is writing into this folder", file=out,
                              hint="wait for it to finish, or choose another --out") from None
    return fd


def config_yaml(spec: RunSpec) -> bytes:
    head = (f"# The resolved config of this dataset, as `parceldata generate` ran it.\n"
            f"# config_hash: {spec.config_hash}\n")
    return (head + yaml.safe_dump(spec.source_config, sort_keys=False, default_flow_style=False,
                                  allow_unicode=False, width=100)).encode()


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


def _verify_finished(out: Path, n_scenes: int, splits: list[str], spec: RunSpec,
                     warn: Callable[[str], None]) -> tuple[bytearray, list[SceneSummary]]:
    """Check the finished scenes of an earlier run; returns done flags and their summaries."""
    done = bytearray(n_scenes)
    kept = []
    for sid in io.finished_scene_ids(out):
        i = int(sid)
        task = task_of(i, splits[i], spec)
        try:
            scene = io.load_scene_record(out, sid)
        except ParcelDataError as e:
            warn(f"scene {sid} from the earlier run is damaged and will be made again ({e})")
            continue
        if (scene.split, scene.seed) != (task.split, task.seed):
            raise _refuse(out, f"scene {sid} has split {scene.split!r} and seed {scene.seed} but this run plans "
                               f"{task.split!r} and {task.seed}, so it belongs to another run")
        kept.append(SceneSummary.of(scene, _resamples_of(scene)))
        done[i] = 1
    return done, kept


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
        from parceldata.synth.ray_backend import import_ray

        import_ray()  # refuse before touching the folder when the extra is missing
    _check_folder(out, spec, n_scenes)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:  # a file on the path, no permission, a read-only filesystem, ...
        raise ParcelDataError(f"cannot create the output folder ({e.strerror or e})", file=out,
                              field="--out", hint="choose another --out") from None
    lock = _lock(out)
    try:
        _check_folder(out, spec, n_scenes)  # again, now that no other run can change the folder
        io.atomic_write_json(out / STATE_FILE, _state(spec))
        io.atomic_write_bytes(out / CONFIG_FILE, config_yaml(spec))
        cleaned = io.clean_partial(out)
        if cleaned:
            log(f"removed {cleaned} half-written file(s) or folder(s) of an interrupted run")
        splits = plan_splits(n_scenes, spec)
        done, kept = _verify_finished(out, n_scenes, splits, spec, log)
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
        size = shard_size or shard_size_for(todo, workers)

        def shards() -> Iterator[list[SceneTask]]:
            batch: list[SceneTask] = []
            for i in range(n_scenes):
                if not done[i]:
                    batch.append(task_of(i, splits[i], spec))
                    if len(batch) == size:
                        yield batch
                        batch = []
            if batch:
                yield batch

        if todo:
            if backend == "local":
                stream = run_local(out, spec, shards(), workers=workers, scene_fn=scene_fn)
            else:
                from parceldata.synth.ray_backend import run_ray

                stream = run_ray(out, spec, shards(), workers=workers, address=address, scene_fn=scene_fn)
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
