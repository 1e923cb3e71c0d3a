"""ONNX export: onnxruntime agrees with torch (skipped without the [deploy] extra)."""

from __future__ import annotations

import pytest
import torch
from parceldata.models.registry import get_model, list_models

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


@pytest.mark.parametrize("name", list_models())
def test_onnxruntime_matches_torch(name, tmp_path):
    from parceldata.models.export import export_onnx

    torch.set_num_threads(1)
    e = get_model(name)
    torch.manual_seed(0)
    model = e.build(e.profile("smoke").model).eval()
    module, example = export_onnx(model, tmp_path / "m.onnx")
    sess = ort.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"image": example.numpy()})
    with torch.no_grad():
        ref = module(example)
    ref = [ref] if isinstance(ref, torch.Tensor) else list(ref)
    assert len(got) == len(ref)
    for a, b in zip(got, ref):
        assert a.shape == tuple(b.shape)
        assert abs(a - b.numpy()).max() < 1e-4
