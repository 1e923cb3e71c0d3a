"""ONNX export of a trained network (the optional ``[deploy]`` extra: onnx, onnxruntime).

What is exported is each model's dense network, ``model.export_module()``: a module from one image
tensor (1, C, S, S) at the model's input size, values as the datasets give them, to its raw output
maps. Decoding and non-maximum suppression stay on the host side (``torchvision.ops.batched_nms``),
as in most deployments of YOLO and SSD.
"""

from __future__ import annotations

from pathlib import Path

import torch


def export_onnx(model: torch.nn.Module, path: str | Path, *, opset: int = 17) -> tuple[torch.nn.Module, torch.Tensor]:
    """Write ``model.export_module()`` to ``path``; returns (module, example input) for checking."""
    if not hasattr(model, "export_module"):
        raise ValueError(f"{type(model).__name__} has no ONNX export")
    module, shape = model.export_module()
    module.eval()
    g = torch.Generator().manual_seed(0)
    example = torch.rand(shape, generator=g)
    outs = module(example)
    n_out = len(outs) if isinstance(outs, (tuple, list)) else 1
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    torch.onnx.export(module, (example,), str(tmp), input_names=["image"],
                      output_names=[f"out{i}" for i in range(n_out)], opset_version=opset, dynamo=False)
    tmp.replace(path)
    return module, example
