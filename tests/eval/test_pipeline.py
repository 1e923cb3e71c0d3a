"""The perception pipeline (``parceldata.eval.pipeline``, ``parceldata pipeline``, ``pick-test --model``).

The grasp models are test doubles defined here (not registered globally; the CLI tests register them
with ``monkeypatch`` for the test's length): ground-truth doubles that return the dataset's own labels
for the region, keypoint and suction routes, so each route's pose can be checked against the true
grasp, and a label-free "nearest surface in the box" region double for the CLI and the pick test. The
detector is a ground-truth double for the route checks, and a smoke-trained ``yolov3_slim`` for the CLI.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest
import torch
import yaml
from parceldata.eval import evaluate as ev
from parceldata.eval import order as order_mod
from parceldata.eval.pipeline import (
    STAGES,
    Pipeline,
    PipelineConfig,
    PipelineSpec,
    assign_box_faces,
    box_mask,
    check_grasp_output,
    compose_regions,
    depth_steps,
    grasp_pose_from_suction,
)
from parceldata.models import registry
from parceldata.models.registry import ModelEntry
from parceldata.models.tasks import DETECTION, Task

from parceldata import camera, geometry, io, masks
from parceldata.cli import main
from parceldata.errors import ConfigError, ParcelDataError
from parceldata.formats import latency as latency_format
from parceldata.formats import picklog
from parceldata.formats.predictions import load_predictions_file
from parceldata.schema import CATEGORIES

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@dataclasses.dataclass(frozen=True)
class _NoConfig:
    pass


def _key(rgb: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()).hexdigest()


class _Truth:
    """The toy dataset's labels, looked up by the image's pixels (what a double is given)."""

    def __init__(self, root) -> None:
        self.data = io.Dataset(root)
        self.by_key = {}
        for sid in self.data.scene_ids:
            sc = self.data.scene(sid)
            arr = self.data.arrays(sc, need=("rgb", "regions"))
            parcels = [p for p in sc.parcels if p.area > 0]
            self.by_key[_key(arr.rgb)] = (sc, arr.regions, parcels)

    def scene(self, rgb: np.ndarray):
        return self.by_key[_key(rgb)]

    def parcel_of(self, rgb: np.ndarray, bbox) -> object:
        """The true parcel whose box is the detection's (the ground-truth detector's boxes are exact)."""
        return _closest(self.scene(rgb)[2], bbox)

    def parcel_of_box(self, scene, bbox) -> object:
        return _closest([p for p in scene.parcels if p.area > 0], bbox)


def _closest(parcels, bbox):
    return min(parcels, key=lambda p: float(np.abs(np.subtract(p.bbox, bbox)).max()))


def _score(k: int) -> float:
    return round(0.95 - 0.07 * k, 6)  # distinct scores: vsmt's order is known


class _TruthDetector(torch.nn.Module):
    """A detector double: the true boxes (and, with ``masks``, visible masks, as Mask R-CNN gives) of the image
    it is shown (found by its pixels), score 0.95 - 0.07 k."""

    def __init__(self, truth: _Truth, masks: bool = False) -> None:
        super().__init__()
        self.truth, self.masks = truth, masks

    def forward(self, images):
        out = []
        for x in images:
            rgb = (x[:3] * 255.0).round().to(torch.uint8).permute(1, 2, 0).numpy()
            _, _, parcels = self.truth.scene(rgb)
            boxes = torch.tensor([[p.bbox[0], p.bbox[1], p.bbox[0] + p.bbox[2], p.bbox[1] + p.bbox[3]]
                                  for p in parcels], dtype=torch.float64).reshape(-1, 4)
            o = {"boxes": boxes, "scores": torch.tensor([_score(k) for k in range(len(parcels))]),
                 "labels": torch.tensor([CATEGORIES.index(p.category) + 1 for p in parcels])}
            if self.masks:
                o["masks"] = torch.tensor(np.stack([masks.decode(p.visible_mask) for p in parcels]),
                                          dtype=torch.float32)[:, None]
            out.append(o)
        return out


def _entry(name: str, task: Task, modality: str = "rgb", builder=None) -> ModelEntry:
    return ModelEntry(name, builder or (lambda cfg: torch.nn.Identity()), _NoConfig, {}, modality, task=task)


def _task(name: str, predict_image) -> Task:
    return Task(name, "none", None, None, None, None, predict_image=predict_image)


def _truth_pipeline(truth: _Truth, task: str, masks: bool = False, **cfg) -> Pipeline:
    def regions(model, rgb, depth_m, K, dets):  # ParcelNet-like: the image's map only, plus occlusion
        _, reg, _ = truth.scene(rgb)
        return {"regions": reg, "per_detection": [{"occlusion_degree": truth.parcel_of(rgb, d["bbox"]).occlusion_degree}
                                                  for d in dets]}

    def keypoints(model, rgb, depth_m, K, dets):
        out = []
        for d in dets:
            p = truth.parcel_of(rgb, d["bbox"])
            out.append({"keypoints": [(k.u, k.v) for k in p.keypoints], "normal_cam": p.grasp.normal_cam})
        return {"per_detection": out}

    def suction(model, rgb, depth_m, K, dets):
        return {"per_detection": [{"suction_px": truth.parcel_of(rgb, d["bbox"]).grasp.point_px, "suction_quality": 1.0}
                                  for d in dets]}

    fn = {"regions": regions, "keypoints": keypoints, "suction": suction}[task]
    det = (_entry("truth_detector", DETECTION), _TruthDetector(truth, masks))
    return Pipeline(det, (_entry(f"truth_{task}", _task(task, fn)), torch.nn.Identity()),
                    PipelineConfig(score_threshold=0.0, **cfg))


@pytest.fixture(scope="module")
def truth(toy_dataset):
    return _Truth(toy_dataset)


def _world(sc, p_cam):
    return camera.transform(np.asarray(sc.camera.T_world_cam), np.asarray(p_cam, np.float64).reshape(-1, 3))


# --------------------------------------------------------------------------- the three routes --

def test_region_route_recovers_the_true_face_and_rsdnn_orders_by_distance(toy_dataset, truth, tmp_path):
    out = _truth_pipeline(truth, "regions", order="rsdnn").run_dataset(toy_dataset, seed=0, warmup=0)
    assert out.counts["images"] == 3 and out.counts["detections"] == 12
    assert out.counts.get("route_ransac", 0) == out.counts["with_grasp"] >= 10  # visible faces with >= 30 points
    path = tmp_path / "pred.json"
    io.atomic_write_json(path, out.results)
    preds = load_predictions_file(path, io.Dataset(toy_dataset))  # the strict reader takes it, order included
    assert [p.get("order") for p in preds] == [r.get("order") for r in out.results]
    res = ev.evaluate(data=toy_dataset, pred=path, score_threshold=0.0)
    assert res.metrics["AP50"] == pytest.approx(1.0)  # the double's boxes are the truth
    assert res.metrics["pose_mae_deg"] < 1.0  # RANSAC on the true face's depth (1 mm steps): the flat top
    for r in out.results:  # each box got its own face, not the face of the parcel lying on it
        p = truth.parcel_of_box(truth.data.scene(truth.data.scene_ids[r["image_id"] - 1]), r["bbox"])
        if p.pickable:  # at least half the face visible: its centre is near the true grasp point
            assert np.linalg.norm(np.subtract(r["grasp"]["point_px"], p.grasp.point_px)) < 3.0
    assert res.metrics["occlusion_mae"] == pytest.approx(0.0, abs=1e-6)  # passed through from the model
    # The image's regions map is the model's (the true map), so the region metrics are perfect.
    assert all(np.array_equal(out.regions[i + 1], truth.data.arrays(truth.data.scene(s), need=("regions",)).regions)
               for i, s in enumerate(truth.data.scene_ids))
    # rsdnn: nearest to the robot base first, against the distances of the true sorting points.
    by_image: dict[int, list] = {}
    for r in out.results:
        by_image.setdefault(r["image_id"], []).append(r)
    base = np.asarray(PipelineConfig().robot_base_world)
    for image_id, rows in by_image.items():
        sc = truth.data.scene(truth.data.scene_ids[image_id - 1])
        placed = sorted((r for r in rows if "order" in r), key=lambda r: r["order"])
        assert [r["order"] for r in placed] == list(range(len(placed)))
        dist = [float(np.linalg.norm(_world(sc, truth.parcel_of_box(sc, r["bbox"]).grasp.point_cam)[0] - base))
                for r in placed]
        assert all(a <= b + 0.01 for a, b in zip(dist, dist[1:])), dist  # the RANSAC centre is within 1 cm


def test_region_route_with_instance_masks(toy_dataset, truth):
    """An instance detector's mask (Mask R-CNN) tells the pipeline which face of the map is the parcel's."""
    out = _truth_pipeline(truth, "regions", masks=True, order="vsmt").run_dataset(toy_dataset, seed=0, warmup=0)
    assert all("segmentation" in r for r in out.results) and out.counts["with_grasp"] >= 10
    for r in out.results:
        sc = truth.data.scene(truth.data.scene_ids[r["image_id"] - 1])
        p = truth.parcel_of_box(sc, r["bbox"])
        if "grasp" in r:  # the fitted centre lies on the parcel's own visible face
            u, v = (int(round(x)) for x in r["grasp"]["point_px"])
            inst = truth.data.arrays(sc, need=("instances",)).instances
            assert inst[v, u] == p.instance_id or p.occlusion_degree < 0.5
            assert geometry.angle_between_deg(r["grasp"]["normal_cam"], p.grasp.normal_cam) < 2.0


def test_regions_map_composed_from_per_detection_maps():
    a = np.array([[1, 2, 0], [2, 2, 0]], np.uint8)
    b = np.array([[2, 1, 1], [0, 2, 0]], np.uint8)
    out = compose_regions([{"region": a}, {}, {"region": b}], (2, 3))
    assert out.tolist() == [[1, 1, 1], [2, 2, 0]]  # pickable wherever any detection says so


def test_keypoint_route_eq11_and_vsmt(toy_dataset, truth, tmp_path):
    out = _truth_pipeline(truth, "keypoints", order="vsmt").run_dataset(toy_dataset, seed=0, warmup=0)
    n_visible = 0
    for r in out.results:
        sc = truth.data.scene(truth.data.scene_ids[r["image_id"] - 1])
        p = truth.parcel_of_box(sc, r["bbox"])
        # The sorting position is the crossing of the keypoints' diagonals: the label, by its definition.
        assert r["sorting_position_px"] == pytest.approx(list(p.sorting_position_px), abs=2e-3)
        assert np.reshape(r["keypoints"], (4, 3))[:, :2] == pytest.approx(np.array([(k.u, k.v) for k in p.keypoints]),
                                                                          abs=1e-3)
        if all(k.visibility == 2 for k in p.keypoints[:3]):
            # eq. 11 lifts P1..P3 with depth: right where they are visible. A corner hidden under another
            # parcel lifts onto that parcel (eq. 11 has no visibility), so those parcels are not checked.
            assert geometry.angle_between_deg(r["grasp"]["normal_cam"], p.grasp.normal_cam) < 3.0
            n_visible += 1
    assert n_visible >= 6
    # vsmt: the highest score first, in every image.
    for image_id in {r["image_id"] for r in out.results}:
        rows = [r for r in out.results if r["image_id"] == image_id and "order" in r]
        assert [r["score"] for r in sorted(rows, key=lambda r: r["order"])] == sorted((r["score"] for r in rows),
                                                                                       reverse=True)
    assert out.counts.get("route_eq11", 0) + out.counts.get("route_model_normal", 0) == out.counts["with_grasp"] > 0
    path = tmp_path / "pred.json"
    io.atomic_write_json(path, out.results)
    res = ev.evaluate(data=toy_dataset, pred=path, score_threshold=0.0)
    assert res.metrics["NME"] == pytest.approx(0.0, abs=1e-4) and res.metrics["position_mae_px"] < 2e-3


def test_suction_route_lifts_the_point_onto_its_local_plane(toy_dataset, truth):
    out = _truth_pipeline(truth, "suction", order="vsmf").run_dataset(toy_dataset, seed=0, warmup=0)
    errs = []
    for r in out.results:
        sc = truth.data.scene(truth.data.scene_ids[r["image_id"] - 1])
        p = truth.parcel_of_box(sc, r["bbox"])
        assert "sorting_position_px" not in r  # a suction point is not the sorting position
        if "grasp" in r:
            assert r["grasp"]["point_px"] == pytest.approx(list(p.grasp.point_px), abs=1e-3)
            assert 1000 * np.linalg.norm(np.subtract(r["grasp"]["point_cam"], p.grasp.point_cam)) < 2.0  # mm
            errs.append(geometry.angle_between_deg(r["grasp"]["normal_cam"], p.grasp.normal_cam))
    # The cup's disc is ~6 px (3 cm at 0.7 m) wide and the depth comes in 1 mm steps: atan(1 / 30) = 2 degrees
    # a step, so a few degrees is the floor of a local normal here.
    assert len(errs) >= 10 and np.mean(errs) < 4.0 and max(errs) < 8.0


def test_box_centre_route_poses_the_box_centre_on_its_local_plane(toy_dataset, truth):
    """No grasp model (seed 003's rule): the grasp pixel is the detection box's centre, lifted onto the RANSAC
    plane of the depth within the cup's radius, like a suction pixel."""
    det = (_entry("truth_detector", DETECTION), _TruthDetector(truth))
    pipe = Pipeline(det, None, PipelineConfig(score_threshold=0.0, order="vsmt"))
    assert pipe.route == "box_centre" and pipe.describe()["grasp"] == "box_centre"
    out = pipe.run_dataset(toy_dataset, seed=0, warmup=0)
    assert set(out.counts) >= {"route_box_centre"} and out.regions is None
    near = []
    for r in out.results:
        if "grasp" not in r:
            continue
        x, y, w, h = r["bbox"]
        assert r["grasp"]["point_px"] == pytest.approx([x + w / 2, y + h / 2], abs=1e-3)
        sc = truth.data.scene(truth.data.scene_ids[r["image_id"] - 1])
        K = np.asarray(sc.camera.K)
        X, Y, Z = r["grasp"]["point_cam"]
        assert [K[0, 0] * X / Z + K[0, 2], K[1, 1] * Y / Z + K[1, 2]] == pytest.approx(r["grasp"]["point_px"], abs=0.05)
        u, v = (int(c) for c in r["grasp"]["point_px"])
        depth = camera.depth_png_to_metres(truth.data.arrays(sc, need=("depth",)).depth, sc.camera.depth_scale)
        if depth[v, u] > 0:
            near.append(abs(Z - float(depth[v, u])) < 0.01)
    # Mostly on the sensor's surface at the centre; a centre on an edge between two parcels (an occluded
    # box's centre) takes the local plane's depth, which may differ by a step there.
    assert len(near) >= 10 and np.mean(near) >= 0.7


def test_vsmf_order_is_eq3_over_the_parcels(toy_dataset, truth):
    """VS-MF with the true occlusion degrees: the order sorts S (seed 001 eq. 3) computed from the true
    normals and heights, within what the fitted poses can change (ties closer than 0.01)."""
    cfg = PipelineConfig(k=(2.0, 1.0, 1.0))
    out = _truth_pipeline(truth, "regions", order="vsmf").run_dataset(toy_dataset, seed=0, warmup=0)
    for image_id in {r["image_id"] for r in out.results}:
        sc = truth.data.scene(truth.data.scene_ids[image_id - 1])
        rows = sorted((r for r in out.results if r["image_id"] == image_id and "order" in r), key=lambda r: r["order"])
        ps = [truth.parcel_of_box(sc, r["bbox"]) for r in rows]
        n_w, h = order_mod.to_up_frame(np.array([p.grasp.normal_cam for p in ps]),
                                       np.array([p.grasp.point_cam for p in ps]), np.asarray(sc.camera.T_world_cam))
        s = order_mod.vsmf_scores(np.array([p.occlusion_degree for p in ps]), n_w, h, cfg.vsmf())
        assert all(a >= b - 0.01 for a, b in zip(s, s[1:])), s


# ------------------------------------------------------------------------- checks and errors --

def test_model_output_and_config_are_checked():
    with pytest.raises(ParcelDataError, match="per-detection outputs for 2"):
        check_grasp_output({"per_detection": [{}]}, 2, (4, 5), "m")
    with pytest.raises(ParcelDataError, match="unknown key") as e:
        check_grasp_output({"per_detection": [{"keypiont": 1}]}, 1, (4, 5), "m")
    assert e.value.field == "per_detection[0].keypiont"
    with pytest.raises(ParcelDataError, match="shape"):
        check_grasp_output({"regions": np.zeros((5, 4))}, 0, (4, 5), "m")
    with pytest.raises(ParcelDataError, match="values other than"):
        check_grasp_output({"per_detection": [{"region": np.full((4, 5), 3)}]}, 1, (4, 5), "m")
    with pytest.raises(ParcelDataError, match="non-finite"):
        check_grasp_output({"per_detection": [{"keypoints": np.full((4, 2), np.nan)}]}, 1, (4, 5), "m")
    reg, per = check_grasp_output({"per_detection": [{"occlusion_degree": 1.2, "normal_cam": [0, 0, -2]}]}, 1,
                                  (4, 5), "m")
    assert reg is None and per[0]["occlusion_degree"] == 1.0 and per[0]["normal_cam"].tolist() == [0, 0, -1]
    with pytest.raises(ConfigError) as e:
        PipelineConfig(order="nearest")
    assert e.value.field == "order"
    with pytest.raises(ConfigError) as e:
        PipelineConfig.from_dict({"score_treshold": 0.3})
    assert e.value.field == "score_treshold"
    # pixel (r, c) is in box [x, y, w, h] when its centre (c + 0.5, r + 0.5) is
    assert box_mask([1.0, 0.0, 2.0, 1.0], (2, 4)).tolist() == [[False, True, True, False], [False] * 4]


def test_box_faces_split_by_depth_and_owned_by_the_best_fitting_box():
    """A 10x8 px face at 0.70 m with a 3x3 px parcel at 0.65 m on it: the regions map marks both faces 1 and
    they touch. The depth step cuts them apart on the lower face (the ring around the small parcel), and
    the big box keeps its own face although the small face lies inside its box too."""
    regions = np.zeros((10, 12), np.uint8)
    regions[:8, :10] = 1
    depth = np.where(regions > 0, 0.70, 0.9).astype(np.float32)
    depth[2:5, 3:6] = 0.65
    big, small = [0.0, 0.0, 10.0, 8.0], [3.0, 2.0, 3.0, 3.0]
    f_big, f_small = assign_box_faces(regions, depth, [big, small], step_m=0.01)
    want_small = np.zeros_like(regions, bool)
    want_small[2:5, 3:6] = True
    ring = np.zeros_like(want_small)
    ring[1:6, 2:7] = True  # the small face and its 8-neighbours
    assert np.array_equal(f_small, want_small)
    assert np.array_equal(f_big, (regions == 1) & ~ring)
    assert np.array_equal(depth_steps(depth, 0.01) & (regions == 1), ring & ~want_small)
    # Without the step (one flat surface) it is one face, and it goes to the box it fits: the big one.
    f_big2, f_small2 = assign_box_faces(regions, np.full_like(depth, 0.7), [big, small], step_m=0.01)
    assert np.array_equal(f_big2, regions == 1) and f_small2 is None


def test_suction_pose_on_a_known_plane():
    """A plane tilted 20 degrees about the camera x axis: the pose's normal and point lie on it."""
    K = camera.intrinsics(100.0, 100.0, 32.0, 24.0)
    n = np.array([0.0, np.sin(np.radians(20)), -np.cos(np.radians(20))])  # towards the camera
    p0 = np.array([0.0, 0.0, 0.5])
    vv, uu = np.mgrid[0:48, 0:64].astype(np.float64)
    rays = np.stack([(uu - 32) / 100, (vv - 24) / 100, np.ones_like(uu)], -1)
    depth = ((p0 @ n) / (rays @ n)).astype(np.float32)  # z where each ray (x, y, 1) meets the plane
    g = grasp_pose_from_suction(np.array([40.0, 30.0]), depth, K, np.random.default_rng(0), radius_m=0.015)
    assert geometry.angle_between_deg(g.normal_cam, n) < 0.1
    assert abs(float((g.position_cam - p0) @ n)) < 1e-4  # on the plane
    assert camera.project(g.position_cam[None], K)[0] == pytest.approx([40.0, 30.0], abs=1e-3)


def test_rsdnn_and_vsmf_need_extrinsics(toy_dataset, truth):
    pipe = _truth_pipeline(truth, "suction", order="vsmf")
    sc = truth.data.scene(truth.data.scene_ids[0])
    arr = truth.data.arrays(sc, need=("rgb", "depth"))
    d = camera.depth_png_to_metres(arr.depth)
    with pytest.raises(ParcelDataError, match="extrinsics") as e:
        pipe.run_image(arr.rgb, d, np.asarray(sc.camera.K), None, np.random.default_rng(0))
    assert "vsmt" in e.value.hint
    out = dataclasses.replace(pipe.config, order="vsmt")
    pipe.config = out
    assert pipe.run_image(arr.rgb, d, np.asarray(sc.camera.K), None, np.random.default_rng(0)).first_pick() is not None
    with pytest.raises(ParcelDataError, match="the detector 'truth_suction' is a suction model"):
        Pipeline((pipe.grasp_entry, pipe.grasp_model), (pipe.grasp_entry, pipe.grasp_model))
    with pytest.raises(ParcelDataError, match="no per-image prediction"):
        Pipeline((pipe.det_entry, pipe.det_model), (pipe.det_entry, pipe.det_model))


def test_first_pick_precision(toy_dataset):
    """Hand-made orders on the ground truth written as predictions: image 1's first pick an unpickable
    parcel, image 2's a pickable one, image 3 none -> 1 of 2."""
    from parceldata.exporters.coco import build_coco

    gt = build_coco(io.Dataset(toy_dataset))
    preds = ev.gt_as_predictions(gt)
    pick = {a["id"]: a["pickable"] for a in gt["annotations"]}
    ann_of = [a["id"] for a in gt["annotations"] if not a.get("iscrowd", 0)]
    img1 = [k for k, p in enumerate(preds) if p["image_id"] == 1]
    img2 = [k for k, p in enumerate(preds) if p["image_id"] == 2]
    un1 = next(k for k in img1 if not pick[ann_of[k]])
    ok2 = next(k for k in img2 if pick[ann_of[k]])
    preds[un1]["order"] = 0
    preds[ok2]["order"] = 0
    preds[next(k for k in img2 if k != ok2)]["order"] = 1
    res = ev.EvalResult()
    ev.instance_block(gt, preds, 0.5, res)
    assert res.metrics["first_pick_precision"] == 0.5 and res.counts["first_picks"] == 2


# ---------------------------------------------------------------------- the CLI, a real detector --

def _nearest_surface(calls: list | None = None):
    """A region double needing no labels: in each box, the pixels within 1 cm of the box's nearest 5 %
    are pickable, the box's other readings unpickable."""

    def predict_image(model, rgb, depth_m, K, dets):
        if calls is not None:
            calls.append((rgb.dtype, rgb.shape, depth_m.dtype, depth_m.shape, np.asarray(K).copy()))
        h, w = depth_m.shape
        per = []
        for d in dets:
            x, y, bw, bh = d["bbox"]
            inside = box_mask(d["bbox"], (h, w)) & (depth_m > 0)
            reg = np.zeros((h, w), np.uint8)
            if inside.any():
                near = np.percentile(depth_m[inside], 5)
                reg[inside] = np.where(depth_m[inside] <= near + 0.01, 1, 2)
            per.append({"region": reg})
        return {"per_detection": per}

    return predict_image


def _register_double(monkeypatch, tmp_path, calls=None):
    entry = _entry("test_nearest_surface", _task("regions", _nearest_surface(calls)), modality="rgbd")
    monkeypatch.setitem(registry._MODELS, entry.name, entry)  # for this test only
    run = tmp_path / "grasp_run"
    run.mkdir()
    (run / "run.yaml").write_text(yaml.safe_dump({"model": {"name": entry.name, "config": {}}}))
    torch.save({}, run / "best.pt")
    return run


@pytest.fixture(scope="module")
def yolo_run(toy_dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("yolo") / "run"
    assert main(["train", "yolov3_slim", "--data", str(toy_dataset), "--out", str(run), "--profile", "smoke",
                 "--epochs", "1", "--threads", "1"]) == 0
    return run


def test_cli_pipeline_with_a_smoke_trained_detector_then_evaluate(toy_dataset, yolo_run, tmp_path, monkeypatch,
                                                                 capsys):
    grasp = _register_double(monkeypatch, tmp_path)
    outs = []
    for k in range(2):
        d = tmp_path / f"out{k}"
        args = ["pipeline", "--detector", str(yolo_run), "--grasp", str(grasp), "--order", "vsmf", "--data",
                str(toy_dataset), "--out", str(d / "pred.json"), "--score-threshold", "0", "--max-detections", "12",
                "--threads", "1"]
        if k == 0:
            args += ["--regions", str(d / "regions"), "--latency", str(d / "lat.json")]
        assert main(args) == 0
        outs.append(d)
    assert "next: parceldata evaluate" in capsys.readouterr().out
    pred = outs[0] / "pred.json"
    assert pred.read_bytes() == (outs[1] / "pred.json").read_bytes()  # seeded RANSAC: the same bytes
    rec = yaml.safe_load((outs[0] / "pred.json.run.yaml").read_text())
    assert rec["pipeline"]["detector"] == "yolov3_slim" and rec["pipeline"]["config"]["order"] == "vsmf"
    preds = load_predictions_file(pred, io.Dataset(toy_dataset))
    for image_id in (1, 2, 3):
        rows = [p for p in preds if p["image_id"] == image_id]
        assert len(rows) == 12  # --max-detections
        orders = sorted(p["order"] for p in rows if "order" in p)
        assert orders == list(range(len(orders))) and len(orders) == sum("grasp" in p for p in rows) > 0
    lat = latency_format.read_latency_record(outs[0] / "lat.json")
    assert set(lat["stages"]) == set(STAGES) and lat["runs"] == 3 and lat["threads"] == 1
    assert all(v["runs"] == 3 for v in lat["stages"].values()) and len(lat["per_image"]) == 3
    row = lat["per_image"][0]
    assert row["total_ms"] >= sum(row[f"{s}_ms"] for s in STAGES) - 1e-3  # the stages are parts of the whole
    assert sorted(x.name for x in (outs[0] / "regions").iterdir()) == ["1.png", "2.png", "3.png"]
    assert main(["evaluate", "--data", str(toy_dataset), "--pred", str(pred), "--regions", str(outs[0] / "regions"),
                 "--latency", str(outs[0] / "lat.json"), "--score-threshold", "0",
                 "--out", str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert set(m["latency_stages_ms"]) == set(STAGES) and "PA" in m and "first_pick_precision" in m


def test_pick_test_with_the_model_policy(toy_dataset, yolo_run, tmp_path, monkeypatch):
    calls: list = []
    grasp = _register_double(monkeypatch, tmp_path, calls)
    spec_file = tmp_path / "pipeline.yaml"
    spec_file.write_text(yaml.safe_dump({"detector": str(yolo_run), "grasp": grasp.name, "order": "vsmt",
                                         "score_threshold": 0.0, "max_detections": 8}))
    logs = []
    for k in range(2):
        out = tmp_path / f"pick{k}"
        assert main(["pick-test", "--model", str(spec_file), "--order", "vsmf", "--rounds", "1", "--seed", "0",
                     "--preset", "tiny", "--no-rerun", "--out", str(out)]) == 0
        logs.append((out / "picks.json").read_bytes())
    assert logs[0] == logs[1]
    rounds = picklog.read_pick_log(tmp_path / "pick0" / "picks.json")
    assert len(rounds) == 1 and rounds[0].end in picklog.ROUND_ENDS and rounds[0].picks
    for p in rounds[0].picks:
        assert (p.cause is None) == p.success and p.cycle_s > 0
    s = json.loads((tmp_path / "pick0" / "summary.json").read_text())
    assert s["policy"] == "model" and s["order"] == "vsmf"  # --order overrides the file's vsmt
    assert s["pipeline"]["grasp"] == str(grasp) and set(s["compute_s"]["perception_stages"]) == set(STAGES)
    # The policy saw the camera's view only: uint8 RGB, float32 metric depth of the same size, the intrinsics.
    dt, shape, ddt, dshape, K = calls[0]
    assert dt == np.uint8 and shape[2] == 3 and ddt == np.float32 and dshape == shape[:2] and K.shape == (3, 3)
    assert main(["evaluate", "--picks", str(tmp_path / "pick0" / "picks.json")]) == 0
    with pytest.raises(ParcelDataError, match="unknown setting"):
        PipelineSpec.from_file(_write(tmp_path / "bad.yaml", {"detector": "a", "grasp": "b", "oder": "vsmf"}))


def _write(path, data):
    path.write_text(yaml.safe_dump(data))
    return path
