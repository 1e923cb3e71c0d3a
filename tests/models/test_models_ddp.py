"""torchrun (DistributedDataParallel, 2 gloo ranks on CPU) trains exactly like one process with the
same global batch."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch
import yaml
from parceldata.models import trainer

from parceldata import io
from parceldata.cli import main


def _weights(run) -> dict[str, torch.Tensor]:
    return torch.load(run / "last.pt", weights_only=True)["model"]


def test_two_gloo_ranks_equal_one_process_with_the_same_global_batch(tmp_path, monkeypatch):
    from parceldata.testing import make_toy_dataset

    data = make_toy_dataset(tmp_path / "toy", n_scenes=5, seed=0)
    assert len(io.Dataset(data).split("train")) == 4  # 2 global batches of 2: 1 image per rank per step
    # BatchNorm in train mode would normalise each rank's single image alone (gloo has no
    # SyncBatchNorm), so both runs keep BN on its running statistics: the comparison is then exact up
    # to the order of the gradient sums.
    args = ["train", "yolov3_slim", "--data", str(data), "--profile", "smoke", "--epochs", "1",
            "--batch-size", "2", "--freeze-bn", "--seed", "3"]
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert main([*args, "--out", str(tmp_path / "one")]) == 0
    finally:
        torch.set_num_threads(n)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           "-m", "parceldata", *args, "--out", str(tmp_path / "two")],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("trained yolov3_slim") == 1  # rank 0 reports
    one, two = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    assert one.keys() == two.keys()
    entry, cfg, _ = trainer.read_run(tmp_path / "one")
    torch.manual_seed(3)
    init = entry.build(cfg).state_dict()
    moved = max(float((one[k] - init[k]).abs().max()) for k in one if one[k].is_floating_point())
    diff = max(float((one[k] - two[k]).abs().max()) for k in one if one[k].is_floating_point())
    assert moved > 1e-3  # two optimiser steps changed the weights
    assert diff < 1e-5, diff
    rec = yaml.safe_load((tmp_path / "two" / "run.yaml").read_text())
    assert rec["world_size"] == 2 and rec["train"]["batch_size"] == 2 and rec["train"]["freeze_bn"] is True
    h1 = torch.load(tmp_path / "one" / "last.pt", weights_only=True)["history"]
    h2 = torch.load(tmp_path / "two" / "last.pt", weights_only=True)["history"]
    assert len(h2) == 1 and h2[0]["loss"] == pytest.approx(h1[0]["loss"], rel=1e-5)  # summed over ranks


def test_a_global_batch_that_does_not_split_over_the_ranks_is_refused(toy_dataset, tmp_path, monkeypatch):
    import torch.distributed as dist

    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setattr(dist, "is_initialized", lambda: True)  # no process group needed to reach the check
    entry, cfg, tc = trainer.resolve("yolov3_slim", "smoke", batch_size=3)
    spec = trainer.RunSpec("yolov3_slim", "smoke", cfg, tc, 0, "cpu")
    with pytest.raises(trainer.ParcelDataError, match="global batch 3 does not split over 2 ranks"):
        trainer.train(spec, toy_dataset, tmp_path / "run")
