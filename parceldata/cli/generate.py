"""`parceldata generate`: a synthetic dataset from the PyBullet generator; resumable and deterministic."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from parceldata.cli._common import add_command, parse_overrides
from parceldata.errors import ParcelDataError

EXAMPLE = """\
parceldata generate --out data/tiny --scenes 8 --seed 0 --preset tiny
parceldata generate --out data/train --scenes 20000 --workers 8 --no-pick-labels
parceldata generate --out data/tilt --scenes 500 --preset tilt45 --set image.width=320 --set image.height=240
parceldata generate --out /shared/big --scenes 1000000 --backend ray --address auto"""


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "generate", "synthetic labelled RGB-D parcel scenes (PyBullet); resumable", EXAMPLE,
                    description="Generate a synthetic dataset. The same config and seed give byte-identical "
                                "files whatever --workers and --backend; run the same command again after an "
                                "interruption to finish the dataset.")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset folder (created; resumed if it holds "
                   "an interrupted run of the same config)")
    p.add_argument("--scenes", required=True, type=int, metavar="N", help="number of scenes")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="base seed (default 0)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--preset", metavar="NAME", default=None,
                     help="default, dim, bright, occlusion50, tilt45 or tiny (default: default)")
    src.add_argument("--config", metavar="FILE", default=None,
                     help="a YAML config (partial: it overrides the default preset)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config key, e.g. --set image.width=320 (value parsed as YAML); repeatable")
    p.add_argument("--no-pick-labels", action="store_true",
                   help="skip the physics-checked pick labels (disturbance, safe_to_pick, pick_order): faster")
    p.add_argument("--workers", type=int, default=1, metavar="K", help="parallel worker processes / Ray CPUs "
                   "(default 1)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local processes (default) or a Ray cluster (optional extra 'ray')")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster address ('auto', ray://HOST:10001); default: start a local Ray")
    p.add_argument("--name", default=None, help="dataset name in dataset.json (default: synth-PRESET, or the "
                   "config file's stem)")
    p.add_argument("--shard-size", type=int, default=None, metavar="M",
                   help="scenes per worker process (default: automatic, at most 32)")
    p.add_argument("--scene-fn", default=None, metavar="MODULE:FUNCTION",
                   help="a scene function with the signature of parceldata.synth.scene.generate_scene "
                        "(default: parceldata.synth.scene:generate_scene); recorded in the config as 'scene_fn', "
                        "so a folder made by another function is refused")
    return p


def run(args: argparse.Namespace) -> int:
    from parceldata.synth.config import config_to_dict, load_config
    from parceldata.synth.runner import DEFAULT_SCENE_FN, RunSpec, generate_dataset

    if args.address and args.backend != "ray":
        raise ParcelDataError("--address only applies to --backend ray", field="--address")
    if args.seed < 0:
        raise ParcelDataError(f"--seed must be >= 0, got {args.seed}", field="--seed")
    if args.shard_size is not None and args.shard_size < 1:
        raise ParcelDataError(f"--shard-size must be >= 1, got {args.shard_size}", field="--shard-size")
    overrides = parse_overrides(args.overrides, example="image.width=320")
    if args.no_pick_labels:
        overrides["pick.enabled"] = False
    cfg = load_config(preset=args.preset, file=args.config, overrides=overrides or None)
    name = args.name or (f"synth-{Path(args.config).stem}" if args.config else f"synth-{args.preset or 'default'}")
    config = config_to_dict(cfg)
    if args.scene_fn and args.scene_fn != DEFAULT_SCENE_FN:
        config["scene_fn"] = args.scene_fn  # another scene function makes other bytes: part of the identity
    spec = RunSpec(cfg=cfg, config=config, base_seed=args.seed, split_fractions=dict(cfg.splits), name=name)
    out = Path(args.out)
    result = generate_dataset(out, spec, args.scenes, workers=args.workers, backend=args.backend,
                              address=args.address, shard_size=args.shard_size,
                              scene_fn=args.scene_fn or DEFAULT_SCENE_FN)
    splits = ", ".join(f"{k} {v}" for k, v in result.per_split.items())
    cats = ", ".join(f"{k} {v}" for k, v in result.per_category.items() if v)
    rate = result.generated / result.seconds if result.seconds > 0 else 0.0
    print(f"dataset: {out.resolve()}")
    print(f"  scenes: {result.scenes} ({splits})")
    print(f"  parcels: {result.parcels} ({cats or 'none'})")
    print(f"  resamples: {result.resamples}")
    print(f"  made now: {result.generated}, kept from an earlier run: {result.kept}; "
          f"{result.seconds:.1f} s ({rate:.2f} scenes/s, {args.workers} worker(s), {args.backend})")
    print(f"  config: {out / 'config.yaml'} ({spec.config_hash[:19]}...)")
    print(f"next: parceldata validate {out}", file=sys.stdout)
    return 0
