"""The perception pipeline (``parceldata pipeline``, ``parceldata pick-test --model``): detection, the
grasp model, the grasp pose from depth and the sorting order, per image, each stage timed.

Inputs per image: RGB (H, W, 3) uint8, the sensor depth (H, W) in metres (0 = no reading), the
intrinsics K (3, 3) and, for the ``rsdnn`` and ``vsmf`` orders, the camera's extrinsics T_world_cam
(the cell's calibration, not a label). Nothing else of the scene is read.

1. **detection**: the detector run's forward (eval mode) on the image, built the way it trained on it
   (``parceldata.datasets.stack_channels``), as results entries (``models.predict.to_results``); entries
   scoring below ``score_threshold`` are dropped (and all but the ``max_detections`` best, if set).
2. **grasp model**: the grasp run's ``task.predict_image(model, rgb, depth_m, K, detections)``
   (``models/tasks.py``) with one ``{"bbox", "category_id", "score"}`` per kept detection. Its output
   is checked (shapes, values, no unknown key) before it is used.
3. **grasp pose** from depth, by the grasp model's task (``eval.grasp``):
   - ``regions`` (MS-ST, ParcelNet; seed 001 section 2.3): RANSAC sorting plane of the detection's
     pickable region (its own region, or the image map's face in its mask: :func:`pickable_region`;
     or, with only a box, the map's face that best fits it: :func:`assign_box_faces`), the inliers'
     centre as grasp point and sorting position, the plane's outward normal (``grasp_pose_from_region``);
   - ``keypoints`` (the keypoint net of seed 000, eq. 11): n = P1P2 x P1P3 of the lifted keypoints, the
     diagonals' crossing as sorting position and grasp point (``grasp_pose_from_keypoints``). Where a
     keypoint has no depth reading and the model predicts ``normal_cam``, that normal is used at the
     lifted crossing instead;
   - ``suction`` (GQ-CNN, seed 002): the suction pixel on the RANSAC plane of the depth within the cup's
     radius around it, the plane's outward normal (:func:`grasp_pose_from_suction`);
   - ``box_centre`` (no grasp model: ``grasp: box_centre``): seed 003's rule (section 3.3, "the centre of
     the diagonal of the box"): the detection box's centre pixel, posed like a suction pixel.
   A detection without a pose (too few depth points, no pickable pixel) keeps its entry without
   ``grasp`` and takes no place in the order.
4. **order** over the image's parcels with a pose (``eval.order``): ``rsdnn`` the nearest to the robot
   base first, ``vsmt`` the highest detection score first, ``vsmf`` the highest score S of seed 001
   eq. 3 (S_OD from the model's ``occlusion_degree``, 1 where it predicts none; the normals and heights
   in the world frame). Each entry with a pose gets ``order`` (0 = picked first; unique per image).

Randomness: RANSAC draws from the generator the caller passes (``run_dataset``: one per image, seeded
by (seed, image id)), so the results are the same bytes whatever the image order. Latency: each stage
is timed with ``time.perf_counter`` (after ``torch.cuda.synchronize`` on a GPU), per image; the
record (``parceldata.formats.latency``) summarises the whole image and each stage by the protocol of
``eval.latency`` (median, percentiles, FPS).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from parceldata.eval import grasp as grasp_mod
from parceldata.eval import latency as latency_mod
from parceldata.eval import order as order_mod
from parceldata.models.predict import to_results
from parceldata.models.registry import ModelEntry
from pycocotools import mask as mask_utils

from parceldata import camera, geometry, io, labels
from parceldata.datasets import stack_channels
from parceldata.errors import ConfigError, ParcelDataError
from parceldata.formats.pipelinefile import BOX_CENTRE  # the grasp "run" of seed 003's rule (stage 3)

STAGES: tuple[str, ...] = ("detection", "grasp_model", "grasp_pose", "order")
ROUTES: dict[str, str] = {"regions": "ransac", "keypoints": "eq11", "suction": "suction"}  # grasp task -> route
PER_DETECTION_KEYS: tuple[str, ...] = ("keypoints", "keypoint_scores", "euler_deg", "normal_cam", "occlusion_degree",
                                       "region", "suction_px", "suction_quality")


@dataclass(frozen=True)
class PipelineConfig:
    """The pipeline's settings (``parceldata pipeline`` options, the pipeline file's keys)."""

    order: str = "vsmf"  # rsdnn | vsmt | vsmf
    score_threshold: float = 0.5  # detections below it are dropped (evaluate's default operating point)
    max_detections: int | None = None  # keep at most this many detections per image, the highest scores
    k: tuple[float, float, float] = (2.0, 1.0, 1.0)  # VS-MF weights k_OD, k_NV, k_H (seed 001 eq. 3)
    height_range_m: tuple[float, float] = order_mod.VSMF_HEIGHT_M  # eq. 2's h_min, h_max (world z, metres)
    robot_base_world: tuple[float, float, float] = order_mod.ROBOT_BASE_WORLD  # rsdnn's reference point (world, metres)
    ransac_threshold_m: float = 0.005  # inlier distance of the sorting plane
    ransac_iterations: int = 200
    min_region_px: int = 30  # depth points a region needs for a plane
    depth_step_m: float = 0.01  # a depth step beyond this separates two faces of a regions map
    cup_radius_m: float = 0.015  # the suction route's plane support (the default 30 mm cup)
    keypoint_window: int = 1  # keypoints are lifted with the median depth of a (2w+1)^2 window

    def __post_init__(self) -> None:
        if self.order not in order_mod.STRATEGIES:
            raise ConfigError(f"unknown order {self.order!r}; known: {', '.join(order_mod.STRATEGIES)}", field="order")
        if not _finite(self.score_threshold):
            raise ConfigError(f"must be a number, got {self.score_threshold!r}", field="score_threshold")
        for name, n in (("k", 3), ("height_range_m", 2), ("robot_base_world", 3)):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != n or not all(_finite(x) for x in v):
                raise ConfigError(f"must be {n} numbers, got {v!r}", field=name)
        order_mod.VsmfConfig(k_od=self.k[0], k_nv=self.k[1], k_h=self.k[2], h_min=self.height_range_m[0],
                             h_max=self.height_range_m[1])  # checks the weights and the range
        for name in ("ransac_threshold_m", "cup_radius_m", "depth_step_m"):
            if not _finite(getattr(self, name)) or getattr(self, name) <= 0:
                raise ConfigError(f"must be a number > 0, got {getattr(self, name)!r}", field=name)
        if self.max_detections is not None and (not isinstance(self.max_detections, int) or self.max_detections < 1):
            raise ConfigError(f"must be an integer >= 1 or null, got {self.max_detections!r}", field="max_detections")
        for name, lo in (("ransac_iterations", 1), ("min_region_px", 3), ("keypoint_window", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ConfigError(f"must be an integer >= {lo}, got {v!r}", field=name)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, file: str | Path | None = None) -> PipelineConfig:
        """A config from plain data (YAML): unknown keys refused, lists taken as tuples."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ConfigError(f"unknown setting(s) {unknown}", file=file, field=unknown[0],
                              hint=f"known: detector, grasp, {', '.join(names)}")
        vals = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        try:
            return cls(**vals)
        except ConfigError as e:
            raise ConfigError(e.reason, file=file, field=e.field, hint=e.hint) from None

    def vsmf(self) -> order_mod.VsmfConfig:
        return order_mod.VsmfConfig(k_od=self.k[0], k_nv=self.k[1], k_h=self.k[2], h_min=self.height_range_m[0],
                                    h_max=self.height_range_m[1])


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and bool(np.isfinite(x))


@dataclass(frozen=True)
class PipelineSpec:
    """What a pipeline is made of: two run folders and the settings (plain data; picklable)."""

    detector: str
    grasp: str  # a run folder, or BOX_CENTRE
    config: PipelineConfig = field(default_factory=PipelineConfig)

    @classmethod
    def from_file(cls, path: str | Path, **overrides: Any) -> PipelineSpec:
        """Read a pipeline file (``parceldata.formats.pipelinefile``); ``overrides`` (not None) replace its
        settings (``parceldata pick-test --order``, ``--k``)."""
        from parceldata.formats.pipelinefile import read_pipeline_file

        runs, settings = read_pipeline_file(path)
        settings.update({k: v for k, v in overrides.items() if v is not None})
        return cls(str(runs["detector"]), str(runs["grasp"]), PipelineConfig.from_dict(settings, file=path))


@dataclass
class ImageOutput:
    """One image through the pipeline."""

    results: list[dict[str, Any]]  # the results entries (datasets/README.md, "Predictions format")
    regions: np.ndarray | None  # (H, W) uint8 0/1/2 map, when the grasp model gives one
    poses: list[grasp_mod.GraspPose | None]  # per entry, unrounded (camera frame)
    routes: list[str]  # per entry: how its pose was found (ransac, eq11, model_normal, suction, none)
    times_ms: dict[str, float]  # per stage and "total"

    def first_pick(self) -> int | None:
        """Index into ``results`` of the entry with ``order`` 0, or None when no parcel has a pose."""
        return next((i for i, r in enumerate(self.results) if r.get("order") == 0), None)


@dataclass
class DatasetOutput:
    results: list[dict[str, Any]]
    regions: dict[int, np.ndarray] | None  # image id -> map, when every image has one
    latency: dict[str, Any]  # the latency record (parceldata.formats.latency)
    counts: dict[str, int]


# ---------------------------------------------------------------------------- grasp poses -----

def box_mask(bbox: list[float], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the pixels whose centres lie in a COCO box [x, y, w, h] (pixel edges: the centre of
    pixel (r, c) is at (c + 0.5, r + 0.5))."""
    h, w = shape
    x, y, bw, bh = (float(v) for v in bbox)
    cols = (np.arange(w) + 0.5 >= x) & (np.arange(w) + 0.5 <= x + bw)
    rows = (np.arange(h) + 0.5 >= y) & (np.arange(h) + 0.5 <= y + bh)
    return rows[:, None] & cols[None, :]


def depth_steps(depth_m: np.ndarray, step_m: float) -> np.ndarray:
    """(H, W) bool: pixels without a reading, and the farther pixel of every 8-neighbour pair whose depths
    differ by more than ``step_m``: the edge between two surfaces, cut on the lower one, so that the upper
    face keeps all its pixels and no 8-connected path crosses the step."""
    d = np.asarray(depth_m, np.float64)
    valid = np.isfinite(d) & (d > 0)
    out = ~valid
    h, w = d.shape
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = (slice(0, h - dr), slice(max(0, -dc), w - max(0, dc)))
        b = (slice(dr, h), slice(max(0, dc), w - max(0, -dc)))
        ok = valid[a] & valid[b]
        diff = np.where(ok, d[a] - d[b], 0.0)
        out[a] |= ok & (diff > step_m)
        out[b] |= ok & (-diff > step_m)
    return out


def pickable_region(out: dict[str, Any], entry: dict[str, Any], regions: np.ndarray | None, depth_m: np.ndarray,
                    step_m: float = 0.01) -> np.ndarray | None:
    """(H, W) bool: the pickable region of a detection with its own ``region`` (crop models) or an instance
    mask (``segmentation``, with the image's map), or None (no pickable pixel, or a box-only detection:
    :func:`assign_box_faces`).

    The largest 8-connected component of its pickable pixels, cut along depth steps (:func:`depth_steps`):
    a regions map marks every visible sorting face 1, and the faces of a stack touch in the image, so
    only depth tells where one ends.
    """
    if "region" in out:
        cand = out["region"] == 1
    elif regions is not None and "segmentation" in entry:
        seg = entry["segmentation"]
        support = mask_utils.decode({"size": seg["size"], "counts": seg["counts"].encode("ascii")}).astype(bool)
        cand = (regions == 1) & support
    else:
        return None
    cand = cand & ~depth_steps(depth_m, step_m)
    if not cand.any():
        return None
    _, lab, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=8)
    return lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))  # ties: the first in row-major order


def assign_box_faces(regions: np.ndarray, depth_m: np.ndarray, boxes: list[list[float]],
                     step_m: float = 0.01) -> list[np.ndarray | None]:
    """(H, W) bool pickable region (or None) of each COCO box, from the image's regions map alone.

    The faces are the 8-connected components of the map's pickable pixels cut along depth steps
    (:func:`depth_steps`). Each face goes to the box that best overlaps its bounding box (IoU; ties: the
    earlier box) among the boxes that hold some of it, and each box takes the largest of its faces
    (the part inside it). A box overlaps its neighbours' faces, and a parcel resting on a larger one
    lies wholly inside the larger one's box, often as its largest face; but a face's bounding box
    matches its own parcel's box best, so the lower parcel keeps its own visible face.
    """
    shape = depth_m.shape
    out: list[np.ndarray | None] = [None] * len(boxes)
    cand = (regions == 1) & ~depth_steps(depth_m, step_m)
    if not boxes or not cand.any():
        return out
    n, lab, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=8)
    inside = [box_mask(b, shape) for b in boxes]
    iou = np.asarray(mask_utils.iou(stats[1:, :4].astype(np.float64), np.asarray(boxes, np.float64),
                                    np.zeros(len(boxes), np.uint8)), np.float64).reshape(n - 1, len(boxes))
    held = np.zeros((n - 1, len(boxes)), np.int64)  # pixels of face f inside box j
    for j, m in enumerate(inside):
        held[:, j] = np.bincount(lab[m], minlength=n)[1:]
    owner = np.where(held > 0, iou, -1.0).argmax(axis=1)  # argmax: ties go to the earlier box
    for j in range(len(boxes)):
        mine = [f for f in range(n - 1) if owner[f] == j and held[f, j] > 0]
        if mine:
            f = max(mine, key=lambda f: (int(held[f, j]), -f))
            out[j] = (lab == f + 1) & inside[j]
    return out


def grasp_pose_from_suction(uv: np.ndarray, depth_m: np.ndarray, K: np.ndarray, rng: np.random.Generator, *,
                            radius_m: float = 0.015, threshold_m: float = 0.005, iterations: int = 200,
                            min_points: int = 6, window: int = 1) -> grasp_mod.GraspPose:
    """A suction pixel (u, v) -> its pose: the point where the pixel's ray meets the RANSAC plane of the
    depth within ``radius_m`` (the cup) around it, and the plane's normal towards the camera.

    The radius in pixels is fx * radius_m / z at the pixel's depth (at least 2 px). Raises ``ValueError``
    when the pixel has no depth or the disc has fewer than ``min_points`` readings.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(2)
    K = np.asarray(K, dtype=np.float64)
    p0 = grasp_mod.lift_pixel(uv, depth_m, K, window)
    if p0 is None:
        raise ValueError("the suction pixel has no depth reading")
    r_px = max(2.0, float(K[0, 0]) * radius_m / float(p0[2]))
    h, w = depth_m.shape
    vv, uu = np.mgrid[0:h, 0:w]
    disc = (uu - uv[0]) ** 2 + (vv - uv[1]) ** 2 <= r_px ** 2
    pts = grasp_mod.region_points(disc, depth_m, K)
    if len(pts) < max(3, min_points):
        raise ValueError(f"{len(pts)} depth readings within the cup, fewer than {max(3, min_points)}")
    plane = geometry.fit_plane_ransac(pts, rng, threshold=threshold_m, iterations=iterations)
    hit = camera.intersect_plane(uv[None], K, plane)[0]
    position = hit if np.isfinite(hit).all() else p0
    normal = geometry.orient_towards(plane.normal, -position)
    return grasp_mod.GraspPose(position_cam=position, point_px=(float(uv[0]), float(uv[1])), normal_cam=normal,
                               euler_deg=geometry.euler_deg(geometry.grasp_rotation(normal)), n_points=len(pts),
                               inlier_ratio=float(plane.inliers.mean()))


# ------------------------------------------------------------------------- model outputs -----

def check_grasp_output(raw: Any, n: int, shape: tuple[int, int], name: str) -> tuple[np.ndarray | None, list[dict]]:
    """A grasp model's ``predict_image`` output as (regions map or None, ``n`` per-detection dicts of
    numpy arrays and floats); ParcelDataError naming the model and the field for anything malformed."""
    h, w = shape

    def fail(fld: str, msg: str) -> ParcelDataError:
        return ParcelDataError(f"grasp model {name!r}: predict_image returned {msg}", field=fld,
                               hint="models/tasks.py documents predict_image's output")

    def labels_map(v: Any, fld: str) -> np.ndarray:
        a = np.asarray(v)
        if a.shape != (h, w):
            raise fail(fld, f"a map of shape {a.shape}, not the image's {(h, w)}")
        if not np.isin(a, (0, 1, 2)).all():
            raise fail(fld, "values other than 0 (background), 1 (pickable), 2 (unpickable)")
        return a.astype(np.uint8)

    def vec(v: Any, fld: str, shp: tuple[int, ...]) -> np.ndarray:
        a = np.asarray(v, dtype=np.float64)
        if a.shape != shp or not np.isfinite(a).all():
            raise fail(fld, f"{a.shape} (or non-finite values), expected finite {shp}")
        return a

    if not isinstance(raw, dict):
        raise fail("", f"a {type(raw).__name__}, not a dict")
    unknown = sorted(set(raw) - {"regions", "per_detection"})
    if unknown:
        raise fail(unknown[0], f"unknown key(s) {unknown}")
    regions = labels_map(raw["regions"], "regions") if raw.get("regions") is not None else None
    per = raw.get("per_detection", [{}] * n)
    if not isinstance(per, (list, tuple)) or len(per) != n:
        raise fail("per_detection", f"{len(per) if isinstance(per, (list, tuple)) else type(per).__name__} "
                                    f"per-detection outputs for {n} detections")
    out = []
    for i, d in enumerate(per):
        f = f"per_detection[{i}]"
        if not isinstance(d, dict):
            raise fail(f, f"a {type(d).__name__}, not a dict")
        bad = sorted(set(d) - set(PER_DETECTION_KEYS))
        if bad:
            raise fail(f"{f}.{bad[0]}", f"unknown key(s) {bad}; known: {', '.join(PER_DETECTION_KEYS)}")
        o: dict[str, Any] = {}
        for key, shp in (("keypoints", (4, 2)), ("keypoint_scores", (4,)), ("euler_deg", (3,)),
                         ("normal_cam", (3,)), ("suction_px", (2,))):
            if d.get(key) is not None:
                o[key] = vec(d[key], f"{f}.{key}", shp)
        if "normal_cam" in o:
            nrm = float(np.linalg.norm(o["normal_cam"]))
            if nrm < 1e-9:
                raise fail(f"{f}.normal_cam", "a zero normal")
            o["normal_cam"] = o["normal_cam"] / nrm
        for key in ("occlusion_degree", "suction_quality"):
            if d.get(key) is not None:
                o[key] = float(vec(d[key], f"{f}.{key}", ()))
        if "occlusion_degree" in o:
            o["occlusion_degree"] = min(1.0, max(0.0, o["occlusion_degree"]))
        if d.get("region") is not None:
            o["region"] = labels_map(d["region"], f"{f}.region")
        out.append(o)
    return regions, out


def compose_regions(per: list[dict[str, Any]], shape: tuple[int, int]) -> np.ndarray:
    """The image's regions map from per-detection maps: 1 where any detection says pickable, else 2 where
    any says unpickable, else 0 (every visible sorting face is pickable in the map, whichever parcel's
    crop saw it)."""
    out = np.zeros(shape, np.uint8)
    for o in per:
        if "region" in o:
            out[(o["region"] == 2) & (out == 0)] = 2
    for o in per:
        if "region" in o:
            out[o["region"] == 1] = 1
    return out


# ------------------------------------------------------------------------------ the pipeline --

def _r(x: Any, nd: int) -> list[float]:
    return [round(float(v), nd) for v in np.asarray(x, dtype=np.float64).reshape(-1)]


class Pipeline:
    """Detector + grasp model + grasp pose + order (module docstring). Build it from run folders with
    :meth:`from_runs` / :meth:`from_spec`, or from loaded models (``(entry, model)``) directly."""

    def __init__(self, detector: tuple[ModelEntry, torch.nn.Module], grasp: tuple[ModelEntry, torch.nn.Module] | None,
                 config: PipelineConfig | None = None, *, device: str = "cpu",
                 runs: tuple[str | None, str | None] = (None, None)) -> None:
        """``grasp`` None: no grasp model, the box-centre rule (``BOX_CENTRE``)."""
        self.det_entry, self.det_model = detector
        self.grasp_entry, self.grasp_model = grasp if grasp is not None else (None, None)
        self.config = config or PipelineConfig()
        self.device = device
        self.runs = runs
        where = [str(Path(r) / "run.yaml") if r else None for r in runs]
        if self.det_entry.task.name != "detection":
            raise ParcelDataError(f"the detector {self.det_entry.name!r} is a {self.det_entry.task.name} model",
                                  file=where[0], field="model.name",
                                  hint="--detector takes a detection run (yolov3_slim, imp_yolov3, odmf, ssd_r50, "
                                       "maskrcnn_rgbd)")
        self.det_model.eval()
        if self.grasp_entry is None:
            self.route = BOX_CENTRE
            return
        t = self.grasp_entry.task
        if t.predict_image is None or t.name not in ROUTES:
            raise ParcelDataError(f"the grasp model {self.grasp_entry.name!r} ({t.name} task) has no per-image "
                                  "prediction for the pipeline", file=where[1], field="model.name",
                                  hint=f"--grasp takes a run of a {', '.join(ROUTES)} model, or {BOX_CENTRE}")
        self.route = ROUTES[t.name]
        self.grasp_model.eval()

    @property
    def grasp_name(self) -> str:
        """The grasp model's registry name, or ``box_centre``."""
        return BOX_CENTRE if self.grasp_entry is None else self.grasp_entry.name

    @classmethod
    def from_runs(cls, detector_run: str | Path, grasp_run: str | Path, config: PipelineConfig | None = None, *,
                  device: str = "cpu") -> Pipeline:
        from parceldata.models.trainer import load_run_model

        de, _, dm = load_run_model(detector_run, device)
        if str(grasp_run) == BOX_CENTRE:
            return cls((de, dm), None, config, device=device, runs=(str(detector_run), None))
        ge, _, gm = load_run_model(grasp_run, device)
        return cls((de, dm), (ge, gm), config, device=device, runs=(str(detector_run), str(grasp_run)))

    @classmethod
    def from_spec(cls, spec: PipelineSpec, *, device: str = "cpu") -> Pipeline:
        return cls.from_runs(spec.detector, spec.grasp, spec.config, device=device)

    def describe(self) -> dict[str, Any]:
        return {"detector": self.det_entry.name, "detector_run": self.runs[0], "grasp": self.grasp_name,
                "grasp_run": self.runs[1], "grasp_route": self.route,
                "config": {k: list(v) if isinstance(v, tuple) else v
                           for k, v in dataclasses.asdict(self.config).items()}}

    # --------------------------------------------------------------------------- stages --

    def _sync(self) -> None:
        if str(self.device).startswith("cuda") and torch.cuda.is_available():
            torch.cuda.synchronize()

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None, image_id: int = 0) -> list[dict[str, Any]]:
        """Stage 1: results entries of the detector at or above the score threshold."""
        e = self.det_entry
        modality = e.modality if depth_m is not None else (e.predict_modality or "rgb")
        x = stack_channels(rgb, depth_m, modality).to(self.device)
        with torch.no_grad():
            out = self.det_model([x])[0]
        kept = [r for r in to_results(out, image_id) if r["score"] >= self.config.score_threshold]
        if self.config.max_detections is not None and len(kept) > self.config.max_detections:
            kept = sorted(kept, key=lambda r: -r["score"])[: self.config.max_detections]  # stable: ties keep order
        return kept

    def _pose(self, entry: dict[str, Any], o: dict[str, Any], regions: np.ndarray | None, depth_m: np.ndarray,
              K: np.ndarray, rng: np.random.Generator, face: np.ndarray | None = None
              ) -> tuple[grasp_mod.GraspPose | None, Any, str]:
        """Stage 3 for one detection: (pose or None, sorting position (u, v) or None, route taken). ``face``
        is a box-only detection's share of the image's map (:func:`assign_box_faces`)."""
        c = self.config
        if self.route == "ransac":
            region = face if face is not None else pickable_region(o, entry, regions, depth_m, c.depth_step_m)
            if region is None:
                return None, None, "none"
            try:
                pose = grasp_mod.grasp_pose_from_region(region, depth_m, K, rng, threshold_m=c.ransac_threshold_m,
                                                        iterations=c.ransac_iterations, min_points=c.min_region_px)
            except ValueError:
                return None, None, "none"
            return pose, pose.point_px, "ransac"
        if self.route == "eq11":
            if "keypoints" not in o:
                return None, None, "none"
            centre = labels.diagonal_intersection(o["keypoints"])
            try:
                return grasp_mod.grasp_pose_from_keypoints(o["keypoints"], depth_m, K, window=c.keypoint_window), \
                    centre, "eq11"
            except ValueError:
                pass
            position = grasp_mod.lift_pixel(centre, depth_m, K, c.keypoint_window)
            if "normal_cam" not in o or position is None:
                return None, centre, "none"
            normal = geometry.orient_towards(o["normal_cam"], -position)
            pose = grasp_mod.GraspPose(position_cam=position, point_px=(float(centre[0]), float(centre[1])),
                                       normal_cam=normal, euler_deg=geometry.euler_deg(geometry.grasp_rotation(normal)),
                                       n_points=1, inlier_ratio=1.0)
            return pose, centre, "model_normal"
        if "suction_px" not in o:
            return None, None, "none"
        try:
            pose = grasp_pose_from_suction(o["suction_px"], depth_m, K, rng, radius_m=c.cup_radius_m,
                                           threshold_m=c.ransac_threshold_m, iterations=c.ransac_iterations,
                                           window=c.keypoint_window)
        except ValueError:
            return None, None, "none"
        return pose, None, "suction" if self.route == "suction" else BOX_CENTRE

    def rank(self, poses: list[grasp_mod.GraspPose], scores: np.ndarray, occlusion: np.ndarray,
             T_world_cam: np.ndarray | None) -> np.ndarray:
        """Stage 4: indices of ``poses`` in pick order (stable: ties keep the detector's order)."""
        c = self.config
        if not poses:
            return np.zeros(0, np.int64)
        if c.order == "vsmt":
            return order_mod.vsmt_order(scores)
        if T_world_cam is None:
            raise ParcelDataError(f"order {c.order!r} needs the camera's extrinsics (T_world_cam), and this image "
                                  "has none", field="camera.T_world_cam",
                                  hint="use --order vsmt (the detection score), which needs no extrinsics")
        T = np.asarray(T_world_cam, np.float64)
        pos_cam = np.array([p.position_cam for p in poses])
        if c.order == "rsdnn":
            return order_mod.rsdnn_order(camera.transform(T, pos_cam), np.asarray(c.robot_base_world))
        normals, heights = order_mod.to_up_frame(np.array([p.normal_cam for p in poses]), pos_cam, T)
        return order_mod.vsmf_order(occlusion, normals, heights, c.vsmf())

    def run_image(self, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray | None,
                  rng: np.random.Generator, image_id: int = 0) -> ImageOutput:
        """One image through the four stages (module docstring). ``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W)
        metres (0 = no reading), ``K`` (3, 3); RANSAC draws from ``rng``."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ParcelDataError(f"the pipeline takes (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}", field="rgb")
        depth_m = np.asarray(depth_m, dtype=np.float32)
        if depth_m.shape != rgb.shape[:2]:
            raise ParcelDataError(f"depth {depth_m.shape} and RGB {rgb.shape[:2]} differ in size", field="depth")
        K = np.asarray(K, dtype=np.float64)
        shape = depth_m.shape
        times: dict[str, float] = {}
        t_start = t0 = time.perf_counter()
        entries = self.detect(rgb, depth_m, image_id)
        self._sync()
        t1 = time.perf_counter()
        times["detection"] = 1000.0 * (t1 - t0)
        dets = [{"bbox": list(r["bbox"]), "category_id": r["category_id"], "score": r["score"]} for r in entries]
        if self.grasp_entry is None:  # seed 003: the centre of the box's diagonal
            regions, per = None, [{"suction_px": np.array([d["bbox"][0] + d["bbox"][2] / 2.0,
                                                            d["bbox"][1] + d["bbox"][3] / 2.0])} for d in dets]
        else:
            with torch.no_grad():
                raw = self.grasp_entry.task.predict_image(self.grasp_model, rgb, depth_m, K, dets)
            self._sync()
            regions, per = check_grasp_output(raw, len(dets), shape, self.grasp_entry.name)
        t2 = time.perf_counter()
        times["grasp_model"] = 1000.0 * (t2 - t1)
        faces: list[np.ndarray | None] = [None] * len(entries)
        box_only = [i for i, (e, o) in enumerate(zip(entries, per)) if "region" not in o and "segmentation" not in e]
        if self.route == "ransac" and regions is not None and box_only:
            for i, f in zip(box_only, assign_box_faces(regions, depth_m, [entries[i]["bbox"] for i in box_only],
                                                       self.config.depth_step_m)):
                faces[i] = f
        found = [self._pose(e, o, regions, depth_m, K, rng, f) for e, o, f in zip(entries, per, faces)]
        t3 = time.perf_counter()
        times["grasp_pose"] = 1000.0 * (t3 - t2)
        have = [i for i, f in enumerate(found) if f[0] is not None]
        ranked = self.rank([found[i][0] for i in have], np.array([entries[i]["score"] for i in have]),
                           np.array([per[i].get("occlusion_degree", 1.0) for i in have]), T_world_cam)
        place = {have[int(j)]: k for k, j in enumerate(ranked)}
        t4 = time.perf_counter()
        times["order"] = 1000.0 * (t4 - t3)
        results = []
        for i, (e, o, (pose, centre, _)) in enumerate(zip(entries, per, found)):
            r = dict(e)
            if "keypoints" in o:
                s = o.get("keypoint_scores")
                vis = [2 if s is None or s[j] >= 0.5 else 1 for j in range(4)]
                r["keypoints"] = [x for j in range(4) for x in (*_r(o["keypoints"][j], 3), vis[j])]
            if centre is None and "keypoints" in o:
                centre = labels.diagonal_intersection(o["keypoints"])
            if centre is not None:
                r["sorting_position_px"] = _r(centre, 3)
            if pose is not None:
                r["grasp"] = {"point_px": _r(pose.point_px, 3), "normal_cam": _r(pose.normal_cam, 6),
                              "point_cam": _r(pose.position_cam, 6)}
            if "occlusion_degree" in o:
                r["occlusion_degree"] = round(o["occlusion_degree"], 6)
            if i in place:
                r["order"] = place[i]
            results.append(r)
        if regions is None and (self.route == "ransac" or any("region" in o for o in per)):
            regions = compose_regions(per, shape)
        times["total"] = 1000.0 * (time.perf_counter() - t_start)
        return ImageOutput(results, regions, [f[0] for f in found], [f[2] for f in found], times)

    # ------------------------------------------------------------------------ a dataset --

    def run_dataset(self, root: str | Path, split: str | None = None, *, seed: int = 0, warmup: int = 1,
                    progress: Callable = lambda it, total: it) -> DatasetOutput:
        """Every image of ``root`` (or of one split), in the dataset's order. Image ids are the COCO export's
        (1-based positions in the whole dataset's scene order). ``warmup`` untimed passes over the first
        image come first (their outputs are dropped); RANSAC draws from (seed, image id)."""
        if warmup < 0:
            raise ConfigError("must be >= 0", field="--warmup")
        data = io.Dataset(root)
        ids = data.split(split) if split else data.scene_ids
        if not ids:
            raise ParcelDataError(f"no scene{' in split ' + repr(split) if split else ''}", file=str(root),
                                  field="splits")
        image_id = {sid: k + 1 for k, sid in enumerate(data.scene_ids)}
        for sid in ids:
            sc = data.scene(sid)
            where = str(io.scene_dir(data.root, sid) / "scene.json")
            if sc.files.depth is None:
                raise ParcelDataError("the pipeline needs depth (the grasp pose is fitted to it), and this scene "
                                      "has none", file=where, field="files.depth",
                                      hint="import the captures with their depth, or generate RGB-D data")
            if self.config.order != "vsmt" and sc.camera.T_world_cam is None:
                raise ParcelDataError(f"order {self.config.order!r} needs the camera's extrinsics", file=where,
                                      field="camera.T_world_cam", hint="use --order vsmt, which needs none")

        def load(sid: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
            sc = data.scene(sid)
            arr = data.arrays(sc, need=("rgb", "depth"))
            T = None if sc.camera.T_world_cam is None else np.asarray(sc.camera.T_world_cam)
            return arr.rgb, camera.depth_png_to_metres(arr.depth, sc.camera.depth_scale), np.asarray(sc.camera.K), T

        first = load(ids[0])
        for w in range(warmup):
            self.run_image(*first, np.random.default_rng([seed, image_id[ids[0]], 1, w]), image_id[ids[0]])
        results: list[dict[str, Any]] = []
        regions: dict[int, np.ndarray] | None = {}
        rows: list[dict[str, Any]] = []
        counts = {"images": len(ids), "detections": 0, "with_grasp": 0}
        for sid in progress(ids, len(ids)):
            iid = image_id[sid]
            out = self.run_image(*load(sid), np.random.default_rng([seed, iid]), iid)
            results.extend(out.results)
            if regions is not None:
                if out.regions is None:
                    regions = None
                else:
                    regions[iid] = out.regions
            counts["detections"] += len(out.results)
            counts["with_grasp"] += sum(p is not None for p in out.poses)
            for route in out.routes:
                counts[f"route_{route}"] = counts.get(f"route_{route}", 0) + 1
            rows.append({"image_id": iid, "detections": len(out.results),
                         **{f"{k}_ms": round(v, 4) for k, v in out.times_ms.items()}})
        h, w = first[0].shape[:2]
        return DatasetOutput(results, regions, self.latency_record(rows, warmup=warmup, input_size=(h, w)), counts)

    def latency_record(self, rows: list[dict[str, Any]], *, warmup: int, input_size: tuple[int, ...]) -> dict[str, Any]:
        """The latency record of per-image rows (``<stage>_ms`` and ``total_ms``): the whole image's summary
        at the top (``evaluate --latency`` reads it), each stage's under ``stages``, the rows under ``per_image``."""
        threads = int(torch.get_num_threads())

        def summary(key: str) -> dict[str, Any]:
            return latency_mod.summarise_times(np.array([r[key] for r in rows]) / 1000.0, warmup=warmup,
                                               threads=threads, device=str(self.device),
                                               input_size=input_size).to_dict()

        return {**summary("total_ms"), "stages": {s: summary(f"{s}_ms") for s in STAGES}, "per_image": rows,
                "pipeline": {k: v for k, v in self.describe().items() if k != "config"}}
