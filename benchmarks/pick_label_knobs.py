"""What a generator setting costs and what it changes: CPU time and label agreement against the preset.

For the issue 9 speed target. Each variant is a set of ``--set``-style overrides of the preset; every
variant generates the same scenes (same seeds) in this process, one after another, and the script
prints, side by side:

- CPU seconds per scene (``time.process_time``, less sensitive than wall time to other load) and the
  ratio to the preset's;
- for scenes whose parcels are the same (a setting of the pick trials leaves the settled scene as
  it is): agreement of ``safe_to_pick`` per parcel, of the whole ``pick_order`` and of its first
  parcel per scene, and the median and 90th percentile of the change in ``disturbance_if_removed``
  (largest translation, mm);
- for settings that change the scene itself (physics of the drop and settle): attempts, settle
  steps, the share of safe parcels and the order length per scene.

A variant whose override restates the preset (e.g. ``again:pick.enabled=true``) measures the noise
of the CPU figure: the same work timed twice.

Usage::

    .venv/bin/python benchmarks/pick_label_knobs.py --scenes 12 \\
        fewer:pick.solver_iterations=10 again:pick.enabled=true
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example:\n  python benchmarks/pick_label_knobs.py --scenes 12 "
                                       "fewer:pick.solver_iterations=10 again:pick.enabled=true")
    p.add_argument("variants", nargs="*", metavar="NAME:KEY=VALUE",
                   help="an override of variant NAME (repeat NAME for several keys; VALUE is JSON)")
    p.add_argument("--scenes", type=int, default=12)
    p.add_argument("--first", type=int, default=0, help="index of the first train scene (default 0)")
    p.add_argument("--preset", default="default")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seed", type=int, default=0)
    return p


def parse_variants(items: list[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for a in items:
        name, sep, kv = a.partition(":")
        key, eq, value = kv.partition("=")
        if not (sep and eq and name and key):
            raise SystemExit(f"error: variant {a!r}: expected NAME:KEY=VALUE, e.g. fewer:pick.solver_iterations=10")
        try:
            out.setdefault(name, {})[key] = json.loads(value)
        except json.JSONDecodeError:
            out.setdefault(name, {})[key] = value
    return out


def main(args: argparse.Namespace) -> dict:
    from parceldata.synth.config import load_config
    from parceldata.synth.scene import generate_scene
    from parceldata.synth.seeds import scene_seed

    variants = {"preset": {}, **parse_variants(args.variants)}
    seeds = [scene_seed(args.seed, "train", i) for i in range(args.first, args.first + args.scenes)]
    base = {"image.width": args.width, "image.height": args.height}
    runs: dict[str, tuple[float, list]] = {}
    print(f"preset {args.preset} at {args.width}x{args.height}, train scenes {args.first}.."
          f"{args.first + args.scenes - 1} (seed {args.seed})", flush=True)
    for name, ov in variants.items():
        cfg = load_config(args.preset, overrides={**base, **ov})
        cpu, scenes = 0.0, []
        for i, s in enumerate(seeds):
            c0 = time.process_time()
            scenes.append(generate_scene(cfg, scene_id=f"{i:06d}", split="train", seed=s).scene)
            cpu += time.process_time() - c0
        runs[name] = (cpu, scenes)
        n_safe = sum(bool(q.safe_to_pick) for sc in scenes for q in sc.parcels)
        n_parcels = sum(len(sc.parcels) for sc in scenes)
        print(f"{name:10s} {json.dumps(ov):50s} CPU {cpu / len(seeds):.3f} s/scene; attempts "
              f"{np.mean([sc.sim.attempts for sc in scenes]):.2f}, settle steps "
              f"{np.mean([sc.sim.settle_steps for sc in scenes]):.0f}, safe {n_safe}/{n_parcels}, order length "
              f"{np.mean([len(sc.pick_order or ()) for sc in scenes]):.2f}", flush=True)
    res = {}
    c_ref, ref = runs["preset"]
    for name, (cpu, scenes) in runs.items():
        if name == "preset":
            continue
        same = agree = total = order = first = 0
        moved: list[float] = []
        for a, b in zip(ref, scenes):
            if [q.instance_id for q in a.parcels] != [q.instance_id for q in b.parcels] or any(
                    q.pose_world != r.pose_world for q, r in zip(a.parcels, b.parcels)):
                continue  # a different settled scene: no per-parcel comparison
            same += 1
            for q, r in zip(a.parcels, b.parcels):
                total += 1
                agree += q.safe_to_pick == r.safe_to_pick
                moved.append(abs(q.disturbance_if_removed.max_translation_mm
                                 - r.disturbance_if_removed.max_translation_mm))
            order += tuple(a.pick_order or ()) == tuple(b.pick_order or ())
            first += tuple(a.pick_order or ())[:1] == tuple(b.pick_order or ())[:1]
        line = f"{name}: CPU ratio to the preset {cpu / c_ref:.3f}; "
        if same:
            line += (f"same settled scene {same}/{len(seeds)}: safe_to_pick agrees {agree}/{total}, "
                     f"pick_order {order}/{same}, its first parcel {first}/{same}; |change of disturbance| "
                     f"median {np.median(moved):.2f} mm, p90 {np.percentile(moved, 90):.2f} mm")
        else:
            line += "no scene settled the same (a setting of the scene itself)"
        print(line)
        res[name] = {"cpu_ratio": cpu / c_ref, "same_scenes": same, "safe_agree": agree, "parcels": total,
                     "same_order": order, "same_first": first}
    return res


if __name__ == "__main__":
    main(build_parser().parse_args())
