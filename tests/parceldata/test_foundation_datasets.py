"""PyTorch datasets yield the documented shapes; augmentation moves keypoints and masks together."""

import numpy as np
import pytest
import torch

from parceldata import labels, transforms
from parceldata.datasets import (
    DetectionDataset,
    KeypointPoseDataset,
    RegionsDataset,
    detection_collate,
    make_loader,
)


@pytest.mark.parametrize("modality,channels", [("rgb", 3), ("d", 1), ("rgbd", 4)])
def test_detection_shapes(toy_dataset, modality, channels):
    ds = DetectionDataset(toy_dataset, "train", modality=modality)
    img, t = ds[0]
    assert img.shape == (channels, 120, 160) and img.dtype == torch.float32
    n = len(t["labels"])
    assert n > 0 and t["boxes"].shape == (n, 4) and t["masks"].shape == (n, 120, 160)
    assert t["keypoints"].shape == (n, 4, 3) and t["labels"].dtype == torch.int64
    assert torch.all(t["boxes"][:, 2:] > t["boxes"][:, :2])
    if modality != "rgb":
        d = img[-1]
        assert 0.3 < float(d[d > 0].median()) < 1.0  # metres


def test_regions_shapes(toy_dataset):
    img, t = RegionsDataset(toy_dataset, modality="rgbd")[1]
    assert img.shape == (4, 120, 160)
    assert t["regions"].shape == (120, 160) and set(t["regions"].unique().tolist()) <= {0, 1, 2}
    assert t["occlusion"].shape == (120, 160) and float(t["occlusion"].max()) <= 1.0
    assert bool(t["occlusion_valid"][t["regions"] > 0].all())


def test_keypoint_pose_shapes(toy_dataset):
    ds = KeypointPoseDataset(toy_dataset, crop_size=48)
    assert len(ds) > 0
    img, t = ds[0]
    assert img.shape == (3, 48, 48) and t["keypoints"].shape == (4, 2) and t["normal_cam"].shape == (3,)
    assert float(torch.linalg.norm(t["normal_cam"])) == pytest.approx(1.0, abs=1e-5)


def test_hflip_moves_keypoints_boxes_and_masks_together(toy_dataset):
    plain = DetectionDataset(toy_dataset, "train")
    flip = DetectionDataset(toy_dataset, "train", train=True,
                            augment=transforms.AugmentConfig(hflip=1.0, brightness_contrast=0.0))
    img0, t0 = plain[0]
    img1, t1 = flip[0]
    assert torch.equal(img1, img0.flip(-1))
    assert torch.equal(t1["masks"], t0["masks"].flip(-1))
    w = img0.shape[-1]
    assert torch.allclose(t1["boxes"][:, 0], w - t0["boxes"][:, 2]) and torch.allclose(t1["boxes"][:, 2],
                                                                                        w - t0["boxes"][:, 0])
    # Mirrored keypoints come back in the canonical order: P1<->P2 and P4<->P3 swap places.
    flip_idx = [1, 0, 3, 2]
    k0, k1 = t0["keypoints"], t1["keypoints"]
    assert torch.allclose(k1[:, :, 0], (w - 1) - k0[:, flip_idx, 0], atol=1e-4)
    assert torch.allclose(k1[:, :, 1], k0[:, flip_idx, 1], atol=1e-4)
    assert torch.equal(k1[:, :, 2], k0[:, flip_idx, 2])
    for kp in k1:
        np.testing.assert_allclose(labels.order_corners(kp[:, :2].numpy()), kp[:, :2].numpy(), atol=1e-4)
    vis = k1[..., 2] == 2
    # A visible keypoint still lies on its parcel's mask after the flip.
    for i in range(len(t1["labels"])):
        for k in range(4):
            if vis[i, k]:
                u, v = t1["keypoints"][i, k, :2].round().long().tolist()
                assert t1["masks"][i, v, u] == 1


def test_augmentation_is_deterministic_per_index_not_per_order(toy_dataset):
    cfg = transforms.AugmentConfig(hflip=0.5, brightness_contrast=1.0)
    a = DetectionDataset(toy_dataset, train=True, augment=cfg, seed=3)
    b = DetectionDataset(toy_dataset, train=True, augment=cfg, seed=3)
    x2, _ = a[2]
    x0, _ = a[0]
    y0, _ = b[0]
    y2, _ = b[2]
    assert torch.equal(x0, y0) and torch.equal(x2, y2)


def test_seeded_loader_order(toy_dataset):
    ds = RegionsDataset(toy_dataset)
    order = [[int(t["regions"].sum()) for t in [batch[1]]][0] for batch in make_loader(ds, batch_size=1, seed=7)]
    again = [[int(t["regions"].sum()) for t in [batch[1]]][0] for batch in make_loader(ds, batch_size=1, seed=7)]
    assert order == again
    dl = make_loader(DetectionDataset(toy_dataset), batch_size=2, seed=0, collate_fn=detection_collate)
    images, targets = next(iter(dl))
    assert len(images) == 2 and isinstance(targets[0], dict)


def test_depth_modality_without_depth_is_a_clear_error(toy_copy):
    import json

    from parceldata import io
    from parceldata.errors import ParcelDataError

    p = io.scene_dir(toy_copy, "000000") / "scene.json"
    d = json.loads(p.read_text())
    d["files"]["depth"] = None
    p.write_text(json.dumps(d))
    with pytest.raises(ParcelDataError, match="files.depth"):
        DetectionDataset(toy_copy, "train", modality="rgbd")[0]
    assert np.isfinite(DetectionDataset(toy_copy, "train")[0][0].numpy()).all()
