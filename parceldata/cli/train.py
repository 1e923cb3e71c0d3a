"""`parceldata train`: train a registered reference model (``parceldata.models``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from parceldata.cli._common import add_command, progress, write_run_record

EXAMPLE = """parceldata generate --out data/tiny --scenes 8 --seed 0 --preset tiny
parceldata train yolov3_slim --data data/tiny --out runs/yolo --profile smoke
parceldata train yolov3_slim --data data/tiny --out runs/yolo --profile smoke --epochs 4 --resume
parceldata prune runs/yolo --ratio 0.4 --out runs/yolo_p40
parceldata train yolov3_slim --finetune runs/yolo_p40 --data data/tiny --out runs/yolo_p40_ft --profile smoke
parceldata train vsmt_kpnet --data data/tiny --out runs/kp_cascade --profile smoke --set structure=cascaded_multi
parceldata train parcelnet --data data/tiny --out runs/pn_r50 --profile smoke --set backbone=r50 --set cbam=false
parceldata train gqcnn_suction --data data/tiny --out runs/gqcnn --profile smoke   # labels its candidates first
torchrun --nproc_per_node 2 -m parceldata train yolov3_slim --data data/tiny --out runs/yolo_ddp --profile smoke \
    --device cpu --batch-size 4   # DistributedDataParallel: 2 ranks (gloo on cpu, NCCL on cuda)"""


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "train", "train a reference model (see `parceldata models`)", EXAMPLE,
                    description="Train a registered model on a dataset's train split, validating on its val "
                                "split each epoch with the COCO metrics of `parceldata evaluate`. The run folder "
                                "gets run.yaml, last.pt (resumable), best.pt, metrics.csv and loss.png.")
    p.add_argument("model", help="registered model name (`parceldata models`)")
    p.add_argument("--data", type=Path, required=True, help="dataset folder with a train (and val) split")
    p.add_argument("--out", type=Path, required=True, help="run folder to write")
    p.add_argument("--profile", choices=("smoke", "quick", "paper"), default="quick",
                   help="model size and schedule (default quick)")
    p.add_argument("--epochs", type=int, help="override the profile's number of epochs")
    p.add_argument("--patience", type=int, help="early stopping after N epochs without a better val metric "
                                                "(0 = off; default: the profile's)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    p.add_argument("--init-weights", type=Path, help="a local (backbone) state dict to start from; tensors are "
                                                     "matched by name and shape")
    p.add_argument("--finetune", type=Path, metavar="RUN",
                   help="fine-tune the (pruned) network of RUN: its architecture and weights, no sparsity penalty")
    p.add_argument("--batch-size", type=int, help="override the profile's (global) batch; under torchrun each "
                                                   "rank takes batch-size / nproc_per_node")
    p.add_argument("--freeze-bn", action="store_true", default=None,
                   help="BatchNorm layers use their running statistics while training (eval mode); with it "
                        "N gloo ranks train exactly like one process")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", dest="overrides",
                   help="override a field of the profile's model config (repeatable; YAML values), e.g. "
                        "--set structure=cascaded_multi (vsmt_kpnet), --set backbone=r50 --set cbam=false "
                        "(parcelnet), --set fft_aux=false (msst); the fields are in `parceldata models`' "
                        "config classes")
    return p


def apply_overrides(cfg, overrides: list[str]):
    """The model config with ``FIELD=VALUE`` overrides (values parsed as YAML, coerced to the field's type)."""
    import dataclasses

    from parceldata.cli._common import parse_overrides
    from parceldata.errors import ParcelDataError
    from parceldata.models.registry import config_from_dict, config_to_dict

    if not overrides:
        return cfg
    data = config_to_dict(cfg)
    names = [f.name for f in dataclasses.fields(cfg)]
    for key, value in parse_overrides(overrides, form="FIELD=VALUE", example="structure=cascaded_multi").items():
        if key not in names:
            raise ParcelDataError(f"--set {key}: {type(cfg).__name__} has no field {key!r}", field="--set",
                                  hint=f"its fields: {', '.join(names)}")
        data[key] = value
    try:
        new = config_from_dict(type(cfg), data, where="--set")
        validate = getattr(new, "validate", None)
        if callable(validate):
            validate()
        return new
    except (TypeError, ValueError) as e:
        raise ParcelDataError(f"--set: {e}", field="--set") from e


def _coco_bbox(gt: dict, results: list[dict]) -> dict:
    from parceldata.eval.coco import coco_from_dict, coco_metrics

    return coco_metrics(coco_from_dict(gt), results, "bbox")


def evaluators() -> dict:
    """The validation scorer of each task (``parceldata.models.tasks``), from ``parceldata.eval``, so that
    training and ``parceldata evaluate`` score alike. A task without an entry validates on the loss."""
    from parceldata.eval import task_metrics

    return {"detection": _coco_bbox, **task_metrics.EVALUATORS}


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import torch

    from parceldata.errors import ParcelDataError
    from parceldata.models import trainer

    if args.threads:
        torch.set_num_threads(args.threads)
    init_state = None
    model_cfg = None
    if args.finetune is not None:
        entry, model_cfg, _ = trainer.read_run(args.finetune)
        if entry.name != args.model:
            raise ParcelDataError(f"--finetune run holds a {entry.name!r} model, not {args.model!r}",
                                  file=str(args.finetune / "run.yaml"), field="model.name")
        if hasattr(model_cfg, "sparsity"):
            model_cfg = dataclasses.replace(model_cfg, sparsity="none")
        init_state = trainer.load_state(args.finetune / "best.pt")["model"]
    try:
        entry, cfg, tc = trainer.resolve(args.model, args.profile, epochs=args.epochs, patience=args.patience,
                                         model_config=model_cfg, batch_size=args.batch_size,
                                         freeze_bn=args.freeze_bn)
    except KeyError as e:
        raise ParcelDataError(str(e.args[0]), field="model") from e
    if entry.task.name == "suction":  # its gripper-labelled candidates, made once per dataset
        from parceldata.synth.suction_candidates import ensure_candidates

        path, made = ensure_candidates(args.data, cfg.candidates(), progress=lambda it, total: progress(
            it, total=total, desc="suction candidates", unit="scene"))
        print(f"suction candidates: {path}" + (" (labelled now)" if made else ""), file=sys.stderr)
    cfg = apply_overrides(cfg, args.overrides)
    try:  # build once, so that a bad override stops here with the field named, not mid-run
        import torch as _torch

        with _torch.device("meta"):
            entry.build(cfg)
    except (ValueError, KeyError, TypeError) as e:
        raise ParcelDataError(f"the model config does not build: {e}", field="--set") from e
    spec = trainer.RunSpec(args.model, args.profile, cfg, tc, args.seed, args.device)
    summary = trainer.train(spec, args.data, args.out, resume=args.resume, init_weights=args.init_weights,
                            init_state=init_state, evaluate=evaluators(),
                            record=lambda extra: write_run_record(args.out, args, extra))
    if summary["rank"] != 0:  # torchrun: rank 0 reports
        return 0
    best = summary["best"]
    print(f"trained {args.model} ({args.profile}) for {summary['epochs_done']} epochs"
          + (" (stopped early)" if summary["stopped_early"] else "")
          + (f"; best val {tc.metric} {best:.3f}" if best >= 0 else ""))
    print(f"run: {args.out} (best.pt, last.pt, metrics.csv, loss.png, run.yaml)")
    return 0
