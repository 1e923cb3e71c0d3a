"""The reproduction report (``parceldata report``, issue 15): the seeds' tables rebuilt on our data.

:func:`build_report` turns the table declarations of :mod:`parceldata.eval.report_tables` into jobs
(:mod:`parceldata.eval.report_jobs`: datasets, training, pruning, evaluation, timings, pick tests;
cached by config hash under ``OUT/cache``), runs what is not cached yet with a per-table progress
view, and writes ``OUT/REPORT.md`` (figures in ``OUT/figures``) and the self-contained
``OUT/REPORT.html``. For each table: the paper's values beside ours (mean ± std over the training
seeds), a verdict per claim (:mod:`parceldata.eval.verdict`) with its effect size, the floors the
models reached, and what is not comparable. A table or row that cannot be rebuilt says why.

Seeds: training run i uses seed i (``--seeds N``: 0..N-1) on the same datasets, and pick test i
plays the rounds of seed i, so each claim's difference is paired per seed.
"""

from __future__ import annotations

import json
import math
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from parceldata.eval import report_doc as doc
from parceldata.eval import report_plots as plots
from parceldata.eval import verdict as vd
from parceldata.eval.report_jobs import Context, Job, JobGraph, Outcome, execute, file_digest, resolved_config
from parceldata.eval.report_tables import (
    CONDITIONS,
    FLOORS,
    PLANS,
    TABLES,
    Col,
    Pick,
    Plan,
    Row,
    TableSpec,
    Train,
    paper_tables,
    paper_titles,
)

from parceldata.errors import ConfigError

LATENCY_KEYS = frozenset({"latency_s", "latency_ms", "fps"})
PICK_KEYS = frozenset({"sorting_success_pick", "sorting_success_round", "stability_map", "stable_pick_rate"})
OK, NOT_REBUILT, LEFT_OUT, FAILED = "ok", "not rebuilt", "left out", "failed"


def select_tables(spec: str | None) -> list[TableSpec]:
    """``None`` / ``all``: every table; else comma-separated table ids (``000-T3``) or seeds (``003``)."""
    if spec is None or spec.strip() in ("", "all"):
        return list(TABLES)
    out: list[TableSpec] = []
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        hit = [t for t in TABLES if t.id == item or t.seed == item]
        if not hit:
            raise ConfigError(f"unknown table {item!r}; known: {', '.join(t.id for t in TABLES)} (or a seed: 000..004)",
                              field="--tables")
        out += [t for t in hit if t not in out]
    return out


# ------------------------------------------------------------------------------ planning ------

def _nest(dotted: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in dotted.items():
        node = out
        parts = str(k).split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return out


def _deep_merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _preset(name: str) -> dict[str, Any]:
    import yaml
    from parceldata.synth.config import PRESET_DIR

    if name == "default":
        return {}
    return yaml.safe_load((PRESET_DIR / f"{name}.yaml").read_text()) or {}


@dataclass
class RowPlan:
    row: Row
    status: str = OK
    reason: str = ""
    jobs: list[dict[str, Job]] = field(default_factory=list)  # per seed: source -> job
    floor_jobs: list[Job] = field(default_factory=list)  # per seed: the eval of the unpruned run on base test
    floor_key: str | None = None
    task: str | None = None


class Planner:
    """Jobs of the selected tables for one profile and seed count (deduplicated in one graph)."""

    def __init__(self, profile: str, seeds: int, ctx: Context, init_weights: dict[str, str] | None = None) -> None:
        from parceldata.models.registry import list_models

        self.profile, self.plan, self.seeds, self.ctx = profile, PLANS[profile], seeds, ctx
        self.graph = JobGraph()
        self.registered = set(list_models())
        self.init_weights = {}
        for model, path in (init_weights or {}).items():
            self.init_weights[model] = (str(Path(path).resolve()), file_digest(path))
        self.floor_runs: dict[str, dict[str, Any]] = {}  # floor key -> {train, task, jobs}

    # jobs
    def data(self, which: str) -> Job:
        p = self.plan
        if which == "base":
            key = {"preset": p.base_preset, "overrides": dict(p.base_overrides), "scenes": p.scenes,
                   "seed": p.data_seed, "name": f"report-{self.profile}-base"}
        else:
            preset, over, _ = CONDITIONS[which]
            nested = _deep_merge(_deep_merge(_preset(p.base_preset), _nest(p.base_overrides)), _preset(preset))
            nested = _deep_merge(nested, _nest({**over, "splits": {"train": 0.0, "val": 0.0, "test": 1.0}}))
            key = {"preset": None, "overrides": nested, "scenes": p.condition_scenes, "seed": p.data_seed + 1,
                   "name": f"report-{self.profile}-{which}"}
        return self.graph.add(Job("dataset", key, label=f"dataset {which} ({key['scenes']} scenes)"))

    def _iw(self, model: str) -> tuple[str, str] | None:
        return self.init_weights.get(model) or self.init_weights.get("*")

    def train(self, t: Train, seed: int) -> Job:
        base = self.data("base")
        common = {"model": t.model, "profile": self.profile, "seed": seed, "device": self.ctx.device}
        if t.prune is not None:
            src = self.train(t.base(), seed)
            pr = self.graph.add(Job("prune", {"ratio": float(t.prune)}, {"run": src},
                                    label=f"prune {src.label} {t.prune:.0%}"))
            key = {**common, "config": {}, "train": {}, "epochs": self.plan.finetune_epochs, "finetune": True}
            return self.graph.add(Job("train", key, {"data": base, "pruned": pr},
                                      label=f"fine-tune {src.label} pruned {t.prune:.0%}"))
        iw = self._iw(t.model)
        epochs = self.plan.epochs_for(t)
        key = {**common, "config": dict(t.config), "train": dict(t.train), "epochs": epochs,
               "init_weights": iw[0] if iw else None, "init_weights_sha": iw[1] if iw else None}
        cfg = ", ".join(f"{k}={v}" for k, v in t.config.items())
        deps = {"data": base}
        from parceldata.models.registry import get_model

        if get_model(t.model).task.name == "suction":  # its labelled candidates first, once per dataset
            deps["candidates"] = self.graph.add(Job(
                "candidates", {"model": t.model, "profile": self.profile, "config": dict(t.config)}, {"data": base},
                label=f"suction candidates of {t.model} on {base.label}"))
        return self.graph.add(Job("train", key, deps,
                                  label=f"train {t.model}" + (f" ({cfg})" if cfg else "") + f" seed {seed}"))

    def eval(self, t: Train, seed: int, on: str) -> Job:
        run = self.train(t, seed)
        key = {"split": "test", "score_threshold": 0.5}
        return self.graph.add(Job("eval", key, {"run": run, "data": self.data(on)}, label=f"eval {run.label} on {on}"))

    def latency(self, row: Row, seed: int) -> Job:
        p = self.plan
        key = {"warmup": p.latency_warmup, "runs": p.latency_runs, "device": self.ctx.device,
               "threads": self.ctx.threads}
        t = row.train
        assert t is not None
        if row.untrained:
            key.update({"model": t.model, "profile": self.profile, "config": dict(t.config), "seed": seed})
            return self.graph.add(Job("latency", key, {"data": self.data("base")},
                                      label=f"latency {t.model} {dict(t.config)} (untrained) seed {seed}"))
        run = self.train(t, seed)
        return self.graph.add(Job("latency", key, {"run": run, "data": self.data("base")},
                                  label=f"latency of {run.label}"))

    def params(self, t: Train, profile: str) -> Job:
        return self.graph.add(Job("params", {"model": t.model, "profile": profile, "config": dict(t.config)},
                                  label=f"parameters {t.model} {dict(t.config)} ({profile} config)"))

    def pick(self, pk: Pick, seed: int) -> Job:
        p = self.plan
        key = {"policy": pk.policy, "order": pk.order, "k": list(pk.k), "rounds": p.pick_rounds, "seed": seed,
               "preset": p.pick_preset, "parcels": list(p.pick_parcels)}
        deps: dict[str, Job] = {}
        what = f"pick-test {pk.policy} order {pk.order or 'default'} k={pk.k}"
        # The pick scenes are rendered like the base dataset (its image size: the model policy's
        # networks trained on it); the pick test sets its own parcel count and turns pick labels on.
        over = _nest(p.base_overrides)
        if pk.conditions is not None:
            preset, cond, label = CONDITIONS[pk.conditions]
            over = _deep_merge(_deep_merge(over, _preset(preset)), _nest(cond))
            what += f" ({label})"
        if over:
            key["overrides"] = over
        if pk.pipeline is not None:  # the model policy: the pipeline's runs of this seed
            det, grasp = pk.pipeline
            deps["detector"] = self.train(det, seed)
            if grasp is not None:
                deps["grasp"] = self.train(grasp, seed)
            what += f" [{deps['detector'].label} + {deps['grasp'].label if grasp is not None else 'box centre'}]"
        return self.graph.add(Job("pick", key, deps, label=f"{what} seed {seed}"))

    # rows
    def _status(self, row: Row) -> tuple[str, str]:
        if row.why_not:
            return NOT_REBUILT, row.why_not
        if self.profile == "quick" and not row.quick:
            return LEFT_OUT, "left out of the quick profile to fit its budget"
        trains = [row.train] if row.train is not None else []
        if row.pick is not None and row.pick.pipeline is not None:  # the model policy's runs
            trains += [t for t in row.pick.pipeline if t is not None]
        if row.train is None and row.pick is None:
            return NOT_REBUILT, "the row declares neither a model nor a pick test"
        for t in trains:
            if t.model not in self.registered:
                return NOT_REBUILT, f"model {t.model} not available"
            try:
                resolved_config(t.model, self.profile, t.config)
            except (ValueError, TypeError) as e:
                return NOT_REBUILT, f"model {t.model}: {e} (update its row in eval/report_tables.py)"
        return OK, ""

    def row(self, spec: TableSpec, row: Row) -> RowPlan:
        rp = RowPlan(row)
        rp.status, rp.reason = self._status(row)
        if rp.status != OK:
            return rp
        device_kind = "cuda" if self.ctx.device.startswith("cuda") else "cpu"
        for seed in range(self.seeds):
            src: dict[str, Job] = {}
            for c in spec.cols:
                m = row.metrics.get(c.id, c.metric)
                if m is None or (c.device is not None and c.device != device_kind):
                    continue
                if row.pick is not None:
                    src["pick"] = self.pick(row.pick, seed)
                    continue
                t = row.train
                assert t is not None
                if m in LATENCY_KEYS:
                    src["latency"] = self.latency(row, seed)
                elif m == "params_paper":
                    src["params_paper"] = self.params(t, "paper")
                elif m == "params" and row.untrained:
                    src["params"] = self.params(t, self.profile)
                elif m == "params":
                    src["train"] = self.train(t, seed)
                elif not row.untrained:
                    src["eval"] = self.eval(t, seed, row.eval_on)
                    src["train"] = self.train(t, seed)
            rp.jobs.append(src)
            if row.train is not None and not row.untrained:
                base = row.train.base()
                rp.floor_jobs.append(self.eval(base, seed, "base"))
                rp.floor_key = json.dumps({"model": base.model, "config": base.config, "train": base.train},
                                          sort_keys=True)
                self.floor_runs.setdefault(rp.floor_key, {"train": base, "jobs": []})
                if len(self.floor_runs[rp.floor_key]["jobs"]) <= seed:
                    self.floor_runs[rp.floor_key]["jobs"].append(rp.floor_jobs[-1])
        if row.train is not None:
            from parceldata.models.registry import get_model

            rp.task = get_model(row.train.model).task.name
        return rp


# ----------------------------------------------------------------------------- values ---------

def lookup(metrics: dict[str, Any], key: str) -> float | None:
    """``metrics[key]``, following dots into nested dicts (``PA_per_class.pickable``); None if absent."""
    if key in metrics:
        v = metrics[key]
    else:
        v = metrics
        for part in key.split("."):
            if not isinstance(v, dict) or part not in v:
                return None
            v = v[part]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        return None
    return float(v)


@dataclass
class Cell:
    values: list[float | None]  # per seed, in displayed units
    note: str = ""

    @property
    def stats(self) -> tuple[float | None, float | None]:
        return vd.mean_std([v for v in self.values if v is not None])


def _fmt(v: float | None, digits: int) -> str:
    if v is None:
        return "—"
    if digits == 0:
        return f"{v:,.0f}"
    return f"{v:.{digits}f}"


def _fmt_cell(cell: Cell | None, digits: int) -> str:
    if cell is None:
        return "—"
    if cell.note:
        return cell.note
    m, s = cell.stats
    if m is None:
        return "n/a"
    return _fmt(m, digits) + (f" ± {_fmt(s, digits)}" if s is not None else "")


def _paper_text(pc: Any, digits: int) -> str:
    if pc is None:
        return "—"
    if pc.text:
        return pc.text
    return _fmt(pc.value, digits) if pc.value is not None else "—"


@dataclass
class ClaimResult:
    table: str
    text: str
    a: str
    b: str
    col: str
    paper_a: str
    paper_b: str
    paper_delta: float | None
    verdict: vd.Verdict | None
    label: str  # the verdict label, or "not rebuilt" / "left out"
    reason: str


@dataclass
class TableResult:
    spec: TableSpec
    status: str
    reason: str
    rows: dict[str, RowPlan]
    cells: dict[tuple[str, str], Cell]
    claims: list[ClaimResult]
    figures: list[doc.Figure]


class Collector:
    """Values, floors and verdicts from the finished jobs."""

    def __init__(self, planner: Planner, outcomes: dict[str, Outcome]) -> None:
        self.p, self.outcomes = planner, outcomes
        self.smoke = planner.profile == "smoke"
        self.paper = paper_tables()
        self.floors = self._floors()

    def summary(self, job: Job) -> dict[str, Any] | None:
        oc = self.outcomes.get(job.hash)
        return oc.summary if oc is not None and oc.status in ("cached", "ran") else None

    def job_dir(self, job: Job) -> Path:
        return Path(self.outcomes[job.hash].dir)

    def failure(self, jobs: dict[str, Job]) -> str | None:
        for j in jobs.values():
            oc = self.outcomes.get(j.hash)
            if oc is None:
                return f"{j.label}: not run"
            if oc.status == "failed":
                return f"{j.label} failed: {oc.error.strip().splitlines()[-1] if oc.error else '?'}"
            if oc.status == "skipped":
                return f"{j.label} skipped: {oc.error}"
        return None

    def metrics(self, src: dict[str, Job]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name in ("train", "params", "params_paper", "latency", "eval", "pick"):
            if name not in src:
                continue
            s = self.summary(src[name]) or {}
            if name == "eval":
                out.update(s.get("metrics", {}))
            elif name == "params_paper":
                if "params" in s:
                    out["params_paper"] = s["params"]
            elif name == "train":
                if "params" in s:
                    out["params"] = s["params"]
            else:
                out.update({k: v for k, v in s.items() if not isinstance(v, dict) or name == "pick"})
        return out

    def _floors(self) -> dict[str, dict[str, Any]]:
        from parceldata.models.registry import get_model

        out = {}
        for key, fr in self.p.floor_runs.items():
            t: Train = fr["train"]
            task = get_model(t.model).task.name
            floor = FLOORS.get(task)
            vals: list[float | None] = []
            for j in fr["jobs"]:
                s = self.summary(j)
                vals.append(lookup(s.get("metrics", {}), floor.metric) if (s and floor) else None)
            check = vd.check_floor(floor, vals) if floor else None
            out[key] = {"train": t, "task": task, "floor": floor, "check": check}
        return out

    def missed_floor(self, rp: RowPlan) -> str | None:
        if not self.p.plan.floors or rp.floor_key is None:
            return None
        f = self.floors[rp.floor_key]
        t: Train = f["train"]
        name = t.model + (f" ({', '.join(f'{k}={v}' for k, v in t.config.items())})" if t.config else "")
        if f["floor"] is None:
            return f"{name}: no floor stated for task {f['task']!r} (add one to FLOORS in eval/report_tables.py)"
        c: vd.FloorCheck = f["check"]
        if not c.met:
            got = "no value" if c.mean is None else f"{c.mean:.3f}"
            return f"{name} missed its floor {c.floor.describe()} (got {got})"
        return None

    def table(self, spec: TableSpec, plans: dict[str, RowPlan], fig_dir: str) -> TableResult:
        cells: dict[tuple[str, str], Cell] = {}
        raw: dict[tuple[str, str], list[float | None]] = {}
        for rid, rp in plans.items():
            if rp.status != OK:
                continue
            why = None
            for src in rp.jobs:
                why = why or self.failure(src)
            if why:
                rp.status, rp.reason = FAILED, why
                continue
            per_seed = [self.metrics(src) for src in rp.jobs]
            for c in spec.cols:
                m = rp.row.metrics.get(c.id, c.metric)
                if m is None:
                    continue
                raw[(rid, c.id)] = [lookup(ms, m) for ms in per_seed]
        device_kind = "cuda" if self.p.ctx.device.startswith("cuda") else "cpu"
        for rid, rp in plans.items():
            for c in spec.cols:
                if c.metric is None and not rp.row.metrics.get(c.id):
                    continue
                if rp.status != OK:
                    continue
                if c.device is not None and c.device != device_kind:
                    cells[(rid, c.id)] = Cell([], note=f"not measured ({device_kind} run)")
                    continue
                vals = raw.get((rid, c.id), [])
                if c.relative_to is not None:
                    ref = raw.get((c.relative_to, c.id))
                    if rid == c.relative_to:
                        cells[(rid, c.id)] = Cell([], note="(reference)")
                        continue
                    if ref:
                        vals = [None if (v is None or r in (None, 0.0)) else 100.0 * (1.0 - v / r)
                                for v, r in zip(vals, ref)]
                    else:
                        vals = [None] * len(vals)
                    cells[(rid, c.id)] = Cell(vals)
                else:
                    cells[(rid, c.id)] = Cell([None if v is None else v * c.scale for v in vals])
                if all(v is None for v in cells[(rid, c.id)].values):
                    cells[(rid, c.id)].note = "n/a: " + self.why_missing(rp, rp.row.metrics.get(c.id, c.metric))
        claims = [self.claim(spec, cl, plans, cells) for cl in spec.claims]
        status, reason = _table_status(plans)
        figures = self.figures(spec, plans, cells, fig_dir) if status == OK else []
        return TableResult(spec, status, reason, plans, cells, claims, figures)

    def why_missing(self, rp: RowPlan, metric: str | None) -> str:
        """Why a row has no value of ``metric``: evaluate's reason for skipping it, if it gave one."""
        for src in rp.jobs:
            if "eval" in src:
                s = self.summary(src["eval"]) or {}
                reason = (s.get("skipped") or {}).get(metric or "")
                if reason:
                    return reason
        return f"{metric} not produced"

    def paper_cell(self, spec: TableSpec, row: Row, col: Col) -> Any:
        pt = self.paper.get((spec.seed, spec.paper_table))
        if pt is None or row.paper is None:
            return None
        if isinstance(row.paper, tuple):
            return pt.cell(*row.paper) if col.paper is None and col.metric is not None else None
        return pt.cell(row.paper, col.paper) if col.paper else None

    def claim(self, spec: TableSpec, cl: Any, plans: dict[str, RowPlan], cells: dict) -> ClaimResult:
        col = spec.col(cl.col)
        ra, rb = spec.row(cl.a), spec.row(cl.b)
        pa, pb = self.paper_cell(spec, ra, col), self.paper_cell(spec, rb, col)
        va = pa.value if pa is not None else None
        vb = pb.value if pb is not None else None
        delta = (va - vb) if (va is not None and vb is not None) else None
        base = dict(table=spec.id, text=cl.text, a=cl.a, b=cl.b, col=cl.col, paper_a=_paper_text(pa, col.digits),
                    paper_b=_paper_text(pb, col.digits), paper_delta=delta)
        for rid in (cl.a, cl.b):
            rp = plans[rid]
            if rp.status != OK:
                return ClaimResult(**base, verdict=None, label=rp.status, reason=f"row {rid}: {rp.reason}")
        sign = vd.paper_sign(va, vb, cl.sign)
        if sign is None:
            return ClaimResult(**base, verdict=None, label=vd.NO_VERDICT, reason="the paper gives no direction")
        ca, cb = cells.get((cl.a, cl.col)), cells.get((cl.b, cl.col))
        if ca is None or cb is None or ca.note or cb.note:
            why = (ca.note if ca is not None else "") or (cb.note if cb is not None else "") or "no values"
            if self.smoke:
                v = vd.judge([], sign * col.relation, smoke=True)
                return ClaimResult(**base, verdict=v, label=v.label, reason=f"{v.reason} ({why})")
            return ClaimResult(**base, verdict=None, label=vd.NO_VERDICT, reason=why)
        effects = [a - b for a, b in zip(ca.values, cb.values) if a is not None and b is not None]
        missed = [m for m in (self.missed_floor(plans[cl.a]), self.missed_floor(plans[cl.b])) if m]
        deterministic = col.kind == "count" and ra.untrained and rb.untrained
        v = vd.judge(effects, sign * col.relation, smoke=self.smoke, missed_floors=list(dict.fromkeys(missed)),
                     deterministic=deterministic)
        return ClaimResult(**base, verdict=v, label=v.label, reason=v.reason)

    # figures
    def figures(self, spec: TableSpec, plans: dict[str, RowPlan], cells: dict, fig_dir: str) -> list[doc.Figure]:
        figs: list[doc.Figure] = []
        ok = [rp for rp in plans.values() if rp.status == OK]
        base = f"{fig_dir}/{spec.id.replace('.', '_')}"
        for kind in spec.plots:
            if kind == "pr":
                series = []
                for rp in ok:
                    curves = []
                    for src in rp.jobs:
                        if "eval" in src and (self.summary(src["eval"]) or {}).get("pr"):
                            pr = json.loads((self.job_dir(src["eval"]) / "pr.json").read_text())
                            if pr["recall"]:
                                curves.append(pr)
                    if curves:
                        import numpy as np

                        p = np.mean([c["precision"] for c in curves], axis=0)
                        series.append((_row_label(spec, rp.row), curves[0]["recall"], p.tolist()))
                if series:
                    figs.append(doc.Figure(f"{base}_pr.png", f"{spec.id}: precision-recall at IoU 0.5 (test split; "
                                                             f"mean over seeds)",
                                           plots.pr_curves(series, f"{spec.id} {spec.title}")))
            elif kind == "loss":
                series, seen = [], set()
                for rp in ok:
                    src = rp.jobs[0] if rp.jobs else {}
                    if "train" not in src or src["train"].hash in seen:
                        continue
                    seen.add(src["train"].hash)
                    csv = self.job_dir(src["train"]) / "run" / "metrics.csv"
                    if csv.is_file():
                        ep, loss = _loss_history(csv)
                        if ep:
                            series.append((_row_label(spec, rp.row), ep, loss))
                if series:
                    figs.append(doc.Figure(f"{base}_loss.png", f"{spec.id}: training loss per epoch (seed 0, the "
                                                               f"runs' metrics.csv)",
                                           plots.loss_curves(series, f"{spec.id} training loss")))
            elif kind.startswith("bars:") or kind.startswith("curve:"):
                col = spec.col(kind.split(":", 1)[1])
                rows = [rp for rp in ok if (rp.row.id, col.id) in cells]
                if kind.startswith("curve:"):
                    rows = [rp for rp in rows if rp.row.x is not None]
                if not rows:
                    continue
                means = [cells[(rp.row.id, col.id)].stats[0] for rp in rows]
                stds = [cells[(rp.row.id, col.id)].stats[1] for rp in rows]
                pap = [getattr(self.paper_cell(spec, rp.row, col), "value", None) for rp in rows]
                if kind.startswith("bars:"):
                    png = plots.bars([_row_label(spec, rp.row) for rp in rows], means, stds, pap, col.label,
                                     f"{spec.id} {spec.title}")
                    cap = f"{spec.id}: {col.label}, ours (mean ± std over seeds) beside the paper"
                else:
                    png = plots.curve([rp.row.x for rp in rows], means, stds, pap, (spec.x_label or 'x'), col.label,
                                      f"{spec.id} {spec.title}")
                    cap = f"{spec.id}: {col.label} against {(spec.x_label or 'x')}, ours beside the paper"
                figs.append(doc.Figure(f"{base}_{kind.replace(':', '_')}.png", cap, png))
            elif kind == "pick":
                col = next((c for c in spec.cols if c.metric == "sorting_success_pick"), None)
                rows = [rp for rp in ok if rp.row.pick is not None and col is not None and (rp.row.id, col.id) in cells]
                if not rows:
                    continue
                pols = list(dict.fromkeys(rp.row.pick.policy for rp in rows))
                orders = list(dict.fromkeys(rp.row.pick.order or "default" for rp in rows))
                mean = {(rp.row.pick.policy, rp.row.pick.order or "default"): cells[(rp.row.id, col.id)].stats[0]
                        for rp in rows}
                std = {(rp.row.pick.policy, rp.row.pick.order or "default"): cells[(rp.row.id, col.id)].stats[1]
                       for rp in rows}
                figs.append(doc.Figure(f"{base}_pick.png", f"{spec.id}: pick-test success per pick by policy and "
                                                           f"order (mean ± std over seeds)",
                                       plots.pick_grid(pols, orders, mean, std, col.label, f"{spec.id} pick test")))
        return figs


def _loss_history(path: Path) -> tuple[list[float], list[float]]:
    """(epochs, training loss) of a run's metrics.csv (the trainer's one row per epoch)."""
    import csv

    ep, loss = [], []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            if r.get("epoch") and r.get("loss"):
                ep.append(float(r["epoch"]))
                loss.append(float(r["loss"]))
    return ep, loss


def _row_label(spec: TableSpec, row: Row) -> str:
    if row.label:
        return row.label
    if isinstance(row.paper, str):
        return row.paper
    return row.id


def _table_status(plans: dict[str, RowPlan]) -> tuple[str, str]:
    rps = list(plans.values())
    if any(rp.status == OK for rp in rps):
        return OK, ""
    own = [rp for rp in rps if not rp.row.why_not] or rps
    reasons = list(dict.fromkeys(rp.reason for rp in own))
    if own and all(rp.status == LEFT_OUT for rp in own):
        return LEFT_OUT, "left out of the quick profile to fit its budget"
    if own and all(rp.status == FAILED for rp in own):
        return FAILED, "; ".join(reasons)
    return NOT_REBUILT, "; ".join(reasons)


# ------------------------------------------------------------------------------ progress ------

class Progress:
    """One tqdm bar per table (its jobs done / all), or a log line per finished job off a terminal."""

    def __init__(self, table_jobs: dict[str, set[str]], enabled: bool, log: Callable[[str], None]) -> None:
        from tqdm import tqdm

        self.table_jobs, self.log = table_jobs, log
        self.tty = enabled and sys.stderr.isatty()
        self.bars = {}
        if self.tty:
            for k, (tid, jobs) in enumerate(table_jobs.items()):
                self.bars[tid] = tqdm(total=len(jobs), desc=f"{tid:<10}", unit="job", position=k, leave=True,
                                      file=sys.stderr, dynamic_ncols=True)
        self.n, self.total = 0, len(set().union(*table_jobs.values())) if table_jobs else 0

    def __call__(self, job: Job, oc: Outcome) -> None:
        self.n += 1
        tables = [t for t, js in self.table_jobs.items() if job.hash in js]
        for t in tables:
            if t in self.bars:
                self.bars[t].update(1)
        if oc.status != "cached":
            msg = (f"[{self.n}/{self.total}] {oc.status} {job.label or job.kind} ({oc.wall_s:.1f} s) -> "
                   f"{', '.join(tables)}")
            if oc.status == "failed" and oc.error:
                msg += f": {oc.error.strip().splitlines()[-1]}"
            if self.tty:
                from tqdm import tqdm

                tqdm.write(msg, file=sys.stderr)
            else:
                self.log(msg)

    def close(self) -> None:
        for b in self.bars.values():
            b.close()


# ----------------------------------------------------------------------------- document -------

def _closure(jobs: list[Job]) -> set[str]:
    out: set[str] = set()
    stack = list(jobs)
    while stack:
        j = stack.pop()
        if j.hash in out:
            continue
        out.add(j.hash)
        stack.extend(j.deps.values())
    return out


@dataclass
class ReportResult:
    out: Path
    markdown: Path
    html: Path
    tables: list[TableResult]
    outcomes: dict[str, Outcome]
    wall_s: float

    @property
    def claims(self) -> list[ClaimResult]:
        return [c for t in self.tables for c in t.claims]

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for oc in self.outcomes.values():
            out[oc.status] = out.get(oc.status, 0) + 1
        return out


def build_report(profile: str, out: str | Path, *, tables: str | None = None, seeds: int = 1, workers: int = 1,
                 device: str = "cpu", threads: int | None = None, init_weights: dict[str, str] | None = None,
                 progress: bool = True, log: Callable[[str], None] | None = None,
                 dry_run: bool = False) -> ReportResult | None:
    """Rebuild the selected tables for ``profile`` into ``out`` (REPORT.md, REPORT.html, cache/).

    ``dry_run``: log the planned jobs (and which are cached) and return None without running any."""
    import os

    import torch

    if profile not in PLANS:
        raise ConfigError(f"unknown profile {profile!r}; known: {', '.join(PLANS)}", field="--profile")
    if seeds < 1:
        raise ConfigError("must be >= 1", field="--seeds")
    if workers < 1:
        raise ConfigError("must be >= 1", field="--workers")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("--device cuda but no CUDA device is available", field="--device")
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = out / "cache"
    cache.mkdir(exist_ok=True)
    lock = _lock(cache)
    try:
        return _build(profile, out, cache, tables=tables, seeds=seeds, workers=workers, device=device, threads=threads,
                      init_weights=init_weights, progress=progress, log=log, dry_run=dry_run, t0=t0)
    finally:
        os.close(lock)


def _lock(cache: Path) -> int:
    """An exclusive lock on ``cache/.lock`` for the call (two reports writing one cache would race)."""
    import fcntl
    import os

    from parceldata.errors import ParcelDataError

    fd = os.open(cache / ".lock", os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise ParcelDataError("another `parceldata report` is running on this folder", file=cache.parent,
                              hint="wait for it to finish (it resumes where an interrupted call stopped), or "
                                   "choose another --out") from None
    return fd


def _build(profile: str, out: Path, cache: Path, *, tables: str | None, seeds: int, workers: int, device: str,
           threads: int | None, init_weights: dict[str, str] | None, progress: bool, log: Callable[[str], None],
           dry_run: bool, t0: float) -> ReportResult | None:
    import os

    threads = threads or max(1, (os.cpu_count() or 1) // workers)
    ctx = Context(device=device, threads=threads)
    specs = select_tables(tables)
    planner = Planner(profile, seeds, ctx, init_weights)
    plans: dict[str, dict[str, RowPlan]] = {}
    table_jobs: dict[str, set[str]] = {}
    for spec in specs:
        plans[spec.id] = {r.id: planner.row(spec, r) for r in spec.rows}
        jobs = [j for rp in plans[spec.id].values() for src in rp.jobs for j in src.values()]
        jobs += [j for rp in plans[spec.id].values() for j in rp.floor_jobs]
        table_jobs[spec.id] = _closure(jobs)
    ordered = planner.graph.ordered()
    cached = sum(1 for j in ordered if (j.dir(cache) / "done.json").is_file())
    log(f"report ({profile}, {seeds} seed(s), {workers} worker(s), {threads} thread(s) per job, {device}): "
        f"{len(specs)} table(s), {len(ordered)} job(s), {cached} cached")
    for spec in specs:
        n_ok = sum(rp.status == OK for rp in plans[spec.id].values())
        log(f"  {spec.id:<10} {len(table_jobs[spec.id]):>3} job(s), {n_ok}/{len(spec.rows)} row(s) to rebuild")
    if dry_run:
        for j in ordered:
            done = (j.dir(cache) / "done.json").is_file()
            log(f"  {'cached' if done else 'to run':<7} {j.kind:<8} {j.hash}  {j.label}")
        return None
    prog = Progress(table_jobs, progress, log)
    try:
        outcomes = execute(ordered, cache, workers=workers, ctx=ctx, on_event=prog)
    finally:
        prog.close()
    col = Collector(planner, outcomes)
    results = [col.table(spec, plans[spec.id], "figures") for spec in specs]
    wall = time.perf_counter() - t0
    blocks = render(results, col, planner, outcomes, wall, specs)
    md, page = doc.write(blocks, out, f"ParcelData reproduction report ({profile})")
    from parceldata import io

    io.atomic_write_json(out / "jobs.json", {
        "profile": profile, "seeds": seeds, "tables": [s.id for s in specs],
        "jobs": [{"job": j.hash, "kind": j.kind, "label": j.label, "status": outcomes[j.hash].status,
                  "wall_s": round(outcomes[j.hash].wall_s, 3), "tables": sorted(t for t, js in table_jobs.items()
                                                                               if j.hash in js)}
                 for j in ordered]})
    return ReportResult(out, md, page, results, outcomes, wall)


def _verdict_cell(c: ClaimResult) -> str:
    return f"**{c.label}**"


def _effect_text(c: ClaimResult, digits: int) -> str:
    v = c.verdict
    if v is None or v.effect is None:
        return "—"
    s = f"{v.effect:+.{digits}f}"
    if v.std is not None:
        s += f" ± {v.std:.{digits}f}"
    s += f" (n={v.n})"
    return s


def _std_units(c: ClaimResult) -> str:
    v = c.verdict
    if v is None or v.standardized is None:
        return "—"
    return f"{v.standardized:+.1f}"


def render(results: list[TableResult], col: Collector, planner: Planner, outcomes: dict[str, Outcome], wall: float,
           specs: list[TableSpec]) -> list[doc.Block]:
    import torch

    p, plan = planner, planner.plan
    titles = paper_titles()
    b: list[doc.Block] = [doc.Heading(1, f"ParcelData reproduction report — profile `{p.profile}`")]
    counts: dict[str, int] = {}
    for oc in outcomes.values():
        counts[oc.status] = counts.get(oc.status, 0) + 1
    ran_s = sum(oc.wall_s for oc in outcomes.values() if oc.status == "ran")
    b.append(doc.Para(
        f"{len(specs)} table(s), {p.seeds} training seed(s) (0..{p.seeds - 1}), device {p.ctx.device}, "
        f"{p.ctx.threads} torch thread(s) per job; torch {torch.__version__}, Python {platform.python_version()}. "
        f"Wall time of this call: {wall:.1f} s; jobs: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
        + f" (the jobs that ran took {ran_s:.1f} s)."))
    if p.profile == "smoke":
        b.append(doc.Para("**Smoke profile:** tiny models on tiny data exercise every table's machinery; every verdict "
                          "is marked \"not meaningful\" and no floor is required."))
    b.append(doc.Para("Verdict rules: **reproduced** when our difference between the two rows has the paper's sign and "
                      "exceeds its seed-to-seed standard deviation (sample std over the seeds, paired per seed); "
                      "**not reproduced** when the opposite sign exceeds it; **inconclusive** otherwise (also with one "
                      "seed, except for deterministic counts). A model below its floor gives **no verdict**. The "
                      "effect is ours(a) − ours(b) in the displayed units, and in units of its std."))
    # verdict summary
    b.append(doc.Heading(2, "Verdicts", "verdicts"))
    rows = []
    for t in results:
        for c in t.claims:
            d = t.spec.col(c.col).digits
            pd_ = "—" if c.paper_delta is None else f"{c.paper_delta:+.{d}f}"
            rows.append([t.spec.id, c.text, pd_, _effect_text(c, d), _std_units(c), _verdict_cell(c)])
    b.append(doc.Table(["table", "claim (a vs b)", "paper a − b", "ours a − b (mean ± std)", "effect / std", "verdict"],
                       rows) if rows else doc.Para("No claim in the selected tables."))
    tally: dict[str, int] = {}
    for r in rows:
        tally[r[-1].strip("*")] = tally.get(r[-1].strip("*"), 0) + 1
    if tally:
        b.append(doc.Para("Tally: " + ", ".join(f"{v} {k}" for k, v in sorted(tally.items())) + "."))
    # not rebuilt
    nr = [[t.spec.id, t.spec.title, t.status, t.reason] for t in results if t.status != OK]
    nr += [[t.spec.id, _row_label(t.spec, rp.row), rp.status, rp.reason] for t in results if t.status == OK
           for rp in t.rows.values() if rp.status != OK]
    b.append(doc.Heading(2, "Not rebuilt", "not-rebuilt"))
    b.append(doc.Table(["table", "table / row", "status", "why"], nr) if nr else doc.Para("Every selected row was "
                                                                                           "rebuilt."))
    # floors
    b.append(doc.Heading(2, "Floors", "floors"))
    frows = []
    for f in col.floors.values():
        t: Train = f["train"]
        c = f["check"]
        name = t.model + (f" ({', '.join(f'{k}={v}' for k, v in t.config.items())})" if t.config else "")
        if f["floor"] is None:
            frows.append([name, f["task"], "none stated", "—", "—", "no verdict"])
            continue
        per = ", ".join(f"{v:.3f}" for v in c.values) or "—"
        status = ("met" if c.met else "missed") + ("" if plan.floors else " (not required in smoke)")
        frows.append([name, f["task"], c.floor.describe(), "—" if c.mean is None else f"{c.mean:.3f}", per, status])
    b.append(doc.Para("Each trained model's metric on the base dataset's held-out test split (mean over seeds). In "
                      "the quick and paper profiles a model below its floor gets no verdict."))
    b.append(doc.Table(["model", "task", "floor", "mean", "per seed", "status"], frows) if frows
             else doc.Para("No trained model in the selected tables."))
    # settings
    b.append(doc.Heading(2, "Profile settings", "settings"))
    b += settings_blocks(col, planner)
    # the tables
    for seed in dict.fromkeys(t.spec.seed for t in results):
        b.append(doc.Heading(2, f"Seed {seed}: {titles.get(seed, '')}", f"seed-{seed}"))
        for t in results:
            if t.spec.seed == seed:
                b += table_blocks(t, col)
    # jobs
    b.append(doc.Heading(2, "Jobs", "jobs"))
    kinds: dict[tuple[str, str], list[float]] = {}
    for j in planner.graph.ordered():
        oc = outcomes[j.hash]
        kinds.setdefault((j.kind, oc.status), []).append(oc.wall_s)
    b.append(doc.Table(["kind", "status", "jobs", "seconds"],
                       [[k, s, str(len(v)), f"{sum(v):.1f}"] for (k, s), v in sorted(kinds.items())]))
    b.append(doc.Para("Every dataset and run is cached under `cache/<kind>/<hash>/` (the hash covers the job's config "
                      "and its inputs' hashes; `done.json` marks a finished job); `jobs.json` lists this call's jobs "
                      "and `cache/jobs.log` every call's."))
    return b


def settings_blocks(col: Collector, planner: Planner) -> list[doc.Block]:
    plan: Plan = planner.plan
    b: list[doc.Block] = []
    items = [f"budget: {plan.budget}",
             f"base dataset: preset `{plan.base_preset}` with "
             + ", ".join(f"`{k}={v}`" for k, v in plan.base_overrides.items())
             + f"; {plan.scenes} scenes (splits 0.8 / 0.1 / 0.1), generator seed {plan.data_seed}",
             f"condition suites (seed 003 Table 4.1): {plan.condition_scenes} test-only scenes each, generator seed "
             f"{plan.data_seed + 1}: " + "; ".join(f"{k} = preset `{v[0]}`" + (f" + {v[1]}" if v[1] else "")
                                                   for k, v in CONDITIONS.items()),
             "epochs: " + (", ".join(f"{k} {v}" for k, v in plan.epochs.items()) or "—")
             + (f"; others {plan.default_epochs}" if plan.default_epochs else "; others: the model's profile")
             + f"; fine-tuning after pruning {plan.finetune_epochs}",
             f"pick tests: {plan.pick_rounds} round(s) per seed, preset `{plan.pick_preset}`, "
             f"{plan.pick_parcels[0]}-{plan.pick_parcels[1]} parcels",
             f"timings: {plan.latency_warmup} warm-up + {plan.latency_runs} timed batch-1 calls, run alone after the "
             f"other jobs; {planner.ctx.threads} thread(s), {planner.ctx.device}",
             "floors: " + ", ".join(f"{k}: {f.describe()}" for k, f in FLOORS.items())
             + ("" if plan.floors else " (reported, not required, in smoke)")]
    if planner.init_weights:
        items.append("init weights: " + ", ".join(f"{m}: {p[0]}" for m, p in planner.init_weights.items()))
    b.append(doc.Bullets(items))
    rows, seen = [], set()
    for j in planner.graph.ordered():
        if j.kind != "train" or j.key.get("seed") != 0 or j.key.get("finetune"):
            continue
        s = col.summary(j)
        if s is None or j.hash in seen:
            continue
        seen.add(j.hash)
        cfg = ", ".join(f"{k}={v}" for k, v in j.key["config"].items()) or "profile"
        best = s.get("best_val")
        rows.append([j.key["model"], cfg, str(s.get("input_size") or "—"), str(s.get("width") or "—"),
                     f"{s.get('params', 0):,}", f"{s.get('epochs_done')}/{s.get('epochs')}", str(s.get("batch_size")),
                     f"{s.get('optimizer')} {s.get('lr')}",
                     "—" if best is None or best < 0 else f"{s.get('metric')} {best:.3f}"])
    if rows:
        b.append(doc.Para(f"Trained models (seed 0; the `{planner.profile}` profiles of the registry with the rows' "
                          f"config fields):"))
        b.append(doc.Table(["model", "config", "input", "width", "parameters", "epochs", "batch", "optimizer lr",
                            "best val"], rows))
    return b


def table_blocks(t: TableResult, col: Collector) -> list[doc.Block]:
    spec = t.spec
    pt = col.paper.get((spec.seed, spec.paper_table))
    title = f"{spec.id} — {spec.paper_table}: {spec.title}"
    b: list[doc.Block] = [doc.Heading(3, title, spec.id)]
    if pt is not None and pt.caption:
        b.append(doc.Para(f"Paper: \"{pt.caption}\"" + (f" ({pt.source})" if pt.source else "")))
    if t.status != OK:
        b.append(doc.Para(f"**{t.status}**: {t.reason}"))
    header = ["row"]
    cols: list[tuple[str, Col]] = []
    pinned = any(isinstance(r.paper, tuple) for r in spec.rows)
    for c in spec.cols:
        if c.paper is not None or (pinned and c.metric is not None):
            header.append(f"paper: {c.paper}" if c.paper else "paper (mean over objects)")
            cols.append(("paper", c))
        if c.metric is not None:
            header.append(f"ours: {c.label}")
            cols.append(("ours", c))
    header.append("notes")
    rows = []
    for r in spec.rows:
        rp = t.rows[r.id]
        line = [_row_label(spec, r)]
        for which, c in cols:
            if which == "paper":
                line.append(_paper_text(col.paper_cell(spec, r, c) if c.paper or isinstance(r.paper, tuple) else None,
                                        c.digits))
            else:
                line.append(_fmt_cell(t.cells.get((r.id, c.id)), c.digits) if rp.status == OK else "—")
        note = "" if rp.status == OK else f"{rp.status}: {rp.reason}"
        if rp.status == OK and rp.floor_key is not None and col.p.plan.floors:
            miss = col.missed_floor(rp)
            note = miss or note
        line.append(note)
        rows.append(line)
    b.append(doc.Table(header, rows))
    if t.claims:
        crow = []
        for c in t.claims:
            d = spec.col(c.col).digits
            crow.append([c.text, f"{c.a} vs {c.b}", f"{c.paper_a} vs {c.paper_b}",
                         "—" if c.paper_delta is None else f"{c.paper_delta:+.{d}f}", _effect_text(c, d),
                         _std_units(c), _verdict_cell(c), c.reason])
        b.append(doc.Table(["claim", "rows", "paper", "paper a − b", "ours a − b", "effect / std", "verdict", "why"],
                           crow))
    if spec.notes:
        b.append(doc.Para("Not comparable / choices:"))
        b.append(doc.Bullets(list(spec.notes)))
    b += t.figures
    return b
