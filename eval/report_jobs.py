"""The report's jobs: content-addressed, cached, resumable units of work (``parceldata report``).

A :class:`Job` is a kind (dataset, train, prune, eval, latency, params, pick), a JSON key that fixes
its output (the generator config and seed, the model, profile, config overrides and seed, ...) and
named dependencies. Its hash covers the kind, the key and the dependencies' hashes, so the same
work is one job whichever tables need it, and it lives in ``CACHE/<kind>/<hash>/``:

- the job writes its outputs there (a dataset under ``data/``, a run folder under ``run/``,
  predictions, metrics, a pick log) and its log to ``log.txt``;
- ``done.json`` (the key, the dependencies, a JSON summary and the wall time) is written atomically
  **last**: a folder without it is unfinished. A later call resumes it: generation and training
  continue where they stopped (the generator's own resume, ``trainer.train(resume=True)``), the
  others start again from an empty folder.

:func:`execute` runs what is not done yet, in dependency order, in this process (``workers=1``)
or in a process pool; timing jobs (latency) run last and alone, so that no other job loads the
CPU while they measure. Every start, cache hit and failure is appended to ``CACHE/jobs.log``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import shutil
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from parceldata import io

CACHE_VERSION = 1  # bump when a job's outputs change meaning: every hash changes with it
KINDS: tuple[str, ...] = ("dataset", "candidates", "train", "prune", "eval", "latency", "params", "pick")
RESUMABLE: frozenset[str] = frozenset({"dataset", "train"})
EXCLUSIVE: frozenset[str] = frozenset({"latency"})
POOL_PRIORITY: dict[str, int] = {"dataset": 0, "candidates": 1, "train": 1, "prune": 2}  # the others after them
DONE = "done.json"


@dataclass(frozen=True, eq=False)
class Job:
    kind: str
    key: dict[str, Any] = field(hash=False)
    deps: dict[str, Job] = field(default_factory=dict, hash=False)
    label: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown job kind {self.kind!r}")

    @property
    def hash(self) -> str:
        blob = json.dumps({"v": CACHE_VERSION, "kind": self.kind, "key": self.key,
                           "deps": {k: d.hash for k, d in sorted(self.deps.items())}},
                          sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def dir(self, cache: Path) -> Path:
        return Path(cache) / self.kind / self.hash

    @property
    def exclusive(self) -> bool:
        return self.kind in EXCLUSIVE


class JobGraph:
    """The distinct jobs of a report (a job added twice is the same job)."""

    def __init__(self) -> None:
        self.jobs: dict[str, Job] = {}

    def add(self, job: Job) -> Job:
        for d in job.deps.values():
            self.add(d)
        return self.jobs.setdefault(job.hash, job)

    def ordered(self) -> list[Job]:
        """Every job after its dependencies (stable: in the order they were added)."""
        seen: set[str] = set()
        out: list[Job] = []

        def visit(j: Job) -> None:
            if j.hash in seen:
                return
            for d in j.deps.values():
                visit(d)
            seen.add(j.hash)
            out.append(j)

        for j in list(self.jobs.values()):
            visit(j)
        return out


@dataclass
class Outcome:
    status: str  # cached | ran | failed | skipped
    summary: dict[str, Any] = field(default_factory=dict)
    dir: str = ""
    error: str = ""
    wall_s: float = 0.0


def read_done(job: Job, cache: Path) -> dict[str, Any] | None:
    p = job.dir(cache) / DONE
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # a damaged marker: the job runs again


# ------------------------------------------------------------------------------ execution -----

@dataclass(frozen=True)
class Context:
    device: str = "cpu"
    threads: int = 1


def _run_one(kind: str, key: dict[str, Any], deps: dict[str, tuple[str, dict[str, Any]]], out: str,
             ctx: Context) -> tuple[dict[str, Any], float]:
    """Run one job into ``out`` (its log in out/log.txt) and write its done marker; (summary, wall s)."""
    import torch

    out_p = Path(out)
    if out_p.exists() and kind not in RESUMABLE:
        shutil.rmtree(out_p)  # an interrupted job of a kind that cannot resume starts again
    out_p.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, ctx.threads))
    t0 = time.perf_counter()
    with open(out_p / "log.txt", "a", encoding="utf-8") as log, contextlib.redirect_stdout(log), \
            contextlib.redirect_stderr(log):
        summary = RUNNERS[kind](key, {k: (Path(d), s) for k, (d, s) in deps.items()}, out_p, ctx)
    wall = time.perf_counter() - t0
    io.atomic_write_json(out_p / DONE, {"kind": kind, "key": key, "deps": {k: Path(d).name for k, (d, _) in
                                                                            deps.items()},
                                        "summary": summary, "wall_s": round(wall, 3)})
    return summary, wall


def _pool_entry(kind: str, key: dict[str, Any], deps: dict[str, tuple[str, dict[str, Any]]], out: str,
                ctx: Context) -> tuple[dict[str, Any], float]:
    return _run_one(kind, key, deps, out, ctx)


def execute(jobs: list[Job], cache: Path, *, workers: int = 1, ctx: Context = Context(),
            on_event: Callable[[Job, Outcome], None] | None = None) -> dict[str, Outcome]:
    """Run every job of ``jobs`` (dependency order) that has no done marker; returns hash -> outcome.

    A failed job's dependants are skipped; the others go on. ``on_event`` sees each job once, when it
    is found cached, finishes, fails or is skipped.
    """
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    outcomes: dict[str, Outcome] = {}
    log_path = cache / "jobs.log"

    def record(job: Job, oc: Outcome) -> None:
        outcomes[job.hash] = oc
        line = {"job": job.hash, "kind": job.kind, "label": job.label, "status": oc.status,
                "wall_s": round(oc.wall_s, 3)}
        if oc.error:
            line["error"] = oc.error.strip().splitlines()[-1][:300]
        with open(log_path, "a", encoding="utf-8") as f:
            f.write(json.dumps(line, sort_keys=True) + "\n")
        if on_event is not None:
            on_event(job, oc)

    todo: list[Job] = []
    for j in jobs:
        done = read_done(j, cache)
        if done is not None:
            record(j, Outcome("cached", done.get("summary", {}), str(j.dir(cache)), wall_s=0.0))
        else:
            todo.append(j)

    def deps_of(j: Job) -> dict[str, tuple[str, dict[str, Any]]] | None:
        out = {}
        for name, d in j.deps.items():
            oc = outcomes.get(d.hash)
            if oc is None or oc.status not in ("cached", "ran"):
                return None
            out[name] = (oc.dir, oc.summary)
        return out

    def blocked(j: Job) -> str | None:
        for d in j.deps.values():
            oc = outcomes.get(d.hash)
            if oc is not None and oc.status in ("failed", "skipped"):
                return f"its dependency {d.kind} {d.label or d.hash} did not finish"
        return None

    def finish(j: Job, result: tuple[dict[str, Any], float] | None, err: str) -> None:
        if result is not None:
            record(j, Outcome("ran", result[0], str(j.dir(cache)), wall_s=result[1]))
        else:
            d = j.dir(cache)
            d.mkdir(parents=True, exist_ok=True)
            (d / "error.txt").write_text(err)
            record(j, Outcome("failed", {}, str(d), error=err))

    def run_here(j: Job) -> None:
        deps = deps_of(j)
        assert deps is not None
        try:
            finish(j, _run_one(j.kind, j.key, deps, str(j.dir(cache)), ctx), "")
        except KeyboardInterrupt:
            raise
        except Exception:  # noqa: BLE001 - a failed job is reported in its table, the rest go on
            finish(j, None, traceback.format_exc())

    normal = [j for j in todo if not j.exclusive]
    exclusive = [j for j in todo if j.exclusive]
    if workers <= 1:
        for j in normal:
            why = blocked(j)
            if why:
                record(j, Outcome("skipped", error=why))
            else:
                run_here(j)
    else:
        _run_pool(normal, workers, cache, ctx, outcomes, deps_of, blocked, finish, record)
    for j in exclusive:  # timings: alone, after everything else
        why = blocked(j)
        if why:
            record(j, Outcome("skipped", error=why))
        else:
            run_here(j)
    return outcomes


def _run_pool(jobs: list[Job], workers: int, cache: Path, ctx: Context, outcomes: dict[str, Outcome],
              deps_of: Callable, blocked: Callable, finish: Callable, record: Callable) -> None:
    import concurrent.futures as cf
    import multiprocessing as mp

    mpctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    # The long jobs first (datasets, then trainings), so that the short evaluations and pick tests fill
    # the workers at the end instead of one long training running alone; the order stays a valid one,
    # since a job starts only when its dependencies are done, and no job's output depends on it.
    pending = sorted(jobs, key=lambda j: POOL_PRIORITY.get(j.kind, len(POOL_PRIORITY)))
    running: dict[cf.Future, Job] = {}
    # A worker exits when this process is gone (_pool_init), so even a `kill -9` of the report leaves
    # no job writing into the cache that the next call resumes.
    import os

    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mpctx, initializer=_pool_init,
                                initargs=(os.getpid(),))
    import threading

    main = threading.current_thread() is threading.main_thread()  # signal handlers live there only
    old_term = signal.getsignal(signal.SIGTERM) if main else None
    if main:
        signal.signal(signal.SIGTERM, _interrupt)  # `kill`: as Ctrl-C, through the handler below
    try:
        _pool_loop(ex, pending, running, workers, cache, ctx, deps_of, blocked, finish, record)
    except BaseException:  # Ctrl-C, kill: stop the workers; unfinished jobs resume on the next call
        procs = list((getattr(ex, "_processes", None) or {}).values())
        ex.shutdown(wait=False, cancel_futures=True)
        for proc in procs:  # the running jobs too (shutdown leaves them running)
            proc.terminate()
        raise
    finally:
        if main:
            signal.signal(signal.SIGTERM, old_term)
    ex.shutdown(wait=True)


def _pool_init(main_pid: int) -> None:
    """A pool worker's initializer: exit at once when the report's process ``main_pid`` is gone. (A
    worker's parent is the fork server, which outlives a killed report, so the parent-death signal
    alone does not reach it; a thread checks the report's pid every second.)"""
    import os
    import threading

    from parceldata.synth.local_pool import die_with_parent

    die_with_parent()

    def gone() -> bool:
        try:
            os.kill(main_pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        try:  # a zombie (dead, not yet reaped) still answers kill(pid, 0)
            with open(f"/proc/{main_pid}/stat", encoding="ascii") as f:
                return f.read().rsplit(")", 1)[1].split()[0] == "Z"
        except OSError:
            return False

    def watch() -> None:
        while not gone():
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="report-watch", daemon=True).start()


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _pool_loop(ex: Any, pending: list[Job], running: dict, workers: int, cache: Path, ctx: Context,
               deps_of: Callable, blocked: Callable, finish: Callable, record: Callable) -> None:
    import concurrent.futures as cf

    while pending or running:
        progressed = False
        for j in list(pending):
            if len(running) >= workers:
                break
            why = blocked(j)
            if why:
                pending.remove(j)
                record(j, Outcome("skipped", error=why))
                progressed = True
                continue
            deps = deps_of(j)
            if deps is None:
                continue
            pending.remove(j)
            running[ex.submit(_pool_entry, j.kind, j.key, deps, str(j.dir(cache)), ctx)] = j
            progressed = True
        if not running:
            if pending and not progressed:  # cannot happen for a graph ordered by dependencies
                for j in pending:
                    record(j, Outcome("skipped", error="its dependencies never ran"))
                pending.clear()
            continue
        done, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
        for fut in done:
            j = running.pop(fut)
            try:
                finish(j, fut.result(), "")
            except Exception:  # noqa: BLE001 - reported in the job's table
                finish(j, None, "".join(traceback.format_exception(*sys.exc_info())))




# --------------------------------------------------------------------------------- runners ----

def _dataset(key: dict, deps: dict, out: Path, ctx: Context) -> dict[str, Any]:
    from parceldata.synth.config import config_to_dict, load_config
    from parceldata.synth.runner import RunSpec, generate_dataset

    cfg = load_config(preset=key["preset"], overrides=key["overrides"] or None)
    spec = RunSpec(cfg=cfg, config=config_to_dict(cfg), base_seed=int(key["seed"]),
                   split_fractions=dict(cfg.splits), name=key["name"])
    res = generate_dataset(out / "data", spec, int(key["scenes"]), workers=1, progress=False,
                           log=lambda m: print(m, file=sys.stderr))
    return {"scenes": res.scenes, "per_split": res.per_split, "parcels": res.parcels,
            "config_hash": spec.config_hash, "image": [cfg.image.width, cfg.image.height]}


def evaluators() -> dict[str, Callable]:
    """The trainer's validation scorers: COCO bbox for detection (as ``parceldata train`` validates)
    and the task evaluators of ``parceldata.eval.task_metrics``."""
    from parceldata.eval import task_metrics
    from parceldata.eval.coco import coco_from_dict, coco_metrics

    def coco_bbox(gt: dict, results: list[dict]) -> dict:
        return coco_metrics(coco_from_dict(gt), results, "bbox")

    return {"detection": coco_bbox, **task_metrics.EVALUATORS}


def resolved_config(model: str, profile: str, overrides: dict[str, Any]) -> Any:
    """The model config of ``profile`` with ``overrides`` (unknown fields raise ValueError)."""
    from parceldata.models.registry import config_from_dict, config_to_dict, get_model

    entry = get_model(model)
    base = config_to_dict(entry.profile(profile).model)
    return config_from_dict(entry.config_class, {**base, **overrides}, where=f"{model} config")


def _train(key: dict, deps: dict, out: Path, ctx: Context) -> dict[str, Any]:
    from parceldata.models import trainer
    from parceldata.models.registry import count_parameters

    data = deps["data"][0] / "data"
    init_state = None
    if "pruned" in deps:  # fine-tune a pruned network: its architecture and weights, no sparsity penalty
        pdir = deps["pruned"][0] / "run"
        _, model_cfg, _ = trainer.read_run(pdir)
        if hasattr(model_cfg, "sparsity"):
            model_cfg = dataclasses.replace(model_cfg, sparsity="none")
        init_state = trainer.load_state(pdir / "best.pt")["model"]
    else:
        model_cfg = resolved_config(key["model"], key["profile"], key["config"])
    entry, cfg, tc = trainer.resolve(key["model"], key["profile"], epochs=key.get("epochs"), model_config=model_cfg)
    if key.get("train"):
        tc = dataclasses.replace(tc, **key["train"])
    spec = trainer.RunSpec(key["model"], key["profile"], cfg, tc, int(key["seed"]), key["device"])
    run = out / "run"
    summary = trainer.train(spec, data, run, resume=(run / "last.pt").is_file(), init_weights=key.get("init_weights"),
                            init_state=init_state, evaluate=evaluators(), show_progress=False)
    _, final_cfg, model = trainer.load_run_model(run)
    size = getattr(final_cfg, "input_size", None) or getattr(final_cfg, "crop_size", None) or \
        getattr(final_cfg, "min_size", None)
    return {"run": "run", "epochs_done": summary["epochs_done"], "best_val": summary["best"],
            "metric": tc.metric, "stopped_early": summary["stopped_early"], "params": count_parameters(model),
            "task": entry.task.name, "input_size": size, "width": getattr(final_cfg, "width", None),
            "epochs": tc.epochs, "batch_size": tc.batch_size, "lr": tc.lr, "optimizer": tc.optimizer}


def _candidates(key: dict, deps: dict, out: Path, ctx: Context) -> dict[str, Any]:
    """A suction model's gripper-labelled candidates of the dataset, as ``parceldata train`` makes them
    before it trains one (``DATASET/derived/suction_<hash>.json``): one job, so that the seeds' trainings
    share one labelling instead of each labelling (or, in parallel, racing for) the same file."""
    from parceldata.synth.suction_candidates import ensure_candidates

    cfg = resolved_config(key["model"], key["profile"], key["config"])
    path, made = ensure_candidates(deps["data"][0] / "data", cfg.candidates())
    return {"path": str(path), "labelled_now": made}


def _prune(key: dict, deps: dict, out: Path, ctx: Context) -> dict[str, Any]:
    import yaml
    from parceldata.models import prune, trainer
    from parceldata.models.registry import config_to_dict, count_parameters

    src = deps["run"][0] / "run"
    entry, _cfg, model = trainer.load_run_model(src)
    small, spec = prune.prune(model, float(key["ratio"]))
    run = out / "run"
    run.mkdir(parents=True, exist_ok=True)
    n0, n1 = count_parameters(model), count_parameters(small)
    trainer.save_state(run / "best.pt", {"model": small.state_dict()})
    spec.update({"model": entry.name, "params_before": n0, "params_after": n1})
    io.atomic_write_json(run / "prune.json", spec)
    rec = {"command": "parceldata report (prune)", "model": {"name": entry.name, "profile": "pruned",
                                                             "modality": entry.modality,
                                                             "config": config_to_dict(small.cfg)},
           "pruned": {"ratio": float(key["ratio"]), "threshold": spec["threshold"], "params_before": n0,
                      "params_after": n1}}
    io.atomic_write_bytes(run / "run.yaml", yaml.safe_dump(rec, sort_keys=False).encode())
    return {"run": "run", "params": n1, "params_before": n0, "threshold": spec["threshold"],
            "channels_removed": spec["channels_removed_fraction"]}


def _modality(entry: Any, root: Path, split: str) -> str:
    data = io.Dataset(root)
    if all(data.scene(s).files.depth is not None for s in data.split(split)):
        return entry.modality
    return entry.predict_modality or "rgb"


def pr_curve(gt: dict, results: list[dict]) -> dict[str, Any]:
    """COCO's interpolated precision at the 101 recall points, IoU 0.5, all areas, 100 detections,
    averaged over the categories with ground truth (``COCOeval.eval["precision"]``)."""
    import contextlib as _cl
    import io as _io

    import numpy as np
    from parceldata.eval.coco import coco_from_dict, results_for
    from pycocotools.cocoeval import COCOeval

    cg = coco_from_dict(gt)
    if not results or not gt["annotations"]:
        return {"recall": [], "precision": []}
    with _cl.redirect_stdout(_io.StringIO()):
        dt = cg.loadRes(results_for(results, "bbox"))
        ev = COCOeval(cg, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
    p = np.asarray(ev.eval["precision"])[0, :, :, 0, -1]  # IoU 0.5, R x K, area all, maxDets 100
    valid = (p > -1).all(axis=0)
    curve = p[:, valid].mean(axis=1) if valid.any() else np.zeros(p.shape[0])
    return {"recall": [float(r) for r in ev.params.recThrs], "precision": [float(x) for x in curve]}


def _eval(key: dict, deps: dict, out: Path, ctx: Context) -> dict[str, Any]:
    from parceldata.eval import task_metrics
    from parceldata.eval.evaluate import evaluate
    from parceldata.models import trainer

    from parceldata.exporters.coco import build_coco

    run_dir, run_sum = deps["run"]
    run = run_dir / run_sum.get("run", "run")
    root = deps["data"][0] / "data"
    split = key["split"]
    entry, cfg, model = trainer.load_run_model(run, ctx.device)
    task = entry.task
    modality = _modality(entry, root, split)
    results, regions = task.predict(model, root, split, modality=modality, device=ctx.device, batch_size=4,
                                    detections=None)
    pred = out / "pred.json"
    io.atomic_write_json(pred, results)
    regions_dir = None
    if regions is not None:
        import cv2
        import numpy as np

        regions_dir = out / "regions"
        regions_dir.mkdir(exist_ok=True)
        for image_id, m in sorted(regions.items()):
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(m, dtype=np.uint8))
            if not ok:
                raise RuntimeError(f"cannot encode the regions map of image {image_id}")
            io.atomic_write_bytes(regions_dir / f"{int(image_id)}.png", buf.tobytes())
    res = evaluate(data=root, pred=[pred], regions_dir=regions_dir, split=split,
                   score_threshold=float(key["score_threshold"]), ransac_seed=0 if regions_dir is not None else None)
    metrics = dict(res.metrics)
    if task.name == "detection":
        io.atomic_write_json(out / "pr.json", pr_curve(build_coco(io.Dataset(root), split), results))
    elif task.evaluator_key in task_metrics.EVALUATORS:  # the task's own metrics (accuracy, grasp rate), as in training
        ds = task.dataset(root, split, model_config=cfg, modality=entry.modality, train=False, seed=0, augment=None)
        vals = trainer.validate(model, ds, task, task_metrics.EVALUATORS[task.evaluator_key], ctx.device, 4)
        metrics.update({f"task.{k}": v for k, v in vals.items()})
    io.atomic_write_json(out / "metrics.json", {"metrics": metrics, "skipped": res.skipped, "counts": res.counts})
    return {"metrics": metrics, "skipped": res.skipped, "counts": res.counts, "task": task.name,
            "pr": "pr.json" if task.name == "detection" else None}


def _latency(key: dict, deps: dict, out: Path, ctx: Context) -> dict[str, Any]:
    import numpy as np
    import torch
    from parceldata.eval.latency import measure_latency
    from parceldata.models import trainer
    from parceldata.models.registry import count_parameters, get_model

    from parceldata import camera, schema

    root = deps["data"][0] / "data"
    if "run" in deps:
        run_dir, run_sum = deps["run"]
        entry, cfg, model = trainer.load_run_model(run_dir / run_sum.get("run", "run"), ctx.device)
    else:  # a freshly built network (timings do not depend on trained weights)
        entry = get_model(key["model"])
        cfg = resolved_config(key["model"], key["profile"], key["config"])
        torch.manual_seed(int(key["seed"]))
        model = entry.build(cfg).to(ctx.device).eval()
    task = entry.task
    data = io.Dataset(root)
    sid = data.split("test")[0] if data.split("test") else data.scene_ids[0]
    sync = torch.cuda.synchronize if ctx.device.startswith("cuda") else None
    what = "predict"
    if "run" not in deps and hasattr(model, "export_module"):
        # An untrained network's scores are noise, so the boxes its NMS sees say nothing of a trained
        # one: time the dense network (what export-model writes) at the model's input size instead.
        module, shape = model.export_module()
        x = torch.rand(shape, generator=torch.Generator().manual_seed(0)).to(ctx.device)
        module = module.to(ctx.device).eval()
        what = "dense network"

        def fn() -> Any:
            with torch.no_grad():
                return module(x)
    elif task.name == "detection":
        from parceldata.datasets import DetectionDataset

        img = DetectionDataset(root, None, modality=_modality(entry, root, "test"))
        img = img[img.ids.index(sid)][0].to(ctx.device)

        def fn() -> Any:
            with torch.no_grad():
                return model([img])
        shape = tuple(img.shape)
    elif task.predict_image is not None:
        scene = data.scene(sid)
        arrays = data.arrays(scene, need=("rgb", "depth"))
        depth_m = camera.depth_png_to_metres(arrays.depth, scene.camera.depth_scale) if arrays.depth is not None \
            else None
        K = np.asarray(scene.camera.K)
        dets = [{"bbox": list(p.bbox), "category_id": schema.CATEGORIES.index(p.category) + 1, "score": 1.0}
                for p in scene.parcels if p.area > 0]

        def fn() -> Any:
            with torch.no_grad():
                return task.predict_image(model, arrays.rgb, depth_m, K, dets)
        shape = tuple(arrays.rgb.shape)
    else:
        raise RuntimeError(f"{entry.name}: its task {task.name!r} has no per-image prediction to time")
    rep = measure_latency(fn, input_size=shape, device=ctx.device, warmup=int(key["warmup"]), runs=int(key["runs"]),
                          threads=torch.get_num_threads(), sync=sync)
    return {"latency_ms": rep.median_ms, "latency_s": rep.median_ms / 1000.0, "fps": rep.fps,
            "latency": rep.to_dict(), "timed": what, "params": count_parameters(model)}


def _params(key: dict, deps: dict, out: Path, ctx: Context) -> dict[str, Any]:
    from parceldata.models.registry import count_parameters, get_model

    entry = get_model(key["model"])
    model = entry.build(resolved_config(key["model"], key["profile"], key["config"]))
    return {"params": count_parameters(model)}


def _pick(key: dict, deps: dict, out: Path, ctx: Context) -> dict[str, Any]:
    from parceldata.eval.pick_test import PickTestConfig, run_pick_test
    from parceldata.eval.pipeline import BOX_CENTRE, PipelineConfig, PipelineSpec

    k = tuple(float(x) for x in key["k"])
    spec = None
    if "detector" in deps:  # the model policy: the pipeline of the trained runs
        grasp = str(deps["grasp"][0] / "run") if "grasp" in deps else BOX_CENTRE
        spec = PipelineSpec(str(deps["detector"][0] / "run"), grasp, PipelineConfig(order=key["order"], k=k))
    ptc = PickTestConfig(policy=key["policy"], rounds=int(key["rounds"]), seed=int(key["seed"]), order=key["order"],
                         k=k, preset=key["preset"], parcels=tuple(int(x) for x in key["parcels"]), rerun=False,
                         pipeline=spec, overrides=key.get("overrides"))
    s = run_pick_test(ptc, out / "pick", workers=1)
    return {k: s[k] for k in ("rounds", "picks", "parcels", "sorted", "sorting_success_pick", "sorting_success_round",
                              "stability_map", "stable_pick_rate", "failure_causes") if k in s}


RUNNERS: dict[str, Callable[[dict, dict, Path, Context], dict[str, Any]]] = {
    "dataset": _dataset, "candidates": _candidates, "train": _train, "prune": _prune, "eval": _eval,
    "latency": _latency, "params": _params, "pick": _pick,
}


def file_digest(path: str | Path) -> str:
    """sha256 of a file (so that a changed --init-weights file changes the runs' hashes)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return "sha256:" + h.hexdigest()
