"""Labels v2 (issue 9): sorting position, one grasp frame, faces cut by the image border, format
version 2, and the review fixes (augmentation of bool masks, segm matching by mask IoU)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from parceldata.eval import evaluate as ev
from scipy.spatial.transform import Rotation

from parceldata import camera, geometry, io, labels, masks, validate
from parceldata.datasets import DetectionDataset, KeypointPoseDataset, RegionsDataset
from parceldata.derive import DeriveConfig, Instance, derive_parcel, polygon_area_px
from parceldata.errors import FormatError
from parceldata.exporters.coco import build_coco
from parceldata.labels import FaceGeometry, PickRule, face_labels
from parceldata.testing import make_toy_dataset
from parceldata.testing_captures import BOX_K as K
from parceldata.testing_captures import raycast_box
from parceldata.transforms import AugmentConfig


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_toy_dataset(tmp_path_factory.mktemp("v2") / "ds", n_scenes=2, seed=3)


# ------------------------------------------------------------------- the grasp frame --------

def _tilted_top(yaw_deg: float = 0.0):
    """A box whose top face is tilted 20 deg about x and 12 deg about y, ray-cast without noise."""
    R = Rotation.from_euler("xyz", [20, 12, yaw_deg], degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    size, centre = np.array([0.30, 0.20, 0.15]), np.array([0.02, -0.01, 1.0])
    depth, axis, sign = raycast_box(R, centre, size)
    top = (axis == 2) & (sign > 0)
    hx, hy, hz = size / 2
    corners = centre + np.array([[-hx, -hy, hz], [hx, -hy, hz], [hx, hy, hz], [-hx, hy, hz]]) @ R.T
    return R, depth, depth > 0, top, corners


def _synth_labels(R, depth, top, corners, rule=PickRule()):
    """The generator's route: the exact face (plane, picking rectangle on it), as synth/labelling.py."""
    rect = labels.picking_rectangle_3d(corners, rule.picking_rect_scale)
    return face_labels(FaceGeometry(visible=top, complete=top, picking_rect_px=camera.project(rect, K),
                                    normal_cam=R[:, 2], plane=labels.plane_through(rect.mean(axis=0), R[:, 2]),
                                    cup_depth_m=float(corners[:, 2].mean()), depth_m=depth), K, None, rule)


@pytest.mark.parametrize("yaw", [0.0, 35.0, 80.0, 130.0])
def test_synth_and_import_give_the_same_grasp_frame(yaw):
    """The same tilted face through both routes: exact plane (synth) and RANSAC on noiseless depth
    (import) give the same alpha, beta, theta, and x runs along P1->P2."""
    R, depth, visible, top, corners = _tilted_top(yaw)
    synth = _synth_labels(R, depth, top, corners)
    imp, _ = derive_parcel(Instance(1, "box", visible), depth, K, None, np.random.default_rng(0), DeriveConfig())
    a, b = np.array(synth.grasp.euler_deg), np.array(imp.grasp.euler_deg)
    d = (a - b + 180.0) % 360.0 - 180.0
    assert np.abs(d).max() < 1.5, (a, b)
    for lab in (synth, imp):
        Rg = Rotation.from_euler("xyz", lab.grasp.euler_deg, degrees=True).as_matrix()
        kp = np.array([[k.u, k.v] for k in lab.keypoints])
        p3 = camera.intersect_plane(kp[:2], K, labels.plane_through(corners.mean(axis=0), R[:, 2]))
        along = (p3[1] - p3[0]) / np.linalg.norm(p3[1] - p3[0])
        assert geometry.angle_between_deg(Rg[:, 0], along) < 1.5
        assert geometry.angle_between_deg(Rg[:, 2], -R[:, 2]) < 1.0


def test_a_box_turned_half_round_about_its_normal_gets_the_same_frame():
    """v1 took x from the parcel's own long axis, so two identical boxes side by side could get
    theta = 108 and -68 deg; now the frame depends on the face alone."""
    R, depth, _, top, corners = _tilted_top(10.0)
    a = _synth_labels(R, depth, top, corners)
    b = _synth_labels(R, depth, top, corners[[2, 3, 0, 1]])  # the same face, its corners renamed
    np.testing.assert_allclose(a.grasp.euler_deg, b.grasp.euler_deg, atol=1e-9)
    assert a.sorting_position_px == pytest.approx(b.sorting_position_px)


def test_grasp_x_axis_is_p1_to_p2_on_the_plane():
    plane = labels.plane_through(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))
    kp = np.array([[10.0, 10.0], [30.0, 10.0], [30.0, 20.0], [10.0, 20.0]])
    np.testing.assert_allclose(labels.grasp_x_axis(kp, K, plane), [1.0, 0.0, 0.0], atol=1e-12)
    assert labels.grasp_x_axis(kp, K, None) is None


# ------------------------------------------------------------------ sorting position -------

def test_sorting_position_is_the_diagonal_crossing_even_when_the_cup_moves(toy):
    ds = io.Dataset(toy)
    n = 0
    for sid in ds.scene_ids:
        for p in ds.scene(sid).parcels:
            kp = np.array([[k.u, k.v] for k in p.keypoints])
            np.testing.assert_allclose(p.sorting_position_px, labels.diagonal_intersection(kp), atol=1e-9)
            n += 1
    assert n > 0
    # A face whose centre is hidden: the cup moves, the sorting position does not.
    vis = np.zeros((60, 80), bool)
    vis[10:50, 10:70] = True
    comp = vis.copy()
    vis[22:38, 25:55] = False
    rect = np.array([[25.0, 20.0], [55.0, 20.0], [55.0, 40.0], [25.0, 40.0]])
    lab = face_labels(FaceGeometry(visible=vis, complete=comp, picking_rect_px=rect), K, None, PickRule())
    assert lab.sorting_position_px == pytest.approx((40.0, 30.0))
    assert lab.grasp.point_px != pytest.approx((40.0, 30.0))


def test_validate_checks_the_sorting_position_and_the_complete_area(toy, tmp_path):
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(toy, root)
    sid = io.Dataset(root).scene_ids[0]
    path = io.scene_dir(root, sid) / io.SCENE_JSON
    doc = json.loads(path.read_text())
    p0 = doc["parcels"][0]
    p0["sorting_position_px"] = [p0["sorting_position_px"][0] + 2.0, p0["sorting_position_px"][1]]
    p0["sorting_face"]["complete_area_px"] += 7
    path.write_text(json.dumps(doc))
    rep = validate.validate_dataset(root)
    fields = {pr.field for pr in rep.problems}
    assert "parcels[0].sorting_position_px" in fields
    assert "parcels[0].sorting_face.complete_area_px" in fields
    assert "parcels[0].occlusion_degree" in fields  # no longer visible / complete area


def test_coco_export_and_predictions_carry_the_sorting_position(toy, tmp_path):
    gt = build_coco(io.Dataset(toy))
    a = gt["annotations"][0]
    assert len(a["sorting_position_px"]) == 2 and a["sorting_face"]["complete_area_px"] >= 1
    preds = ev.gt_as_predictions(gt)
    assert all("sorting_position_px" in p for p in preds)
    (tmp_path / "p.json").write_text(json.dumps(preds))
    res = ev.evaluate_dataset(toy, tmp_path / "p.json")
    assert res.metrics["position_mae_px"] == pytest.approx(0.0) and res.metrics["position_mae_mm"] == pytest.approx(0.0)
    preds[0]["sorting_position_px"] = [1.0, 2.0, 3.0]
    (tmp_path / "bad.json").write_text(json.dumps(preds))
    with pytest.raises(FormatError, match="sorting_position_px"):
        ev.evaluate_dataset(toy, tmp_path / "bad.json")


# ------------------------------------------------------------- faces cut by the border -----

def test_a_face_half_outside_the_image_is_half_visible_and_not_pickable():
    h, w = 40, 60
    # A 40 x 20 px face from u = -20 to 20 (pixel centres): half of it lies left of the image.
    tris = np.array([[[-20.5, 9.5], [19.5, 9.5], [19.5, 29.5]], [[-20.5, 9.5], [19.5, 29.5], [-20.5, 29.5]]])
    complete = masks.rasterize_triangles(tris, h, w)
    area = labels.projected_area_px(tris, h, w)
    rect = np.array([[-10.0, 14.5], [10.0, 14.5], [10.0, 24.5], [-10.0, 24.5]])
    lab = face_labels(FaceGeometry(visible=complete, complete=complete, picking_rect_px=rect,
                                   complete_area_px=area), K, None, PickRule(min_occlusion_degree=0.6))
    assert area == 800 and complete.sum() == 400
    assert lab.occlusion_degree == pytest.approx(0.5) and lab.complete_area_px == 800
    assert not lab.pickable  # v1: occlusion degree 1.0, pickable
    assert [k.visibility for k in lab.keypoints] == [0, 2, 2, 0]


def test_imports_leave_a_face_touching_the_border_unknown_unless_annotated_whole():
    from parceldata.testing_captures import H, W, poly_mask

    poly = np.array([[0, 5], [20, 5], [20, 22], [0, 22]], float)  # reaches the left border
    vis = poly_mask(poly)
    depth = np.where(vis, 0.9, 0.0)
    Kf = camera.intrinsics(60.0, 60.0, 31.5, 23.5)
    rng = np.random.default_rng(0)
    p, _ = derive_parcel(Instance(1, "box", vis), depth, Kf, None, rng, DeriveConfig())
    assert p.occlusion_degree is None and p.sorting_face.complete_area_px is None and not p.pickable
    assert p.sorting_position_px is not None and p.keypoints is not None
    # An annotated polygon that runs outside the image: its whole area counts.
    whole = np.array([[-20, 5], [20, 5], [20, 22], [-20, 22]], float)
    q, _ = derive_parcel(Instance(1, "box", vis, face_polygon=whole), depth, Kf, None, rng, DeriveConfig())
    assert q.sorting_face.complete_area_px == polygon_area_px(whole, (H, W)) == 41 * 18
    assert q.occlusion_degree == pytest.approx(vis.sum() / (41 * 18))
    # Away from the border nothing changes: the area is the in-image count.
    inner = poly + [5, 0]
    r, _ = derive_parcel(Instance(1, "box", poly_mask(inner)), np.where(poly_mask(inner), 0.9, 0.0), Kf, None,
                         rng, DeriveConfig())
    assert r.occlusion_degree == pytest.approx(1.0) and r.sorting_face.complete_area_px == poly_mask(inner).sum()


# ------------------------------------------------------------------- format version -------

def test_version_1_is_refused_with_how_to_regenerate(toy, tmp_path):
    import shutil

    root = tmp_path / "v1"
    shutil.copytree(toy, root)
    m = json.loads((root / io.MANIFEST).read_text())
    m["format_version"] = 1
    (root / io.MANIFEST).write_text(json.dumps(m))
    with pytest.raises(FormatError, match="format version 1.*parceldata generate"):
        io.Dataset(root)
    rep = validate.validate_dataset(root)
    assert not rep.ok and any("parceldata generate" in str(p) for p in rep.problems)
    m["format_version"] = 2
    (root / io.MANIFEST).write_text(json.dumps(m))
    sid = io.Dataset(root).scene_ids[0]
    path = io.scene_dir(root, sid) / io.SCENE_JSON
    doc = json.loads(path.read_text())
    doc["format_version"] = 1
    for p in doc["parcels"]:  # what a v1 scene looks like: no v2 fields
        del p["sorting_position_px"]
        del p["sorting_face"]["complete_area_px"]
    path.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="format version 1.*regenerate"):
        io.load_scene_record(root, sid)
    assert any("format version 1" in str(p) for p in validate.validate_dataset(root).problems)


# ------------------------------------------------------------ review fixes (section 7) -----

AUG_OPTIONS = {
    "hflip": AugmentConfig(hflip=1.0, brightness_contrast=0.0),
    "vflip": AugmentConfig(hflip=0.0, vflip=1.0, brightness_contrast=0.0),
    "rotate90": AugmentConfig(hflip=0.0, rotate90=1.0, brightness_contrast=0.0),
    "brightness_contrast": AugmentConfig(hflip=0.0, brightness_contrast=1.0),
    "scale_limit": AugmentConfig(hflip=0.0, brightness_contrast=0.0, scale_limit=0.2),
    "size": AugmentConfig(hflip=0.0, brightness_contrast=0.0, size=(96, 64)),
    "all": AugmentConfig(hflip=0.5, vflip=0.5, rotate90=0.5, brightness_contrast=0.5, scale_limit=0.2,
                         size=(96, 64)),
}


@pytest.mark.parametrize("name", sorted(AUG_OPTIONS))
def test_every_augmentation_option_on_every_augmented_dataset(toy, name):
    """Every AugmentConfig option on DetectionDataset and RegionsDataset (the augmented datasets;
    KeypointPoseDataset crops and takes no augmentation). The scale option used to crash in cv2's
    remap on bool masks."""
    cfg = AUG_OPTIONS[name]
    for seed in (0, 1):
        det = DetectionDataset(toy, augment=cfg, train=True, modality="rgbd", seed=seed)
        img, t = det[0]
        h, w = img.shape[1:]
        if cfg.size is not None:
            assert (w, h) == cfg.size
        assert img.shape[0] == 4 and t["masks"].dtype == torch.uint8 and t["masks"].shape[1:] == (h, w)
        for m, b in zip(t["masks"].numpy(), t["boxes"].numpy()):
            x, y, bw, bh = masks.bbox_of_mask(m.astype(bool))
            np.testing.assert_allclose(b, [x, y, x + bw, y + bh])
        for kp in t["keypoints"].numpy():
            uv = kp[:, :2].astype(np.float64)
            if np.ptp(uv[:, 0]) + np.ptp(uv[:, 1]) > 1e-6:
                assert labels.corner_order(uv).tolist() == [0, 1, 2, 3]  # canonical after a flip or turn
        reg = RegionsDataset(toy, augment=cfg, train=True, modality="rgbd", seed=seed)
        img2, t2 = reg[0]
        assert t2["regions"].shape == img2.shape[1:] == t2["occlusion"].shape
        assert set(np.unique(t2["regions"].numpy())) <= {0, 1, 2}
        assert t2["occlusion_valid"].dtype == torch.bool


def test_keypoint_pose_dataset_gives_the_sorting_position_in_crop_pixels(toy):
    ds = KeypointPoseDataset(toy)
    _, t = ds[0]
    cross = labels.diagonal_intersection(t["keypoints"].numpy().astype(np.float64))
    np.testing.assert_allclose(t["sorting_px"].numpy(), cross, atol=1e-3)


def test_segm_matching_uses_mask_iou(toy, tmp_path):
    """Right boxes with wrong masks: precision 1 by box IoU, 0 by mask IoU (v1 matched by box)."""
    gt = build_coco(io.Dataset(toy))
    preds = ev.gt_as_predictions(gt)
    for p in preds:
        h, w = p["segmentation"]["size"]
        m = np.zeros((h, w), bool)
        m[0, 0] = True  # a one-pixel mask in the corner
        p["segmentation"] = masks.to_json(masks.encode(m))
    (tmp_path / "p.json").write_text(json.dumps(preds))
    box = ev.evaluate_dataset(toy, tmp_path / "p.json", iou_type="bbox")
    segm = ev.evaluate_dataset(toy, tmp_path / "p.json", iou_type="segm")
    assert box.metrics["precision"] == pytest.approx(1.0) and box.counts["matched"] == len(preds)
    assert segm.metrics["precision"] == pytest.approx(0.0) and segm.counts["matched"] == 0
    assert segm.metrics["recall"] == pytest.approx(0.0)


def test_dataclass_fields_of_v2_are_required():
    from parceldata.schema import Parcel, SortingFace

    for cls, name in ((Parcel, "sorting_position_px"), (SortingFace, "complete_area_px")):
        f = {x.name: x for x in dataclasses.fields(cls)}[name]
        assert f.default is dataclasses.MISSING
