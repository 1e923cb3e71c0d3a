"""`parceldata pick-test`: the closed-loop simulated suction pick test (``parceldata.eval.pick_test``)."""

from __future__ import annotations

import argparse
import sys

from parceldata.cli._common import add_command

EXAMPLE = """\
parceldata pick-test --policy heuristic --rounds 2 --seed 0 --preset tiny --out pick/
parceldata pick-test --policy oracle --order vsmf --k 2,1,1 --rounds 50 --seed 0 --workers 2 --out pick_oracle/
parceldata evaluate --picks pick/picks.json
parceldata pick-test --model pipeline.yaml --rounds 2 --seed 0 --preset tiny --out pick_model/
  # pipeline.yaml:  detector: runs/yolo   grasp: runs/msst   order: vsmf   score_threshold: 0.5
  # (grasp: box_centre picks at the detection box's centre, seed 003's rule, with no grasp model)
"""


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "pick-test",
                    "the closed-loop simulated suction pick test: render, perceive, choose, pick, log",
                    EXAMPLE,
                    description="Rounds of simulated suction picking on scenes of the test seed stream (at least "
                                "6 parcels each). Writes OUT/picks.json (the pick log `evaluate --picks` reads), "
                                "OUT/summary.json, OUT/summary.md and one rerun recording per round in OUT/rerun/.")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", choices=["oracle", "heuristic", "random"],
                     help="oracle: ground-truth labels of the current scene; heuristic: face centre of the highest "
                          "visible parcel; random: a random visible parcel")
    who.add_argument("--model", metavar="PIPELINE.yaml",
                     help="a perception pipeline file: YAML with 'detector: RUN' and 'grasp: RUN' (run folders, "
                          "relative to the file) and optionally 'order', 'score_threshold', 'k' (and the other "
                          "settings of parceldata.eval.pipeline.PipelineConfig); it sees only the rendered RGB-D, "
                          "the intrinsics and the camera pose, and its first pick is executed")
    p.add_argument("--order", choices=["rsdnn", "vsmt", "vsmf"], default=None,
                   help="sorting-order strategy (default: vsmf for the oracle, highest first for the heuristic, "
                        "the pipeline file's for --model; random ignores it)")
    p.add_argument("--k", default=None, metavar="K_OD,K_NV,K_H",
                   help="VS-MF weights (seed 001 eq. 3; default 2,1,1, or the pipeline file's for --model)")
    p.add_argument("--rounds", type=int, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--preset", default="default", help="generator preset of the scenes (default: default)")
    p.add_argument("--parcels", default=None, metavar="N or LO,HI", help="parcels per round (>= 6; default: the "
                                                                         "preset's range raised to 6)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--no-rerun", action="store_true", help="do not write the rerun recordings")
    p.add_argument("--out", required=True)
    return p


def _floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    from parceldata.errors import ConfigError

    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise ConfigError(f"needs {n} comma-separated numbers, got {text!r}", field=flag)
    return vals


def run(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from parceldata.cli._common import write_run_record
    from parceldata.errors import ConfigError
    from parceldata.eval.pick_test import PickTestConfig, run_pick_test

    k = _floats(args.k, 3, "--k") if args.k is not None else None
    parcels = None
    if args.parcels is not None:
        v = _floats(args.parcels, 2 if "," in args.parcels else 1, "--parcels")
        parcels = (int(v[0]), int(v[-1]))
    if args.workers < 1:
        raise ConfigError("must be >= 1", field="--workers")
    policy, order, spec = args.policy, args.order, None
    if args.model is not None:
        from parceldata.eval.pipeline import PipelineSpec

        spec = PipelineSpec.from_file(args.model, order=args.order, k=k)  # --order, --k override the file
        policy, order, k = "model", spec.config.order, spec.config.k
    ptc = PickTestConfig(policy=policy, rounds=args.rounds, seed=args.seed, order=order, k=k or (2.0, 1.0, 1.0),
                         preset=args.preset, parcels=parcels, rerun=not args.no_rerun,
                         pipeline=spec)  # type: ignore[arg-type]
    out = Path(args.out)
    from tqdm import tqdm

    bar = tqdm(total=args.rounds, desc="pick-test", unit="round", file=sys.stderr, disable=not sys.stderr.isatty(),
               dynamic_ncols=True)
    tally = {"picks": 0, "ok": 0}

    def on_round(r) -> None:
        tally["picks"] += len(r.record.picks)
        tally["ok"] += r.record.sorted
        bar.update(1)
        bar.set_postfix(picks=tally["picks"], success=f"{100 * tally['ok'] / max(tally['picks'], 1):.1f}%")

    try:
        s = run_pick_test(ptc, out, workers=args.workers, on_round=on_round)
    finally:
        bar.close()
    write_run_record(out, args, None if spec is None else
                     {"pipeline": {"detector": spec.detector, "grasp": spec.grasp,
                                   "config": {k: list(v) if isinstance(v, tuple) else v
                                              for k, v in dataclasses.asdict(spec.config).items()}}})
    stab = "n/a" if s["stability_map"] is None else f"{100 * s['stability_map']:.1f} %"
    print(f"{s['rounds']} rounds, {s['picks']} picks: success {100 * (s['sorting_success_pick'] or 0):.1f} % per pick, "
          f"{100 * (s['sorting_success_round'] or 0):.1f} % per round; stability {stab} (IoU 0.7) -> {out}")
    return 0
