"""Heavier checks (``make test-slow``): each model overfits a 4-scene tiny dataset.

Its training loss falls by more than half, and predict -> COCO evaluation on those same training
scenes gives AP50 > 0.5.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from parceldata.models import trainer
from parceldata.models.predict import predict_dataset

from parceldata import io
from parceldata.cli.train import _coco_bbox
from parceldata.datasets import DetectionDataset
from parceldata.exporters.coco import build_coco

OVERRIDES = {"yolov3_slim": {"width": 0.125, "input_size": 128}, "imp_yolov3": {"width": 0.125, "input_size": 128},
             "odmf": {"width": 0.125, "input_size": 128}, "ssd_r50": {"input_size": 128}, "maskrcnn_rgbd": {}}


@pytest.fixture(scope="module")
def tiny4(tmp_path_factory):
    from parceldata.cli import main

    out = tmp_path_factory.mktemp("of") / "tiny4"
    assert main(["generate", "--out", str(out), "--scenes", "4", "--preset", "tiny"]) == 0
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", list(OVERRIDES))
def test_overfits_four_scenes(name, tiny4, tmp_path):
    torch.set_num_threads(1)
    entry, cfg, tc = trainer.resolve(name, "smoke", epochs=150)
    cfg = dataclasses.replace(cfg, **OVERRIDES[name])
    tc = dataclasses.replace(tc, hflip=0.0, batch_size=4, lr=3e-3, patience=None)
    out = trainer.train(trainer.RunSpec(name, "smoke", cfg, tc, 0, "cpu"), tiny4, tmp_path / "run")
    h = out["history"]
    assert h[-1]["loss"] < 0.5 * h[0]["loss"]
    _, _, model = trainer.load_run_model(tmp_path / "run")
    res = predict_dataset(model, DetectionDataset(tiny4, "train", modality=entry.modality))
    assert _coco_bbox(build_coco(io.Dataset(tiny4), "train"), res)["AP50"] > 0.5
