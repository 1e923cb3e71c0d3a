"""The trainer and the train / predict / prune / export-model commands on the toy dataset."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math

import pytest
import torch
import yaml
from parceldata.models import trainer
from parceldata.models.registry import TrainConfig, count_parameters

from parceldata import io
from parceldata.cli import main
from parceldata.datasets import DetectionDataset

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_lr_schedule_warmup_and_steps():
    tc = TrainConfig(milestones=(0.25, 0.5), gamma=0.1, warmup_iters=4)
    assert trainer.lr_factor(0, 100, tc) == pytest.approx(0.25)
    assert trainer.lr_factor(3, 100, tc) == pytest.approx(1.0)
    assert trainer.lr_factor(24, 100, tc) == pytest.approx(1.0)
    assert trainer.lr_factor(25, 100, tc) == pytest.approx(0.1)
    assert trainer.lr_factor(99, 100, tc) == pytest.approx(0.01)


def test_cosine_schedule_after_warmup():
    tc = TrainConfig(schedule="cosine", warmup_iters=10)
    assert trainer.lr_factor(0, 100, tc) == pytest.approx(0.1 * (1 + math.cos(0)) / 2)
    assert trainer.lr_factor(50, 100, tc) == pytest.approx(0.5)
    assert trainer.lr_factor(75, 100, tc) == pytest.approx((1 + math.cos(0.75 * math.pi)) / 2)
    assert trainer.lr_factor(100, 100, tc) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="unknown schedule"):
        trainer.lr_factor(0, 10, TrainConfig(schedule="linear"))


def test_smoke_train_predict_evaluate_through_the_cli(toy_dataset, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "yolov3_slim", "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                 "--epochs", "2"]) == 0
    for f in ("run.yaml", "last.pt", "best.pt", "metrics.csv", "loss.png"):
        assert (run / f).is_file(), f
    rec = yaml.safe_load((run / "run.yaml").read_text())
    assert rec["model"]["name"] == "yolov3_slim" and rec["model"]["profile"] == "smoke"
    assert len(rec["model"]["config"]["anchors"]) == 9  # k-means on the training boxes, recorded
    assert rec["dataset"]["config_hash"] == io.Dataset(toy_dataset).manifest.source.config_hash
    assert rec["packages"]["torch"] == torch.__version__.split("+")[0] or rec["packages"]["torch"]
    assert rec["train"]["epochs"] == 2
    import pandas as pd

    csv = pd.read_csv(run / "metrics.csv")
    assert list(csv["epoch"]) == [1, 2]
    assert {"loss", "loss_box", "loss_obj", "loss_cls", "loss_sparsity", "lr", "images_per_s", "val_AP50"} <= set(csv)
    # Checkpoints are plain state dicts.
    st = torch.load(run / "last.pt", weights_only=True)
    assert st["epoch"] == 1 and {"model", "optimizer", "scheduler", "rng_torch"} <= set(st)
    # A second train into the same folder without --resume refuses.
    assert main(["train", "yolov3_slim", "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke"]) == 1
    assert "--resume" in capsys.readouterr().err
    pred = tmp_path / "pred.json"
    assert main(["predict", str(run), "--data", str(toy_dataset), "--split", "val", "--out", str(pred)]) == 0
    results = json.loads(pred.read_text())
    val_ids = {DetectionDataset(toy_dataset, "val").image_ids[s] for s in io.Dataset(toy_dataset).split("val")}
    assert results and {r["image_id"] for r in results} <= val_ids
    capsys.readouterr()
    assert main(["evaluate", "--data", str(toy_dataset), "--pred", str(pred), "--split", "val"]) == 0
    assert "AP50" in capsys.readouterr().out


def _spec(epochs: int = 3) -> trainer.RunSpec:
    entry, cfg, tc = trainer.resolve("yolov3_slim", "smoke", epochs=epochs)
    return trainer.RunSpec("yolov3_slim", "smoke", cfg, dataclasses.replace(tc, brightness_contrast=0.5), 3, "cpu")


def test_interrupted_and_resumed_equals_uninterrupted(toy_dataset, tmp_path):
    from parceldata.cli.train import _coco_bbox

    full = trainer.train(_spec(), toy_dataset, tmp_path / "full", evaluate=_coco_bbox)

    def stop(epoch, row):
        if epoch == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        trainer.train(_spec(), toy_dataset, tmp_path / "part", evaluate=_coco_bbox, on_epoch_end=stop)
    assert torch.load(tmp_path / "part" / "last.pt", weights_only=True)["epoch"] == 0
    resumed = trainer.train(_spec(), toy_dataset, tmp_path / "part", resume=True, evaluate=_coco_bbox)
    a = torch.load(tmp_path / "full" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "part" / "last.pt", weights_only=True)
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert [h["loss"] for h in full["history"]] == [h["loss"] for h in resumed["history"]]


def test_early_stopping_stops(toy_dataset, tmp_path):
    entry, cfg, tc = trainer.resolve("yolov3_slim", "smoke", epochs=6, patience=1)
    # lr 0: nothing improves after the first epoch, so the second epoch is the last.
    spec = trainer.RunSpec("yolov3_slim", "smoke", cfg, dataclasses.replace(tc, lr=0.0), 0, "cpu")
    out = trainer.train(spec, toy_dataset, tmp_path / "r", evaluate=lambda gt, res: {"AP50": 0.0})
    assert out["stopped_early"] and out["epochs_done"] == 2


def test_prune_finetune_and_export_through_the_cli(toy_dataset, tmp_path, capsys):
    run, small, ft = tmp_path / "run", tmp_path / "p40", tmp_path / "ft"
    assert main(["train", "yolov3_slim", "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                 "--epochs", "1"]) == 0
    # A few smoke steps leave every BN gamma near its initial 1; spread them as sparse training would.
    st = torch.load(run / "best.pt", weights_only=True)
    g = torch.Generator().manual_seed(0)
    for k, v in st["model"].items():
        if k.endswith("bn.weight"):
            st["model"][k] = torch.rand(v.shape, generator=g)
    trainer.save_state(run / "best.pt", st)
    assert main(["prune", str(run), "--ratio", "0.4", "--out", str(small)]) == 0
    spec = json.loads((small / "prune.json").read_text())
    assert spec["params_after"] < spec["params_before"]
    _, _, m0 = trainer.load_run_model(run)
    _, cfg1, m1 = trainer.load_run_model(small)
    assert count_parameters(m1) == spec["params_after"] < count_parameters(m0)
    assert dict(cfg1.channels) == {**dict(cfg1.channels), **spec["widths_after"]}
    assert main(["train", "yolov3_slim", "--finetune", str(small), "--data", str(toy_dataset), "--out", str(ft),
                 "--profile", "smoke", "--epochs", "1"]) == 0
    rec = yaml.safe_load((ft / "run.yaml").read_text())
    assert rec["model"]["config"]["sparsity"] == "none"
    assert rec["model"]["config"]["channels"] == [list(x) for x in cfg1.channels]
    assert main(["train", "imp_yolov3", "--finetune", str(small), "--data", str(toy_dataset), "--out",
                 str(tmp_path / "bad"), "--profile", "smoke"]) == 1
    capsys.readouterr()
    if importlib.util.find_spec("onnx") is None or importlib.util.find_spec("onnxruntime") is None:
        pytest.skip("the [deploy] extra (onnx, onnxruntime) is not installed")
    onnx_path = tmp_path / "m.onnx"
    assert main(["export-model", str(ft), "--format", "onnx", "--out", str(onnx_path)]) == 0
    assert "onnxruntime vs torch" in capsys.readouterr().out


def test_init_weights_loads_a_local_backbone(toy_dataset, tmp_path):
    from parceldata.models.registry import get_model

    e = get_model("yolov3_slim")
    torch.manual_seed(42)
    donor = e.build(e.profile("smoke").model)
    backbone = {k: v for k, v in donor.state_dict().items() if k.startswith(("stem.", "stages."))}
    path = tmp_path / "backbone.pt"
    trainer.save_state(path, backbone)
    torch.manual_seed(0)
    m = e.build(e.profile("smoke").model)
    n, left = trainer.load_init_weights(m, path)
    assert n == len(backbone) and left == 0
    assert torch.equal(m.state_dict()["stem.conv.weight"], backbone["stem.conv.weight"])
    bad = tmp_path / "bad.pt"
    trainer.save_state(bad, {"nothing.weight": torch.zeros(3)})
    with pytest.raises(Exception, match="no tensor"):
        trainer.load_init_weights(m, bad)


@pytest.mark.parametrize("name", ["imp_yolov3", "ssd_r50", "odmf", "maskrcnn_rgbd"])
def test_every_model_trains_and_predicts_through_the_cli(name, toy_dataset, tmp_path, capsys):
    run, pred = tmp_path / "run", tmp_path / "pred.json"
    assert main(["train", name, "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                 "--epochs", "1"]) == 0
    assert main(["predict", str(run), "--data", str(toy_dataset), "--out", str(pred)]) == 0
    results = json.loads(pred.read_text())
    assert all(set(r) >= {"image_id", "category_id", "score", "bbox"} for r in results)
    if name == "maskrcnn_rgbd" and results:
        assert "segmentation" in results[0]
    capsys.readouterr()
    assert main(["evaluate", "--data", str(toy_dataset), "--pred", str(pred)]) == 0
    assert "AP50" in capsys.readouterr().out
    # None of the detection models predicts a regions map: --regions is refused, naming the model.
    regions = tmp_path / "regions"
    assert main(["predict", str(run), "--data", str(toy_dataset), "--out", str(tmp_path / "p2.json"),
                 "--regions", str(regions)]) == 1
    err = capsys.readouterr().err
    assert "--regions needs a model that predicts the regions map" in err and repr(name) in err
    assert not regions.exists() and not (tmp_path / "p2.json").exists()


def _drop_depth(root):
    for p in sorted(root.glob("scenes/*/scene.json")):
        rec = json.loads(p.read_text())
        rec["files"]["depth"] = None
        rec["files"]["depth_clean"] = None
        p.write_text(json.dumps(rec))


def test_rgbd_model_says_it_needs_depth_and_odmf_runs_on_rgb(toy_dataset, toy_copy, tmp_path, capsys):
    _drop_depth(toy_copy)
    for name in ("maskrcnn_rgbd", "odmf"):
        run = tmp_path / name
        assert main(["train", name, "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                     "--epochs", "1"]) == 0
        capsys.readouterr()
        code = main(["predict", str(run), "--data", str(toy_copy), "--out", str(tmp_path / f"{name}.json")])
        err = capsys.readouterr().err
        if name == "maskrcnn_rgbd":
            assert code == 1 and "needs depth" in err and "files.depth" in err
        else:  # OD-MF's depth-estimation head stands in for the sensor at inference
            assert code == 0, err
    # Training an RGB-D model on data without depth is refused as clearly.
    assert main(["train", "odmf", "--data", str(toy_copy), "--out", str(tmp_path / "x"), "--profile", "smoke"]) == 1
    assert "needs depth" in capsys.readouterr().err


def test_set_overrides_a_model_config_field_and_bad_ones_are_named(toy_dataset, tmp_path, capsys):
    """`train --set FIELD=VALUE` picks a variant (here a Table 5 structure) and run.yaml records it;
    an unknown field or a malformed item stops before training, naming --set and the field."""
    from parceldata.cli import main

    run = tmp_path / "kp"
    assert main(["train", "vsmt_kpnet", "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                 "--epochs", "1", "--set", "structure=cascaded_single"]) == 0
    rec = yaml.safe_load((run / "run.yaml").read_text())
    assert rec["model"]["config"]["structure"] == "cascaded_single"
    capsys.readouterr()
    assert main(["train", "vsmt_kpnet", "--data", str(toy_dataset), "--out", str(tmp_path / "bad"),
                 "--profile", "smoke", "--set", "nope=1"]) == 1
    err = capsys.readouterr().err
    assert "--set" in err and "'nope'" in err and "structure" in err
    assert main(["train", "vsmt_kpnet", "--data", str(toy_dataset), "--out", str(tmp_path / "bad2"),
                 "--profile", "smoke", "--set", "structure"]) == 1
    assert "FIELD=VALUE" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists() and not (tmp_path / "bad2").exists()


def test_maskrcnn_roi_sampling_reaches_torchvision_and_defaults_to_its_own():
    """The config's RoI-sampling fields are torchvision MaskRCNN's keyword arguments: the defaults are
    torchvision's, and the quick profile's smaller values reach the RPN and the box sampler."""
    import inspect

    from parceldata.models.maskrcnn import MaskRCNNConfig
    from parceldata.models.registry import get_model
    from torchvision.models.detection.mask_rcnn import MaskRCNN

    tv = inspect.signature(MaskRCNN.__init__).parameters
    default = MaskRCNNConfig()
    for f in ("rpn_pre_nms_top_n_train", "rpn_post_nms_top_n_train", "box_batch_size_per_image"):
        assert getattr(default, f) == tv[f].default, f
    entry = get_model("maskrcnn_rgbd")
    cfg = entry.profiles["quick"].model
    m = entry.builder(cfg)
    assert m.rpn._pre_nms_top_n["training"] == cfg.rpn_pre_nms_top_n_train == 600
    assert m.rpn._post_nms_top_n["training"] == cfg.rpn_post_nms_top_n_train == 300
    assert m.roi_heads.fg_bg_sampler.batch_size_per_image == cfg.box_batch_size_per_image == 128
    # Testing keeps torchvision's proposal counts.
    assert m.rpn._post_nms_top_n["testing"] == tv["rpn_post_nms_top_n_test"].default
