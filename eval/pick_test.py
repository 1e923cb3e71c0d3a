"""The closed-loop simulated pick test (``parceldata pick-test``, issue 10).

Round i draws its scene from seed ``scene_seed(seed, "test", i)`` (``synth/seeds.py``: the test
stream, disjoint from the train and val streams) with at least 6 parcels, settles it in PyBullet and
then repeats one step:

1. **render** RGB-D with the sensor models (``synth.scene.sensor_images``);
2. **perceive** with the policy:
   - ``oracle``: the ground-truth labels of the scene as it is now (``synth.labelling`` on the new
     render) and the ground-truth pick rule (``synth.pick.next_pick``: nothing rests on the parcel,
     its face is exposed from above, the gripper seals and holds, and a trial of the pick in this
     world, from the recorded poses, succeeds; the world is put back before the real pick);
   - ``heuristic``: the face centre of the highest visible parcel: the RANSAC sorting plane of each
     visible parcel's pixels in the noisy depth (``eval.grasp``), its inliers' centre and normal.
     No learning; the instance masks come from the renderer (perfect segmentation), so the baseline
     isolates the grasp rule;
   - ``random``: a random visible parcel, its grasp as the heuristic's (the floor);
   - ``model``: the perception pipeline of a pipeline file (``eval.pipeline``: detector, grasp model,
     grasp pose from depth, order). It sees only what a cell's camera gives: the rendered RGB, the
     sensor depth, the intrinsics and the camera's extrinsics (calibration). Its first pick (``order``
     0) is executed; the parcel seen at its grasp pixel in the render's instance map is logged as the
     ``target`` (bookkeeping only: 0 when the pixel shows no parcel). Torch runs with one thread
     during its rounds, so a round's bytes do not depend on the process's thread count;
3. **choose** with the ``--order`` strategy (``eval.order``: rsdnn, vsmt or vsmf; default per
   policy: vsmf for the oracle, height for the heuristic, the pipeline file's for the model; ``random``
   ignores it);
4. **run the gripper** (``synth.gripper``: approach, seal, vacuum, lift, place) and let the rest settle;
5. **log** the pick: amodal boxes of the parcels before and after (so a parcel that is merely
   uncovered does not count as moved), success, target, cause and the simulated cycle time.

A pick succeeds when the chosen parcel is placed on the conveyor and no other parcel moved beyond the
pick thresholds (``pick.max_translation_mm``, ``pick.max_rotation_deg``) or left the workspace. A round
ends when the bin is empty, after 2 consecutive failures (VGN's clutter-removal protocol), at the step
limit (2 x its parcels), or when the policy finds nothing to pick.

Determinism: a round is a pure function of (config, seed, policy, order, k, index), so the pick log
is the same bytes whatever the number of workers. Wall-clock times go to the summary only.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from parceldata.eval import grasp as grasp_mod
from parceldata.eval import order as order_mod
from parceldata.eval import stability

from parceldata import camera, io, masks
from parceldata.errors import ConfigError
from parceldata.formats import picklog

POLICIES: tuple[str, ...] = ("oracle", "heuristic", "random", "model")
ORDERS: tuple[str, ...] = order_mod.STRATEGIES
MIN_PARCELS = 6
MIN_REGION_PX = 30  # visible pixels a parcel needs before the heuristic and random policies consider it
ROBOT_BASE_WORLD = order_mod.ROBOT_BASE_WORLD  # where rsdnn measures "nearest to the robot" from
VSMF_HEIGHT_M = order_mod.VSMF_HEIGHT_M  # eq. 2's h range here: the bin floor to the top of a tall stack


@dataclass(frozen=True)
class PickTestConfig:
    policy: str
    rounds: int
    seed: int
    order: str | None = None
    k: tuple[float, float, float] = (2.0, 1.0, 1.0)
    preset: str = "default"
    parcels: tuple[int, int] | None = None  # per round; default: the preset's range raised to >= 6
    max_failures: int = 2
    rerun: bool = True
    pipeline: Any = None  # policy "model": a parceldata.eval.pipeline.PipelineSpec (its order and k are ours)
    overrides: dict[str, Any] | None = None  # generator settings over the preset (nested, as load_config takes)

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ConfigError(f"unknown policy {self.policy!r}; known: {', '.join(POLICIES)}", field="--policy")
        if (self.policy == "model") != (self.pipeline is not None):
            raise ConfigError("the model policy needs a pipeline (and only it takes one)", field="--model")
        if self.pipeline is not None and (self.order != self.pipeline.config.order
                                          or tuple(self.k) != tuple(self.pipeline.config.k)):
            raise ConfigError(f"order {self.order!r} and k {self.k} must be the pipeline's "
                              f"({self.pipeline.config.order!r}, {self.pipeline.config.k})", field="--order")
        if self.order is not None and self.order not in ORDERS:
            raise ConfigError(f"unknown order {self.order!r}; known: {', '.join(ORDERS)}", field="--order")
        if self.rounds < 1:
            raise ConfigError("must be >= 1", field="--rounds")
        if self.seed < 0:
            raise ConfigError("must be >= 0", field="--seed")
        if self.parcels is not None and not (MIN_PARCELS <= self.parcels[0] <= self.parcels[1] <= 60):
            raise ConfigError(f"must lie within [{MIN_PARCELS}, 60] (the papers' rounds hold at least 6 parcels)",
                              field="--parcels")


def generator_config(ptc: PickTestConfig) -> Any:
    """The generator config of the rounds: the preset, its parcel count raised to at least 6."""
    from parceldata.synth.config import load_config

    cfg = load_config(ptc.preset, overrides=ptc.overrides or None)
    lo, hi = ptc.parcels if ptc.parcels is not None else cfg.parcels.count
    lo, hi = max(lo, MIN_PARCELS), max(hi, MIN_PARCELS)
    return replace(cfg, parcels=replace(cfg.parcels, count=(lo, hi)), pick=replace(cfg.pick, enabled=True))


@dataclass
class Timing:
    simulation_s: float = 0.0
    rendering_s: float = 0.0
    perception_s: float = 0.0
    stages_s: dict[str, float] = field(default_factory=dict)  # the model policy: per pipeline stage


@dataclass
class RoundResult:
    """One round: its pick-log record (deterministic) and its wall-clock timing (not)."""

    index: int
    record: picklog.Round
    timing: Timing = field(default_factory=Timing)
    rrd: str | None = None


@dataclass(frozen=True)
class Choice:
    target: int
    point_world: np.ndarray
    normal_world: np.ndarray


# ------------------------------------------------------------------------------ one observation --

class _Observation:
    """The scene as the camera sees it now, and its ground-truth labels."""

    def __init__(self, gen, spec, sim, present: list[int], rng: np.random.Generator) -> None:
        from parceldata.synth.labelling import label_parcels
        from parceldata.synth.scene import sensor_images
        from parceldata.synth.spec import with_parcels

        t0 = time.perf_counter()
        self.spec = with_parcels(spec, tuple(q for q in spec.parcels if q.instance_id in present))
        self.poses = sim.poses()
        render = sim.render(spec.camera, spec.light)
        self.rgb, self.depth = sensor_images(gen, spec, render, rng)
        self.render_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        self.instances = render.instances
        self.parcels, _, _ = label_parcels(self.spec, self.poses, render.instances, render.depth_m, sim.supports(),
                                           gen.labels)
        self.label_s = time.perf_counter() - t1

    def amodal_boxes(self) -> dict[int, list[float]]:
        """instance id -> COCO box of the parcel's whole projection (clipped to the image)."""
        out = {}
        for q in self.parcels:
            if q.amodal_mask is None:
                continue
            m = masks.decode(q.amodal_mask)
            if m.any():
                out[q.instance_id] = [float(x) for x in masks.bbox_of_mask(m)]
        return out


# ------------------------------------------------------------------------------------ policies --

def _rank(order: str, positions: np.ndarray, normals: np.ndarray, heights: np.ndarray, occ: np.ndarray,
          conf: np.ndarray, k: tuple[float, float, float]) -> np.ndarray:
    if order == "rsdnn":
        return order_mod.rsdnn_order(positions, np.asarray(ROBOT_BASE_WORLD))
    if order == "vsmt":
        return order_mod.vsmt_order(conf)
    if order == "vsmf":
        cfg = order_mod.VsmfConfig(k_od=k[0], k_nv=k[1], k_h=k[2], h_min=VSMF_HEIGHT_M[0], h_max=VSMF_HEIGHT_M[1])
        return order_mod.vsmf_order(occ, normals, heights, cfg)
    return np.argsort(-heights, kind="stable")  # "height": highest first


def choose_oracle(obs: _Observation, gen, ptc: PickTestConfig, grip) -> Choice | None:
    from parceldata.synth.pick import label_grasps, next_pick

    T_wc = np.asarray(obs.spec.camera.T_world_cam)
    cands = [q for q in obs.parcels if q.grasp is not None and q.grasp.point_cam is not None
             and q.sorting_face is not None and q.sorting_face.normal_world is not None]
    if not cands:
        return None
    pts = camera.transform(T_wc, np.array([q.grasp.point_cam for q in cands]))
    normals = np.array([q.sorting_face.normal_world for q in cands])
    occ = np.array([q.occlusion_degree or 0.0 for q in cands])
    idx = _rank(ptc.order or "vsmf", pts, normals, pts[:, 2], occ, np.ones(len(cands)), ptc.k)
    grasps = label_grasps(obs.spec, obs.poses, obs.parcels)
    iid, _ = next_pick(grip, obs.spec, gen, grasps, [cands[i].instance_id for i in idx])
    if iid is None:
        return None
    T = obs.poses[iid]
    local, n_local = grasps[iid]
    return Choice(iid, T[:3, :3] @ local + T[:3, 3], T[:3, :3] @ n_local)


def _region_grasps(obs: _Observation, rng: np.random.Generator) -> list[tuple[int, np.ndarray, np.ndarray, int]]:
    """(instance id, point, outward normal (world), visible pixels) of every visible parcel from the
    RANSAC sorting plane of its pixels in the sensor depth (``eval.grasp``)."""
    K = np.asarray(obs.spec.camera.K)
    T_wc = np.asarray(obs.spec.camera.T_world_cam)
    out = []
    ids, counts = np.unique(obs.instances[obs.instances > 0], return_counts=True)
    for iid, n in zip(ids.tolist(), counts.tolist(), strict=True):
        if n < MIN_REGION_PX:
            continue
        try:
            g = grasp_mod.grasp_pose_from_region(obs.instances == iid, obs.depth, K, rng, min_points=MIN_REGION_PX)
        except ValueError:
            continue
        p = camera.transform(T_wc, g.position_cam[None])[0]
        nrm = camera.rotate(T_wc, g.normal_cam[None])[0]
        out.append((int(iid), p, nrm, int(n)))
    return out


def choose_heuristic(obs: _Observation, rng: np.random.Generator, ptc: PickTestConfig) -> Choice | None:
    regions = _region_grasps(obs, rng)
    if not regions:
        return None
    pts = np.array([r[1] for r in regions])
    normals = np.array([r[2] for r in regions])
    area = np.array([r[3] for r in regions], dtype=np.float64)
    idx = _rank(ptc.order or "height", pts, normals, pts[:, 2], np.ones(len(regions)), area / area.max(), ptc.k)
    r = regions[int(idx[0])]
    return Choice(r[0], r[1], r[2])


def choose_random(obs: _Observation, rng: np.random.Generator) -> Choice | None:
    regions = _region_grasps(obs, rng)
    if not regions:
        return None
    r = regions[int(rng.integers(len(regions)))]
    return Choice(r[0], r[1], r[2])


def choose_model(obs: _Observation, pipe: Any, rng: np.random.Generator, timing: Timing) -> Choice | None:
    """The pipeline's first pick on the camera's view (RGB, sensor depth, K, T_world_cam); None when it finds
    no parcel with a grasp pose."""
    K = np.asarray(obs.spec.camera.K)
    T_wc = np.asarray(obs.spec.camera.T_world_cam)
    out = pipe.run_image(obs.rgb, obs.depth, K, T_wc, rng)
    for k, v in out.times_ms.items():
        if k != "total":
            timing.stages_s[k] = timing.stages_s.get(k, 0.0) + v / 1000.0
    i = out.first_pick()
    if i is None:
        return None
    pose = out.poses[i]
    u, v = (int(round(x)) for x in pose.point_px)
    h, w = obs.instances.shape
    target = int(obs.instances[v, u]) if 0 <= v < h and 0 <= u < w else 0
    return Choice(target, camera.transform(T_wc, pose.position_cam[None])[0],
                  camera.rotate(T_wc, pose.normal_cam[None])[0])


@contextlib.contextmanager
def _torch_threads(n: int | None):
    if n is None:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# --------------------------------------------------------------------------------------- a round --

def _settled_scene(gen, rng: np.random.Generator):
    from parceldata.synth.scene import GenerationError, settled_spec
    from parceldata.synth.sim import Simulator

    for _ in range(gen.physics.max_attempts):
        sim = Simulator(gen.physics, renderer=gen.renderer)
        spec, _, _ = settled_spec(gen, rng, sim)
        if spec is not None:
            return sim, spec
        sim.close()
    raise GenerationError("no valid scene for this round", field="physics.max_attempts")


def run_round(ptc: PickTestConfig, index: int, rrd_dir: str | Path | None = None) -> RoundResult:
    """Play round ``index``; writes ``rrd_dir/round_<index>.rrd`` when given and ``ptc.rerun``."""
    with _torch_threads(1 if ptc.policy == "model" else None):
        return _run_round(ptc, index, rrd_dir)


def _run_round(ptc: PickTestConfig, index: int, rrd_dir: str | Path | None) -> RoundResult:
    from parceldata.synth.gripper import SuctionGripper
    from parceldata.synth.pick import execute_pick
    from parceldata.synth.seeds import scene_seed

    gen = generator_config(ptc)
    seed = scene_seed(ptc.seed, "test", index)
    rng = np.random.default_rng(seed)
    timing = Timing()
    pipe = None
    if ptc.policy == "model":
        from parceldata.eval.pipeline import Pipeline

        pipe = Pipeline.from_spec(ptc.pipeline)
    t0 = time.perf_counter()
    sim, spec = _settled_scene(gen, rng)
    timing.simulation_s += time.perf_counter() - t0
    policy_rng = np.random.default_rng([seed, POLICIES.index(ptc.policy)])
    frames = []
    try:
        grip = SuctionGripper(gen.gripper, sim, {q.instance_id: q.shape for q in spec.parcels})
        present = [q.instance_id for q in spec.parcels]
        picks: list[picklog.Pick] = []
        fails, end = 0, "step_limit"
        obs = _Observation(gen, spec, sim, present, rng)
        timing.rendering_s += obs.render_s
        for _ in range(2 * len(spec.parcels)):
            if not present:
                end = "empty"
                break
            if fails >= ptc.max_failures:
                end = "two_failures"
                break
            t1 = time.perf_counter()
            if ptc.policy == "oracle":
                choice = choose_oracle(obs, gen, ptc, grip)
            elif ptc.policy == "heuristic":
                choice = choose_heuristic(obs, policy_rng, ptc)
            elif ptc.policy == "model":
                choice = choose_model(obs, pipe, policy_rng, timing)
            else:
                choice = choose_random(obs, policy_rng)
            # The model policy does not see the ground-truth labelling (made for the log's boxes).
            timing.perception_s += (0.0 if ptc.policy == "model" else obs.label_s) + time.perf_counter() - t1
            if choice is None:
                end = "no_candidate"
                break
            boxes_before = obs.amodal_boxes()
            t2 = time.perf_counter()
            out = execute_pick(grip, spec, gen, choice.point_world, choice.normal_world, choice.target)
            attempt, picked, success, cause = out.attempt, out.picked, out.success, out.cause
            present = sim.parcel_ids()
            timing.simulation_s += time.perf_counter() - t2
            obs_after = _Observation(gen, spec, sim, present, rng)
            timing.rendering_s += obs_after.render_s
            picks.append(picklog.Pick(picked=int(picked), success=bool(success),
                                      boxes_before=boxes_before, boxes_after=obs_after.amodal_boxes(),
                                      target=int(choice.target), cause=cause, cycle_s=round(attempt.cycle_s, 4)))
            if ptc.rerun and rrd_dir is not None:
                from parceldata.viz.pick_log import PickFrame

                frames.append(PickFrame(
                    rgb=obs.rgb, depth_m=obs.depth, K=np.asarray(spec.camera.K),
                    T_world_cam=np.asarray(spec.camera.T_world_cam), point_world=choice.point_world,
                    normal_world=choice.normal_world, cup_radius_m=grip.radius_m, success=bool(success),
                    text=f"pick {len(picks) - 1}: target {choice.target}, picked {attempt.picked}: "
                         f"{'success' if success else cause} ({attempt.detail})"))
            fails = 0 if success else fails + 1
            obs = obs_after
        else:
            end = "empty" if not present else ("two_failures" if fails >= ptc.max_failures else "step_limit")
    finally:
        sim.close()
    rrd = None
    if ptc.rerun and rrd_dir is not None:
        from parceldata.viz.pick_log import write_round

        rrd_path = Path(rrd_dir) / f"round_{index:04d}.rrd"
        write_round(rrd_path, frames, recording_id=f"pick-test-{ptc.policy}-{ptc.seed}-{index}")
        rrd = rrd_path.name
    record = picklog.Round(n_parcels=len(spec.parcels), picks=tuple(picks), seed=int(seed), end=end)
    return RoundResult(index=index, record=record, timing=timing, rrd=rrd)


def _worker(args: tuple[PickTestConfig, int, str | None]) -> RoundResult:
    return run_round(*args)


# ---------------------------------------------------------------------------------- the test --

def run_pick_test(ptc: PickTestConfig, out: str | Path, *, workers: int = 1,
                  on_round: Callable[[RoundResult], None] | None = None) -> dict[str, Any]:
    """Play ``ptc.rounds`` rounds (``workers`` processes) and write into ``out``: ``picks.json`` (the pick
    log), ``summary.json``, ``summary.md`` and ``rerun/round_<i>.rrd``. Returns the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rrd_dir = out / "rerun"
    if ptc.rerun:
        rrd_dir.mkdir(exist_ok=True)
    jobs = [(ptc, i, str(rrd_dir)) for i in range(ptc.rounds)]
    results: dict[int, RoundResult] = {}
    t0 = time.perf_counter()
    if workers <= 1:
        for j in jobs:
            r = _worker(j)
            results[r.index] = r
            if on_round:
                on_round(r)
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
            futs = [ex.submit(_worker, j) for j in jobs]
            for f in cf.as_completed(futs):
                r = f.result()
                results[r.index] = r
                if on_round:
                    on_round(r)
    wall = time.perf_counter() - t0
    ordered = [results[i] for i in range(ptc.rounds)]
    picklog.write_pick_log(out / "picks.json", [r.record for r in ordered])
    summary = summarize(ordered, ptc, wall_s=wall, workers=workers)
    io.atomic_write_json(out / "summary.json", summary)
    io.atomic_write_bytes(out / "summary.md", summary_markdown(summary).encode())
    return summary


def summarize(results: list[RoundResult], ptc: PickTestConfig, *, wall_s: float, workers: int) -> dict[str, Any]:
    """Success per pick and per round, stability at IoU 0.7 (``eval.stability``), failure causes, time split."""
    rounds = [r.record for r in results]
    shares = [stability.pick_stability(p.boxes_before, p.boxes_after, p.picked) for rd in rounds for p in rd.picks]
    outcomes = [stability.RoundOutcome(n_parcels=rd.n_parcels, attempts=len(rd.picks), sorted=rd.sorted)
                for rd in rounds]
    picks = [p for rd in rounds for p in rd.picks]
    causes = {c: sum(p.cause == c for p in picks) for c in picklog.CAUSES}
    ends = {e: sum(rd.end == e for rd in rounds) for e in picklog.ROUND_ENDS}
    t = Timing()
    for r in results:
        t.simulation_s += r.timing.simulation_s
        t.rendering_s += r.timing.rendering_s
        t.perception_s += r.timing.perception_s
        for k, v in r.timing.stages_s.items():
            t.stages_s[k] = t.stages_s.get(k, 0.0) + v
    n = max(len(picks), 1)
    extra: dict[str, Any] = {}
    if ptc.pipeline is not None:
        extra["pipeline"] = {"detector": ptc.pipeline.detector, "grasp": ptc.pipeline.grasp,
                             "score_threshold": ptc.pipeline.config.score_threshold}
    if ptc.overrides:
        extra["overrides"] = ptc.overrides
    return {
        "policy": ptc.policy, "order": ptc.order, "k": list(ptc.k), "preset": ptc.preset, "seed": ptc.seed,
        "rounds": len(rounds), "picks": len(picks), "parcels": sum(rd.n_parcels for rd in rounds),
        "sorted": sum(rd.sorted for rd in rounds),
        **stability.sorting_success(outcomes),
        **stability.stability_summary(shares), "stability_iou": stability.STABLE_IOU,
        "failure_causes": causes, "round_ends": ends,
        "cycle_s_mean": (sum(p.cycle_s or 0.0 for p in picks) / n) if picks else None,
        "compute_s": {"simulation": round(t.simulation_s, 3), "rendering": round(t.rendering_s, 3),
                      "perception": round(t.perception_s, 3), "wall": round(wall_s, 3), "workers": workers,
                      "per_pick": round((t.simulation_s + t.rendering_s + t.perception_s) / n, 4),
                      **({"perception_stages": {k: round(v, 3) for k, v in t.stages_s.items()}} if t.stages_s else {})},
        **extra,
    }


def _pct(x: float | None) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f} %"


def summary_markdown(s: dict[str, Any]) -> str:
    c = s["compute_s"]
    lines = [
        f"# Pick test: policy `{s['policy']}`, order `{s['order'] or 'default'}`, preset `{s['preset']}`, "
        f"seed {s['seed']}",
        "",
        "| metric | value |", "| --- | --- |",
        f"| rounds | {s['rounds']} |", f"| picks attempted | {s['picks']} |",
        f"| parcels sorted | {s['sorted']} of {s['parcels']} |",
        f"| success per pick | {_pct(s['sorting_success_pick'])} |",
        f"| success per round | {_pct(s['sorting_success_round'])} |",
        f"| stability (IoU {s['stability_iou']}, seed 001 Table 6) | {_pct(s['stability_map'])} |",
        f"| picks that moved nothing | {_pct(s['stable_pick_rate'])} |",
        f"| simulated cycle time per pick | {s['cycle_s_mean'] or 0:.2f} s |",
        "", "## Failure causes", "", "| cause | picks |", "| --- | --- |",
        *[f"| {k.replace('_', ' ')} | {v} |" for k, v in s["failure_causes"].items()],
        "", "## Round ends", "", "| end | rounds |", "| --- | --- |",
        *[f"| {k.replace('_', ' ')} | {v} |" for k, v in s["round_ends"].items()],
        "", f"## Compute time ({c['workers']} worker(s), {c['wall']:.1f} s wall)", "",
        "| part | seconds | per pick |", "| --- | --- | --- |",
        *[f"| {k} | {c[k]:.1f} | {c[k] / max(s['picks'], 1):.3f} |" for k in ("simulation", "rendering", "perception")],
        *[f"| perception: {k.replace('_', ' ')} | {v:.1f} | {v / max(s['picks'], 1):.3f} |"
          for k, v in c.get("perception_stages", {}).items()],
        "",
    ]
    if "pipeline" in s:
        q = s["pipeline"]
        lines[1:1] = ["", f"Pipeline: detector `{q['detector']}`, grasp model `{q['grasp']}`, score threshold "
                          f"{q['score_threshold']:g}."]
    return "\n".join(lines)
