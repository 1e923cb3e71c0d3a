"""`parceldata pipeline`: detection -> grasp model -> grasp pose from depth -> sorting order on a dataset
(``parceldata.eval.pipeline``), in the results format `evaluate` reads, with a per-stage latency record."""

from __future__ import annotations

import argparse
from pathlib import Path

from parceldata.cli._common import add_command, progress, write_run_record

EXAMPLE = """\
parceldata pipeline --detector runs/yolo --grasp runs/msst --order vsmf --data data/tiny --split test \\
    --out pipe/pred.json --regions pipe/regions --latency pipe/latency.json --threads 1
parceldata evaluate --data data/tiny --split test --pred pipe/pred.json --regions pipe/regions \\
    --latency pipe/latency.json"""


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "pipeline", "detection -> regions or keypoints -> grasp pose -> sorting order, per image",
                    EXAMPLE,
                    description="Runs a detector run and a grasp-region run (keypoints, regions or suction model) "
                                "on every image: the detections, the grasp model's outputs on them, the grasp pose "
                                "fitted to the sensor depth (RANSAC on the pickable region, eq. 11 on the keypoints, "
                                "or the plane under the suction point) and the pick order over the image's parcels "
                                "(the 'order' field, 0 = first). Writes the results file, optionally the regions "
                                "maps and a latency record with each stage's time.")
    p.add_argument("--detector", type=Path, required=True, metavar="RUN", help="run folder of a detection model")
    p.add_argument("--grasp", type=str, required=True, metavar="RUN",
                   help="run folder of a grasp-region model (vsmt_kpnet, msst, parcelnet, gqcnn_suction), or "
                        "box_centre: no model, the detection box's centre (seed 003's rule)")
    p.add_argument("--order", choices=("rsdnn", "vsmt", "vsmf"), default="vsmf",
                   help="sorting order: rsdnn nearest to the robot, vsmt highest detection score, vsmf seed 001 "
                        "eq. 3 (default vsmf)")
    p.add_argument("--k", default="2,1,1", metavar="K_OD,K_NV,K_H", help="VS-MF weights (seed 001 eq. 3)")
    p.add_argument("--score-threshold", type=float, default=0.5,
                   help="drop detections scoring below it (default 0.5, evaluate's operating point)")
    p.add_argument("--max-detections", type=int, help="keep at most this many detections per image, the highest "
                                                      "scores (default: all above the threshold)")
    p.add_argument("--data", type=Path, required=True, help="dataset folder (RGB-D)")
    p.add_argument("--split", help="one split (default: every scene)")
    p.add_argument("--out", type=Path, required=True, metavar="PRED.json", help="results JSON to write")
    p.add_argument("--regions", type=Path, metavar="DIR",
                   help="also write the grasp model's regions maps (<image_id>.png, 0/1/2) that `evaluate "
                        "--regions` reads; region models only")
    p.add_argument("--latency", type=Path, metavar="LAT.json",
                   help="write the latency record: the per-image median etc. (what `evaluate --latency` reads), "
                        "each stage's under 'stages', every image's under 'per_image'")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's); recorded with the latency")
    p.add_argument("--warmup", type=int, default=1, help="untimed passes over the first image first (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the RANSAC draws (default 0)")
    return p


def run(args: argparse.Namespace) -> int:
    import torch

    from parceldata import io
    from parceldata.cli.pick_test import _floats
    from parceldata.cli.predict import write_regions
    from parceldata.errors import ConfigError, ParcelDataError
    from parceldata.eval.pipeline import Pipeline, PipelineConfig

    if args.threads is not None:
        if args.threads < 1:
            raise ConfigError("must be >= 1", field="--threads")
        torch.set_num_threads(args.threads)
    config = PipelineConfig(order=args.order, score_threshold=args.score_threshold, max_detections=args.max_detections,
                            k=_floats(args.k, 3, "--k"))  # type: ignore[arg-type]
    pipe = Pipeline.from_runs(args.detector, args.grasp, config, device=args.device)
    out = pipe.run_dataset(args.data, args.split, seed=args.seed, warmup=args.warmup,
                           progress=lambda it, total: progress(it, total=total, desc="pipeline", unit="img"))
    if args.regions is not None and out.regions is None:
        raise ParcelDataError(f"the grasp model {pipe.grasp_name!r} gives no regions map", field="--regions",
                              hint="drop --regions; --regions needs a region model (msst, parcelnet)")
    io.atomic_write_json(args.out, out.results)
    write_run_record(args.out, args, {"pipeline": pipe.describe()})
    c = out.counts
    print(f"{c['detections']} predictions on {c['images']} images ({c['with_grasp']} with a grasp pose, "
          f"route {pipe.route}) -> {args.out}")
    opts = ""
    if args.regions is not None:
        write_regions(args.regions, out.regions)
        opts += f" --regions {args.regions}"
        print(f"{len(out.regions)} regions maps -> {args.regions}")
    lat = out.latency
    print("median ms per image: " + ", ".join(f"{s} {v['median_ms']:.1f}" for s, v in lat["stages"].items())
          + f"; total {lat['median_ms']:.1f} ({lat['fps']:.1f} FPS, {lat['threads']} thread(s), {lat['device']})")
    if args.latency is not None:
        io.atomic_write_json(args.latency, lat)
        opts += f" --latency {args.latency}"
        print(f"latency record -> {args.latency}")
    split = f" --split {args.split}" if args.split else ""
    print(f"next: parceldata evaluate --data {args.data}{split} --pred {args.out}{opts}")
    return 0
