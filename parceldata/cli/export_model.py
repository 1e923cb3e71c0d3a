"""`parceldata export-model`: a trained run's network as ONNX (needs the `[deploy]` extra)."""

from __future__ import annotations

import argparse
from pathlib import Path

from parceldata.cli._common import add_command, write_run_record


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "export-model", "export a trained run's network (ONNX)",
                    "pip install 'parceldata[deploy]'\n"
                    "parceldata export-model runs/yolo --format onnx --out yolo.onnx",
                    description="Write the dense network of a run (image tensor at the model's input size -> raw "
                                "output maps; decoding and NMS stay on the host) as ONNX, and check it with "
                                "onnxruntime when that is installed.")
    p.add_argument("run", type=Path, help="run folder")
    p.add_argument("--format", choices=("onnx",), default="onnx")
    p.add_argument("--out", type=Path, required=True, help="file to write")
    p.add_argument("--opset", type=int, default=17)
    return p


def run(args: argparse.Namespace) -> int:
    import importlib.util

    import numpy as np
    import torch

    from parceldata.errors import ParcelDataError
    from parceldata.models import export, trainer

    if importlib.util.find_spec("onnx") is None:
        raise ParcelDataError("ONNX export needs the onnx package", hint="pip install 'parceldata[deploy]'")
    entry, _cfg, model = trainer.load_run_model(args.run)
    try:
        module, example = export.export_onnx(model, args.out, opset=args.opset)
    except ValueError as e:
        raise ParcelDataError(str(e), field="model") from e
    msg = f"exported {entry.name} -> {args.out} (input {tuple(example.shape)})"
    if importlib.util.find_spec("onnxruntime") is not None:
        import onnxruntime as ort

        sess = ort.InferenceSession(str(args.out), providers=["CPUExecutionProvider"])
        got = sess.run(None, {"image": example.numpy()})
        with torch.no_grad():
            ref = module(example)
        ref = [ref] if isinstance(ref, torch.Tensor) else list(ref)
        err = max(float(np.abs(a - b.numpy()).max()) for a, b in zip(got, ref))
        msg += f"; onnxruntime vs torch max abs difference {err:.2e}"
    print(msg)
    write_run_record(args.out, args, {"model": entry.name})
    return 0
