"""Benchmark of `parceldata generate`: full generation against its render-only ceiling, and scaling.

Prints, side by side in one run (issue 3, part 10):

- scenes per second of full generation (``parceldata.synth.scene.generate_scene`` plus writing the scene with
  ``parceldata.io.write_scene``), default preset at 640x480, with pick labels off and on;
- the ceiling for the same scenes: ``parceldata.synth.scene.build_and_render`` (build the settled scene once and
  render RGB, depth and segmentation once, nothing else);
- their ratio (target: full generation at >= 40 % of the ceiling, i.e. at most 2.5x the render cost), in wall
  clock and in this process's CPU time (``time.process_time``; it leaves out the time the process waits for a
  core while other processes run, so it varies less on a shared machine);
- where the CPU time of full generation goes, phase by phase (drop and settle with the rejected
  attempts, render, labels, pick labels, sensor models, writing), beside the ceiling's, and what the
  target leaves for the pick labels once the other phases are paid for;
- the speed-up of the runner (``parceldata.synth.runner.generate_dataset``) from 1 to 2 workers (target >= 1.8),
  and whether both runs wrote byte-identical files.

Usage::

    .venv/bin/python benchmarks/generate.py                 # ~2 minutes on 2 cores
    .venv/bin/python benchmarks/generate.py --scenes 4 --speedup-scenes 4 --json bench.json
    .venv/bin/python benchmarks/generate.py --speedup-scenes 0   # single-process figures only
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example:\n  python benchmarks/generate.py --scenes 6 --speedup-scenes 12")
    p.add_argument("--scenes", type=int, default=6, help="scenes per single-process measurement (default 6)")
    p.add_argument("--speedup-scenes", type=int, default=12,
                   help="scenes per run of the 1- vs 2-worker comparison (default 12; 0 skips it)")
    p.add_argument("--preset", default="default")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="worker count compared with 1 (default 2)")
    p.add_argument("--repeat", type=int, default=2,
                   help="runs per worker count, alternating; the fastest counts (default 2: robust to "
                        "other load on a shared machine)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    return p


def _time_full(cfg, seeds: list[int], out: Path, first: int = 0) -> list[tuple[float, float]]:
    """(wall, CPU) seconds of generating and writing each scene."""
    from parceldata.synth.scene import generate_scene

    from parceldata import io

    times = []
    for i, seed in enumerate(seeds, start=first):
        t0, c0 = time.perf_counter(), time.process_time()
        g = generate_scene(cfg, scene_id=f"{i:06d}", split="train", seed=seed)
        io.write_scene(out, g.scene, g.arrays)
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    return times


PHASES = (  # (name, module, attribute): the functions generate_scene and write_scene spend their time in
    ("drop + settle (all attempts)", "parceldata.synth.scene", "settled_spec"),
    ("render (textures included)", "parceldata.synth.sim", "Simulator.render"),
    ("labels", "parceldata.synth.scene", "label_parcels"),
    ("pick labels", "parceldata.synth.pick", "pick_labels"),
    ("pick labels", "parceldata.synth.pick", "label_grasps"),
    ("sensor models", "parceldata.synth.scene", "sensor_images"),
    ("write scene", "parceldata.io", "write_scene"),
)


class PhaseTimer:
    """CPU seconds spent in each of :data:`PHASES` while active (wraps the functions; the calls and their
    results are unchanged). Phases do not nest in generate_scene, so their sum is at most the total."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {name: 0.0 for name, _, _ in PHASES}
        self._saved: list[tuple[object, str, object]] = []

    def __enter__(self) -> PhaseTimer:
        import functools
        import importlib

        for name, module, attr in PHASES:
            owner = importlib.import_module(module)
            *path, leaf = attr.split(".")
            for part in path:
                owner = getattr(owner, part)
            fn = getattr(owner, leaf)

            @functools.wraps(fn)
            def timed(*a, _fn=fn, _name=name, **kw):
                c0 = time.process_time()
                try:
                    return _fn(*a, **kw)
                finally:
                    self.cpu[_name] += time.process_time() - c0

            self._saved.append((owner, leaf, fn))
            setattr(owner, leaf, timed)
        return self

    def __exit__(self, *exc) -> None:
        for owner, leaf, fn in reversed(self._saved):
            setattr(owner, leaf, fn)
        self._saved.clear()


def _time_ceiling(cfg, seeds: list[int]) -> list[tuple[float, float]]:
    from parceldata.synth.scene import build_and_render

    return [(t["total_s"], t["total_cpu_s"]) for t in (build_and_render(cfg, seed=s) for s in seeds)]


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def main(args: argparse.Namespace) -> dict:
    from parceldata.synth.config import config_to_dict, load_config
    from parceldata.synth.runner import RunSpec, generate_dataset
    from parceldata.synth.seeds import scene_seed

    size = {"image.width": args.width, "image.height": args.height}
    cfg_off = load_config(args.preset, overrides={**size, "pick.enabled": False})
    cfg_on = load_config(args.preset, overrides={**size, "pick.enabled": True})
    seeds = [scene_seed(args.seed, "train", i) for i in range(args.scenes)]
    print(f"parceldata generate benchmark: preset {args.preset} at {args.width}x{args.height}, "
          f"{args.scenes} scenes (seed {args.seed}), renderer {cfg_off.renderer}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}", flush=True)
    res: dict = {"preset": args.preset, "width": args.width, "height": args.height, "scenes": args.scenes,
                 "seed": args.seed, "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="bench-generate-") as tmp:
        tmp = Path(tmp)
        # Warm up (first-call costs: PyBullet's first client, lazy imports, caches) on a scene not timed.
        warm = [scene_seed(args.seed, "test", 0)]
        _time_ceiling(cfg_off, warm)
        _time_full(cfg_on, warm, tmp / "warm-up-full")
        # Interleaved scene by scene (ceiling, off, on), so that load from other processes on a shared
        # machine, which drifts over seconds, weighs on all three alike.
        ceiling, off, on = [], [], []
        phases_off, phases_on = PhaseTimer(), PhaseTimer()
        for i, seed in enumerate(seeds):
            ceiling += _time_ceiling(cfg_off, [seed])
            with phases_off:
                off += _time_full(cfg_off, [seed], tmp / "off", first=i)
            with phases_on:
                on += _time_full(cfg_on, [seed], tmp / "on", first=i)
        rows = [("ceiling: build + render once", ceiling), ("full generation, pick labels off", off),
                ("full generation, pick labels on", on)]
        wall = {name: [w for w, _ in t] for name, t in rows}
        cpu = {name: [c for _, c in t] for name, t in rows}
        c_rate = len(ceiling) / sum(wall[rows[0][0]])
        c_cpu = sum(cpu[rows[0][0]])
        print(f"\n{'':34s} {'s/scene':>8s} {'scenes/s':>9s} {'ratio to ceiling':>17s} {'x render cost':>14s}"
              f" {'CPU s/scene':>12s} {'CPU ratio':>10s}")
        for name, _ in rows:
            t = wall[name]
            rate = len(t) / sum(t)
            print(f"{name:34s} {sum(t) / len(t):8.3f} {rate:9.3f} {rate / c_rate:17.3f} {c_rate / rate:14.2f}"
                  f" {sum(cpu[name]) / len(t):12.3f} {c_cpu / sum(cpu[name]):10.3f}")
        res.update(ceiling_s=wall[rows[0][0]], full_off_s=wall[rows[1][0]], full_on_s=wall[rows[2][0]],
                   ceiling_cpu_s=cpu[rows[0][0]], full_off_cpu_s=cpu[rows[1][0]], full_on_cpu_s=cpu[rows[2][0]],
                   ceiling_scenes_per_s=c_rate, full_off_scenes_per_s=len(off) / sum(wall[rows[1][0]]),
                   full_on_scenes_per_s=len(on) / sum(wall[rows[2][0]]))
        res["ratio_off"] = res["full_off_scenes_per_s"] / c_rate
        res["ratio_on"] = res["full_on_scenes_per_s"] / c_rate
        res["cpu_ratio_off"] = c_cpu / sum(cpu[rows[1][0]])
        res["cpu_ratio_on"] = c_cpu / sum(cpu[rows[2][0]])
        print(f"target: full generation >= 0.40 of the ceiling (<= 2.5x the render cost); "
              f"measured {res['ratio_off']:.2f} (pick labels off), {res['ratio_on']:.2f} (on); "
              f"in CPU time {res['cpu_ratio_off']:.2f} and {res['cpu_ratio_on']:.2f}", flush=True)

        n = len(seeds)
        print(f"\nwhere the CPU time goes (s/scene; the ceiling's: {c_cpu / n:.3f} s, all of it build and render):")
        print(f"  {'phase':30s} {'pick labels off':>16s} {'pick labels on':>15s} {'on, x ceiling':>14s}")
        rows_p = []
        for name in dict.fromkeys(nm for nm, _, _ in PHASES):
            rows_p.append((name, phases_off.cpu[name] / n, phases_on.cpu[name] / n))
        total_off, total_on = sum(cpu[rows[1][0]]) / n, sum(cpu[rows[2][0]]) / n
        rows_p.append(("other", total_off - sum(r[1] for r in rows_p), total_on - sum(r[2] for r in rows_p)))
        rows_p.append(("total", total_off, total_on))
        for name, a, b in rows_p:
            print(f"  {name:30s} {a:16.3f} {b:15.3f} {b / (c_cpu / n):14.2f}")
        pick = phases_on.cpu["pick labels"] / n
        rest = total_on - pick
        budget = 2.5 * c_cpu / n - rest
        print(f"  without its pick labels, generation with them on would run at {c_cpu / n / rest:.2f} of the "
              f"ceiling; the target (2.5x the ceiling, {2.5 * c_cpu / n:.3f} s) leaves {budget:.3f} s for the "
              f"pick labels, which take {pick:.3f} s" + (" (nothing is left for them)" if budget <= 0 else ""))
        res.update(phases_off_cpu_s={k: v / n for k, v in phases_off.cpu.items()},
                   phases_on_cpu_s={k: v / n for k, v in phases_on.cpu.items()}, pick_label_budget_cpu_s=budget)

        if args.speedup_scenes <= 0:  # the worker comparison is skipped
            if args.json:
                args.json.write_text(json.dumps(res, indent=1) + "\n")
            return res
        spec = RunSpec(cfg=cfg_off, config=config_to_dict(cfg_off), base_seed=args.seed,
                       split_fractions=dict(cfg_off.splits), name="bench")
        # Start the runner's fork server (it imports the generator once) before timing either run.
        generate_dataset(tmp / "warm-up", spec, 1, workers=1, progress=False, log=lambda m: None)
        runs: dict[int, list[float]] = {1: [], args.workers: []}
        for r in range(args.repeat):
            for w in runs:
                out = tmp / f"w{w}-{r}"
                t0 = time.perf_counter()
                generate_dataset(out, spec, args.speedup_scenes, workers=w, progress=False, log=lambda m: None)
                runs[w].append(time.perf_counter() - t0)
        walls = {w: min(t) for w, t in runs.items()}
        same = all(_tree(tmp / f"w{w}-{r}") == _tree(tmp / "w1-0") for w in runs for r in range(args.repeat))
    n = args.speedup_scenes
    print(f"\nrunner, pick labels off, {n} scenes (process per shard, wall clock including start-up):")
    for w, t in walls.items():
        every = ", ".join(f"{x:.2f}" for x in runs[w])
        print(f"  {w} worker(s): {t:7.2f} s  {n / t:6.3f} scenes/s   (fastest of {every} s)")
    speedup = walls[1] / walls[args.workers]
    print(f"speed-up 1 -> {args.workers} workers: {speedup:.2f} (target >= 1.8); "
          f"byte-identical outputs: {'yes' if same else 'NO'}")
    print("for comparison: BlenderProc's docs give 1-4 s per image")
    res.update(speedup_scenes=n, wall_s={str(k): v for k, v in runs.items()}, speedup=speedup,
               byte_identical=same)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return res


if __name__ == "__main__":
    main(build_parser().parse_args())
