"""The reproduction report's tables, declared as data (``parceldata report``, issue 15).

Each :class:`TableSpec` names one of the seeds' tables (its values are in ``paper_values.yaml``, read
by :func:`paper_tables`), the rows we rebuild and how (:class:`Row`: a :class:`Train`\\ ed model, a
pick test (:class:`Pick`), or a freshly built network for timings and parameter counts), the
columns (:class:`Col`: the paper's header beside our metric), the paper's claims (:class:`Claim`:
one row against another on one column) and the plots. ``parceldata.eval.report`` turns a spec into
jobs, runs them (cached), and writes the table with a verdict per claim.

**A new model plugs in** by being registered: a row whose ``Train.model`` is not in
``models.registry.list_models()`` is reported "not rebuilt: model X not available", and one whose
``Train.config`` names a field the model's config class lacks says so; nothing else has to change.
The rows of the grasp-region models below (vsmt_kpnet, msst, parcelnet, gqcnn_suction) use the config
fields of those models as they were being written; check them when the models are merged.

**Profiles** (:data:`PLANS`): the data, epochs and pick-test rounds of ``smoke`` / ``quick`` /
``paper``; the models' own widths and input sizes are their registry profiles. :data:`FLOORS` are
the floors a model must reach on held-out generated data before its claims get a verdict.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any

from parceldata.eval.verdict import Floor

PAPER_VALUES = Path(__file__).with_name("paper_values.yaml")
MEAN_ROW = "mean over objects"


# ------------------------------------------------------------------------------- the spec ------

@dataclass(frozen=True)
class Train:
    """A model trained on the profile's base dataset (train split; val for model selection)."""

    model: str
    config: dict[str, Any] = field(default_factory=dict, hash=False)  # model config fields over the profile's
    train: dict[str, Any] = field(default_factory=dict, hash=False)  # TrainConfig fields over the profile's
    prune: float | None = None  # prune the trained run at this ratio (parceldata prune), then fine-tune it

    def base(self) -> Train:
        """The unpruned run behind this one (whose floor counts)."""
        return replace(self, prune=None)


@dataclass(frozen=True)
class Pick:
    """A closed-loop pick test (``parceldata pick-test``) on the profile's pick scenes."""

    policy: str  # oracle | heuristic | random | model
    order: str | None = None  # rsdnn | vsmt | vsmf (None: the policy's default)
    k: tuple[float, float, float] = (2.0, 1.0, 1.0)
    # policy "model": the perception pipeline's (detector, grasp) trainings of the same seed; a grasp of
    # None is the box-centre rule (eval.pipeline.BOX_CENTRE)
    pipeline: tuple[Train, Train | None] | None = None
    conditions: str | None = None  # the pick scenes' lighting etc.: a CONDITIONS id over the pick preset


@dataclass(frozen=True)
class Row:
    id: str
    paper: str | tuple[str, str] | None = None  # the paper's row label, or (row, column) of one pinned cell
    label: str | None = None  # shown (default: the paper's row label, else the id)
    train: Train | None = None
    untrained: bool = False  # timings / parameter counts of a freshly built network (no training)
    eval_on: str = "base"  # the dataset scored: "base" (its test split) or a CONDITIONS id
    pick: Pick | None = None
    metrics: dict[str, str] = field(default_factory=dict, hash=False)  # column id -> our metric for this row
    quick: bool = True  # part of the quick profile (False: left out there to fit its 2-hour budget)
    why_not: str | None = None  # cannot be rebuilt here at all (the reason is shown)
    x: float | None = None  # abscissa of the table's curve plot


@dataclass(frozen=True)
class Col:
    id: str
    paper: str | None  # the paper's header (None: ours only, or the rows pin their cells)
    metric: str | None  # our metric (None: a paper-only column)
    label: str  # our header
    scale: float = 1.0  # ours x scale, in the displayed units
    relation: int = 1  # +1: our metric rises with the paper's quantity; -1: it falls (accuracy vs error)
    kind: str = "metric"  # metric | timing | count
    device: str | None = None  # a timing column of this device only (cpu | cuda)
    relative_to: str | None = None  # show 100 * (1 - value / value of this row): a reduction in %
    digits: int = 2


@dataclass(frozen=True)
class Claim:
    text: str
    a: str  # row id
    b: str  # row id
    col: str  # column id
    sign: int | None = None  # the paper's sign of value(a) - value(b) when it states it in words only


@dataclass(frozen=True)
class TableSpec:
    id: str  # e.g. "000-T3": the seed and the table
    seed: str  # "000" .. "004"
    paper_table: str  # the key in paper_values.yaml
    title: str
    rows: tuple[Row, ...]
    cols: tuple[Col, ...]
    claims: tuple[Claim, ...] = ()
    plots: tuple[str, ...] = ()  # pr | loss | bars:<col> | curve:<col> | pick
    notes: tuple[str, ...] = ()  # what is not comparable and the choices made
    x_label: str = ""  # the rows' abscissa (Row.x) in curve plots

    def row(self, rid: str) -> Row:
        for r in self.rows:
            if r.id == rid:
                return r
        raise KeyError(f"table {self.id} has no row {rid!r}")

    def col(self, cid: str) -> Col:
        for c in self.cols:
            if c.id == cid:
                return c
        raise KeyError(f"table {self.id} has no column {cid!r}")

    @property
    def models(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(r.train.model for r in self.rows if r.train is not None))


# --------------------------------------------------------------------------------- floors ------

FLOORS: dict[str, Floor] = {
    # issue 15: "detection AP50 >= 0.3 and region MIoU >= 0.5" on held-out generated data (the base
    # dataset's test split). The keypoint and suction floors are this module's: half the parcels'
    # sorting positions on their complete face (vsmt_kpnet's "accuracy", seed 000 Table 5), and the
    # top-scored suction candidate succeeding on half the parcels (gqcnn_suction's "grasp_rate").
    "detection": Floor("AP50", 0.3),
    "regions": Floor("MIoU", 0.5),
    "keypoints": Floor("task.accuracy", 0.5),
    "suction": Floor("task.grasp_rate", 0.5),
}


# ------------------------------------------------------------------------------ profiles -------

CONDITIONS: dict[str, tuple[str, dict[str, Any], str]] = {
    # id -> (generator preset, overrides, label): seed 003 Table 4.1's suites (synth/presets); the
    # occlusion and camera suites at the 450 lm of the paper's columns.
    "dim": ("dim", {}, "450 lm"),
    "bright": ("bright", {}, "1600 lm"),
    "occlusion50_dim": ("occlusion50", {"lighting.level": "dim", "lighting.lumens": [450.0, 450.0]},
                        "50 % occlusion, 450 lm"),
    "tilt45_dim": ("tilt45", {"lighting.level": "dim", "lighting.lumens": [450.0, 450.0]},
                   "45° camera, 450 lm"),
}


@dataclass(frozen=True)
class Plan:
    """What a report profile generates and trains (the models' sizes are their registry profiles)."""

    name: str
    base_preset: str  # generator preset of the base dataset (train / val / test)
    base_overrides: dict[str, Any] = field(hash=False)  # generator keys over the preset, also applied to conditions
    scenes: int = 10
    condition_scenes: int = 4  # test-only scenes per condition suite
    data_seed: int = 0
    # per model, or per "model (field=value, ...)" of a row's Train.config (checked first); absent: the
    # model profile's
    epochs: dict[str, int] = field(default_factory=dict, hash=False)
    default_epochs: int | None = None  # models absent from ``epochs`` (None: the model profile's)
    finetune_epochs: int = 1  # after pruning
    pick_rounds: int = 1
    pick_preset: str = "tiny"
    pick_parcels: tuple[int, int] = (6, 6)
    latency_warmup: int = 1
    latency_runs: int = 3
    floors: bool = False  # a model below its floor gets no verdict
    budget: str = ""  # the profile's time budget, as the issue states it

    def epochs_for(self, t: Train) -> int | None:
        """The epochs of training ``t`` (see ``epochs``)."""
        cfg = ", ".join(f"{k}={v}" for k, v in t.config.items())
        return self.epochs.get(f"{t.model} ({cfg})", self.epochs.get(t.model, self.default_epochs))


PLANS: dict[str, Plan] = {
    "smoke": Plan(
        name="smoke", base_preset="tiny",
        base_overrides={"image.width": 96, "image.height": 72, "parcels.count": [3, 4], "pick.enabled": False},
        scenes=10, condition_scenes=2, data_seed=0, default_epochs=1, finetune_epochs=1,
        pick_rounds=1, pick_preset="tiny", pick_parcels=(6, 6), latency_warmup=1, latency_runs=2, floors=False,
        budget="every table's machinery with tiny models, <= 10 min on 2 cores"),
    "quick": Plan(
        # The data of the measured quick runs (docs/models.md: yolov3_slim test AP50 0.365 after 12
        # epochs, odmf 0.355 after 10, on 1000 tiny-preset scenes at 256x192).
        name="quick", base_preset="tiny",
        base_overrides={"image.width": 256, "image.height": 192, "pick.enabled": False},
        scenes=1000, condition_scenes=100, data_seed=12,
        # Epochs sized to the 2-hour budget from the training rates measured on this data (docs/report.md,
        # "Profiles"): yolov3_slim's lambda_d runs as measured (12 epochs, AP50 0.35); the other detectors
        # far shorter than their floors need (SSD-R50: 2.4-2.8 images/s on one core, 67 min for 12 epochs); the crop and
        # region models see 800 training scenes, 4-5x the sets their quick profiles were measured on.
        epochs={"yolov3_slim": 12, "yolov3_slim (sparsity=none, fusion=False)": 5, "imp_yolov3": 5, "odmf": 3,
                "ssd_r50": 2, "maskrcnn_rgbd": 8, "vsmt_kpnet": 3, "msst": 1, "parcelnet": 1, "gqcnn_suction": 1},
        finetune_epochs=1, pick_rounds=10, pick_preset="tiny", pick_parcels=(6, 8),
        latency_warmup=2, latency_runs=10, floors=True,
        budget="the whole report in <= 2 hours on 2 cores with --seeds 2 (variants marked quick=False left out)"),
    "paper": Plan(
        # Seed 000: 2140 / 400 / 400 images of 640x480 (Kinect V2); the models' paper profiles.
        name="paper", base_preset="default", base_overrides={"pick.enabled": False},
        scenes=3000, condition_scenes=200, data_seed=0, finetune_epochs=10,
        pick_rounds=50, pick_preset="default", pick_parcels=(6, 8), latency_warmup=10, latency_runs=100,
        floors=True, budget="the papers' sizes and schedules on one GPU"),
}


# ---------------------------------------------------------------------------------- tables -----

_PCT = dict(scale=100.0, digits=2)
_LAT = dict(metric="latency_s", kind="timing", digits=4)
_YOLO = Train("yolov3_slim")  # sparsity "cosine": the dynamic lambda_d of seed 000 eq. 2
_NOT_HERE = "not implemented here (another group's published method)"
_SYNTH = "Our data are generated scenes (synth/), the paper's are real captures: absolute values are not comparable."
_SCRATCH = ("Our models train from scratch at the profile's width and input size; the paper's start from "
            "ImageNet-pretrained backbones at full size.")
_CPU = ("Timings are batch-1 latencies on this machine's CPU (torch threads as recorded); the paper's are on a "
        "GPU (GTX 1080 Ti) unless it says CPU. Only their directions are compared.")


def _fixed(lam: float) -> Train:
    return Train("yolov3_slim", config={"sparsity": "fixed", "lambda_fixed": lam})


def _odmf(ssh: bool, mag: bool, depth_head: bool) -> Train:
    return Train("odmf", config={"ssh": ssh, "mag": mag, "depth_head": depth_head})


def _kp(structure: str) -> Train:
    return Train("vsmt_kpnet", config={"structure": structure})


def _msst(fft: bool, depth: bool) -> Train:
    return Train("msst", config={"fft_aux": fft, "depth_aux": depth})


def _pn(backbone: str, cbam: bool = False) -> Train:
    return Train("parcelnet", config={"backbone": backbone, "cbam": cbam})


# The perception pipelines in the pick test (pick-test --model), trained on the base dataset:
# seed 000's system (the 40 %-pruned YOLOv3 and the E2E multi-task sorting net, its order by detection
# score), and seed 003's (SSD and the box centre, in 450 lm pick scenes).
_SYSTEM = Pick("model", "vsmt", pipeline=(replace(_YOLO, prune=0.4), _kp("e2e_multi")))
_SSD_GRASP = Pick("model", "vsmf", pipeline=(Train("ssd_r50"), None), conditions="dim")

_T3_ROWS = (Row("base", "YOLOv3 (Baseline)", train=_YOLO, x=0.0),) + tuple(
    Row(f"p{int(r * 100)}", f"YOLOv3 ({int(r * 100)}%Pruned)", train=replace(_YOLO, prune=r), x=r,
        quick=r >= 0.4)  # quick: the ratios of the claims (budget)
    for r in (0.1, 0.2, 0.4, 0.6, 0.8))

_T6_ORDERS = (("rsdnn", "RSDNN", "rsdnn", (2.0, 1.0, 1.0), True),
              ("vsmt", "VSMT", "vsmt", (2.0, 1.0, 1.0), True)) + tuple(
    (f"vsmf{a}{b}{c}", f"VS-MF (k_OD = {a}, k_NV = {b}, k_H = {c})", "vsmf", (float(a), float(b), float(c)),
     (a, b, c) in ((2, 1, 1), (1, 1, 1)))
    for a, b, c in ((1, 1, 1), (1, 1, 2), (1, 2, 1), (2, 1, 1), (2, 2, 1), (1, 2, 2), (2, 1, 2)))

TABLES: tuple[TableSpec, ...] = (
    TableSpec(
        "000-T3", "000", "Table 3", "Accuracy and speed under different pruning ratios (network slimming)",
        rows=_T3_ROWS,
        cols=(Col("map", "MAP(%)", "AP50", "AP50 (%)", **_PCT),
              Col("params", "Parameter Amount (MB)", "params", "parameters (M)", scale=1e-6, kind="count", digits=3),
              Col("pred", "Parameter Reduction (%)", "params", "parameter reduction (%)", kind="count",
                  relative_to="base", digits=1),
              Col("time", "Inference Time (s)", label="CPU latency (s)", **_LAT),
              Col("tred", "Time Reduction (%)", "latency_s", "time reduction (%)", kind="timing", relative_to="base",
                  digits=1)),
        claims=(Claim("Pruning 40 % of the channels removes parameters", "p40", "base", "params"),
                Claim("The 40 %-pruned network is faster than the unpruned one", "p40", "base", "time"),
                Claim("Pruning 40 % keeps more accuracy than pruning 60 %", "p40", "p60", "map"),
                Claim("Pruning 80 % loses more accuracy than pruning 60 %", "p60", "p80", "map")),
        plots=("curve:map", "pr", "loss"), x_label="pruning ratio",
        notes=("Baseline: our sparse-trained (lambda_d) network before pruning; the paper's baseline is the "
               "normally trained YOLOv3. Each pruned network is fine-tuned for the profile's fine-tune epochs.",
               "The paper's 'Parameter Amount (MB)' is read as millions of parameters.", _SYNTH, _SCRATCH, _CPU)),
    TableSpec(
        "000-T4", "000", "Table 4", "Dynamic against fixed sparsity weights",
        rows=tuple(Row(f"{tag}_{int(r * 100)}", f"{paper} / {int(r * 100)}%", train=replace(tr, prune=r),
                       quick=False)  # left out of quick: two more 12-epoch trainings (budget)
                   for tag, paper, tr in (("f05", "fixed 0.0005", _fixed(0.0005)), ("f1", "fixed 0.001", _fixed(0.001)),
                                          ("dyn", "λd (λs = 0.001, λf = 0.0005)", _YOLO))
                   for r in (0.2, 0.4)),
        cols=(Col("map", "MAP (%)", "AP50", "AP50 (%)", **_PCT),
              Col("time", "Inference Time (s)", label="CPU latency (s)", **_LAT)),
        claims=(Claim("lambda_d beats fixed 0.0005 at 40 % pruning", "dyn_40", "f05_40", "map"),
                Claim("lambda_d beats fixed 0.001 at 40 % pruning", "dyn_40", "f1_40", "map"),
                Claim("lambda_d beats fixed 0.0005 at 20 % pruning", "dyn_20", "f05_20", "map"),
                Claim("lambda_d beats fixed 0.001 at 20 % pruning", "dyn_20", "f1_20", "map")),
        plots=("bars:map",),
        notes=("The lambda_d rows are the runs of Table 3 (the same cached jobs).", _SYNTH, _SCRATCH, _CPU)),
    TableSpec(
        "000-T5", "000", "Table 5", "Structures of the sorting network (keypoints + pose)",
        rows=(Row("e2e_single", "end-to-end + single-task", train=_kp("e2e_single")),
              Row("cascaded_single", "cascaded + single-task", train=_kp("cascaded_single"), quick=False),
              Row("cascaded_multi", "cascaded + multi-task", train=_kp("cascaded_multi"), quick=False),
              Row("e2e_multi", "end-to-end + multi-task", train=_kp("e2e_multi"))),
        cols=(Col("acc", "Detection Accuracy (%)", "task.accuracy", "accuracy (%)", **_PCT),
              Col("cpu", "Inference Time in CPU (s)", label="CPU latency (s)", device="cpu", **_LAT),
              Col("gpu", "Inference Time in GPU (s)", label="GPU latency (s)", device="cuda", **_LAT)),
        claims=(Claim("The multi-task E2E net is more accurate than the single-task E2E net", "e2e_multi", "e2e_single",
                      "acc"),
                Claim("The cascaded multi-task net is (slightly) more accurate than the E2E one", "cascaded_multi",
                      "e2e_multi", "acc"),
                Claim("The E2E multi-task net is faster on a CPU than the cascaded single-task net", "e2e_multi",
                      "cascaded_single", "cpu")),
        plots=("loss",),
        notes=("Accuracy: the share of parcels whose predicted sorting position lies on the complete sorting face "
               "(vsmt_kpnet's validation metric), on ground-truth boxes.", _SYNTH, _SCRATCH, _CPU)),
    TableSpec(
        "000-T6", "000", "Table 6", "Comparison with other sorting solutions",
        rows=(Row("bbcnn", "BB-CNN-CRF [14]", why_not=_NOT_HERE), Row("affordancenet", "AffordanceNet [16]",
                                                                       why_not=_NOT_HERE),
              Row("fcgd", "FCGD [10]", why_not=_NOT_HERE),
              Row("frcnn", "Grasp detection using Faster RCNN [30]", why_not=_NOT_HERE),
              Row("ours", "Ours", train=_kp("e2e_multi"))),
        cols=(Col("time", "Inference Time (s)", label="CPU latency (s)", **_LAT),
              Col("acc", "Detection Accuracy (%)", "task.accuracy", "accuracy (%)", **_PCT)),
        notes=("Only our own row can be rebuilt, so no claim of this table is judged.", _SYNTH, _CPU)),
    TableSpec(
        "000-SR", "000", "Robot sorting", "The closed-loop pick test by policy and order",
        rows=(Row("system", "Ours (UR-5, suction cup, Kinect V2)", pick=_SYSTEM),) + tuple(
            Row(f"{pol}_{order}", label=f"{pol}, order {order}", pick=Pick(pol, order), quick=pol != "oracle" or
                order == "vsmf")
            for pol in ("oracle", "heuristic") for order in ("rsdnn", "vsmt", "vsmf")) + (
            Row("random", label="random (floor)", pick=Pick("random")),),
        cols=(Col("success", "Sorting success rate (%)", "sorting_success_pick", "success per pick (%)", **_PCT),
              Col("round", None, "sorting_success_round", "success per round (%)", **_PCT),
              Col("stab", None, "stability_map", "stability, IoU 0.7 (%)", **_PCT)),
        plots=("pick",),
        notes=("Simulated suction picking (eval/pick_test.py) on generated stacks of the profile's pick scenes, "
               "not a UR-5 in a laboratory.",
               "oracle: ground-truth labels and physics-checked picks (the ceiling); heuristic: RANSAC face of the "
               "highest visible parcel on perfect instance masks; random: the floor. Ours: the paper's system as the "
               "pick test's model policy (the 40 %-pruned yolov3_slim of Table 3 and the E2E multi-task "
               "vsmt_kpnet of Table 5, trained on the base dataset; order by detection score), seeing only the "
               "rendered RGB-D.")),
    TableSpec(
        "001-T2", "001", "Table 2", "OD-MF ablation: multi-modal information and self-attention",
        rows=(Row("base", "YOLOv5s (Baseline)", train=_odmf(False, False, False)),
              Row("mmi", "+ MMI", train=_odmf(False, True, True), quick=False),
              Row("sa", "+ Self-Attention", train=_odmf(True, False, False), quick=False),
              Row("full", "+ MMI and Self-Attention", train=_odmf(True, True, True))),
        cols=(Col("p", "Precision (%)", "precision", "precision (%)", **_PCT),
              Col("r", "Recall (%)", "recall", "recall (%)", **_PCT),
              Col("fps", "FPS", "fps", "FPS (CPU)", kind="timing", digits=1)),
        claims=(Claim("Multi-modal information raises precision", "mmi", "base", "p"),
                Claim("Self-attention raises recall", "sa", "base", "r"),
                Claim("MMI and self-attention together raise precision", "full", "base", "p"),
                Claim("MMI and self-attention together raise recall", "full", "base", "r"),
                Claim("The full OD-MF is slower than the baseline", "base", "full", "fps")),
        plots=("pr", "loss"),
        notes=("MMI = the depth MAG attention and the depth-estimation head (odmf: mag, depth_head); "
               "self-attention = the SSH context modules (odmf: ssh).",
               "Precision and recall at score >= 0.5 and IoU 0.5 (parceldata evaluate).", _SYNTH, _SCRATCH, _CPU)),
    TableSpec(
        "001-T3", "001", "Table 3", "OD-MF: depth normalization and the maximum gradient (MAG)",
        rows=(Row("sa", "YOLOv5s + Self-Attention", train=_odmf(True, False, False), quick=False),
              Row("norm", "+ normalization", why_not="odmf always normalises the depth (no switch to leave it out)"),
              Row("norm_mag", "+ normalization and MAG", train=_odmf(True, True, False), quick=False)),
        cols=(Col("r", "Recall (%)", "recall", "recall (%)", **_PCT),
              Col("fps", "FPS", "fps", "FPS (CPU)", kind="timing", digits=1)),
        claims=(Claim("Normalization and MAG raise recall", "norm_mag", "sa", "r"),),
        plots=("pr",),
        notes=("The MAG row uses the measured depth at inference (no depth head).", _SYNTH, _SCRATCH, _CPU)),
    TableSpec(
        "001-T4", "001", "Table 4", "MS-ST: FFT and depth supervision",
        rows=(Row("base", "MS-ST (Baseline)", train=_msst(False, False)),
              Row("fft", "+FFT", train=_msst(True, False), quick=False),
              Row("depth", "+Depth", train=_msst(False, True), quick=False),
              Row("both", "+FFT and Depth", train=_msst(True, True))),
        cols=(Col("pa_p", "PA of Pickable Region (%)", "PA_per_class.pickable", "PA pickable (%)", **_PCT),
              Col("pa_u", "PA of Unpickable Region (%)", "PA_per_class.unpickable", "PA unpickable (%)", **_PCT),
              Col("miou", "MIOU (%)", "MIoU", "MIoU (%)", **_PCT)),
        claims=(Claim("FFT supervision raises the PA of the pickable region", "fft", "base", "pa_p"),
                Claim("Depth supervision raises MIoU", "depth", "base", "miou"),
                Claim("FFT and depth together raise the PA of the pickable region", "both", "base", "pa_p"),
                Claim("FFT and depth together raise MIoU", "both", "base", "miou")),
        plots=("loss",),
        notes=("Regions on ground-truth boxes (parceldata evaluate --regions).", _SYNTH, _SCRATCH)),
    TableSpec(
        "001-T5", "001", "Table 5", "Sorting position and pose: MS-ST against VSMT and RSDNN",
        rows=(Row("rsdnn", "RSDNN", why_not=_NOT_HERE),
              Row("vsmt", "VSMT", train=_kp("e2e_multi")),
              Row("msst", "MS-ST", train=_msst(True, True),
                  metrics={"pos": "ransac_position_mae_mm", "pose": "ransac_pose_mae_deg"})),
        cols=(Col("pos", "MAE of Position", "position_mae_mm", "position MAE (mm)"),
              Col("pose", "MAE of Pose", "pose_mae_deg", "pose MAE (deg)")),
        claims=(Claim("MS-ST places the sorting position more accurately than VSMT", "msst", "vsmt", "pos"),
                Claim("MS-ST estimates the pose more accurately than VSMT", "msst", "vsmt", "pose")),
        notes=("The paper gives no units; ours are mm on the true face plane and degrees between normals. "
               "MS-ST: RANSAC plane of the predicted pickable region on the sensor depth (evaluate --ransac-grasp); "
               "VSMT: its keypoints.", _SYNTH, _SCRATCH)),
    TableSpec(
        "001-T6", "001", "Table 6", "Sorting-order strategies: stability and success (pick test)",
        rows=tuple(Row(rid, paper, pick=Pick("heuristic", order, k), quick=q)
                   for rid, paper, order, k, q in _T6_ORDERS),
        cols=(Col("map", "MAP", "stability_map", "stability, IoU 0.7 (%)", **_PCT),
              Col("success", "Sorting Success Rate", "sorting_success_pick", "success per pick (%)", **_PCT)),
        claims=(Claim("VS-MF (2, 1, 1) is more stable than RSDNN's order", "vsmf211", "rsdnn", "map"),
                Claim("VS-MF (2, 1, 1) is more stable than VSMT's order", "vsmf211", "vsmt", "map"),
                Claim("VS-MF (2, 1, 1) sorts more successfully than RSDNN's order", "vsmf211", "rsdnn", "success"),
                Claim("VS-MF (2, 1, 1) sorts more successfully than VSMT's order", "vsmf211", "vsmt", "success"),
                Claim("k_OD = 2 beats equal weights", "vsmf211", "vsmf111", "map")),
        plots=("bars:success",),
        notes=("Policy heuristic (RANSAC faces on perfect instance masks) with each order: it has no occlusion "
               "estimate (S_OD = 1 for every parcel), so k_OD cannot change its choices; the paper's MS-ST "
               "estimates the occlusion. The pipeline's pick test will replace it.",
               "Success per pick and stability (share of other parcels whose box IoU before/after >= 0.7) on "
               "simulated stacks of 6-8 parcels.", _SYNTH)),
    TableSpec(
        "002-DET", "002", "Detector comparison", "Localization: Imp-YOLOv3 against YOLOv3 (and others)",
        rows=(Row("imp", "Imp-YOLOv3", train=Train("imp_yolov3")),
              Row("yolo", "YOLOv3", train=Train("yolov3_slim", config={"sparsity": "none", "fusion": False})),
              Row("rcnn", "RCNN", why_not=_NOT_HERE), Row("retina", "RetinaNet", why_not=_NOT_HERE)),
        cols=(Col("f1", "F1 (%)", "F1", "F1 (%)", **_PCT),
              Col("acc", "Accuracy (%)", "precision", "precision (%)", **_PCT),
              Col("auc", "AUC", "ROC_AUC", "ROC AUC", digits=3)),
        claims=(Claim("Imp-YOLOv3 has a higher F1 than YOLOv3", "imp", "yolo", "f1", sign=1),
                Claim("Imp-YOLOv3 is more accurate than YOLOv3", "imp", "yolo", "acc", sign=1),
                Claim("Imp-YOLOv3 has a larger ROC AUC than YOLOv3", "imp", "yolo", "auc")),
        plots=("pr", "loss"),
        notes=("The paper states only Imp-YOLOv3's and RetinaNet's F1 and accuracy (YOLOv3 'lower'); its AUC is the "
               "largest over four datasets, ours over every detection of one test split.",
               "'Accuracy' is read as precision at score >= 0.5; YOLOv3 is yolov3_slim without fusion or sparsity.",
               _SYNTH, _SCRATCH)),
    TableSpec(
        "002-MRCNN", "002", "Mask R-CNN", "Mask R-CNN with fused depth features",
        rows=(Row("mrcnn", "Mask R-CNN with fused features", train=Train("maskrcnn_rgbd"), quick=False),),
        cols=(Col("map", "MAP", "AP50", "box AP50", digits=3),
              Col("segm", None, "segm_AP50", "mask AP50", digits=3),
              Col("acc", "Accuracy", "precision", "precision", digits=3)),
        plots=("pr", "loss"),
        notes=("The paper gives bounds only (> 0.90), so there is no claim to judge.", _SYNTH, _SCRATCH)),
    TableSpec(
        "002-GQ", "002", "GQ-CNN", "Suction grasps by sampling evaluation (GQ-CNN)",
        rows=(Row("gq", "SE-based GQ-CNN", train=Train("gqcnn_suction")),
              Row("centre", label="box-centre candidate (ours: a fixed-rule baseline)", train=Train("gqcnn_suction"),
                  metrics={"rate": "task.centre_grasp_rate"})),
        cols=(Col("rate", "Grasping accuracy (%)", "task.grasp_rate", "grasp rate (%)", **_PCT),),
        claims=(Claim("Sampling evaluation beats a fixed grasp rule", "gq", "centre", "rate", sign=1),),
        notes=("The paper compares against PnP, PGO and DLT pose generators (not implemented here); our baseline "
               "is the box-centre candidate of the same parcels, labelled by the pick test's gripper.", _SYNTH)),
    TableSpec(
        "003-T4.1", "003", "Table 4.1", "SSD (ResNet-50) under lighting, occlusion and camera-pose conditions",
        # Left out of quick: SSD-R50 trains at ~1.7 images/s on one core (docs/report.md, "Profiles"), so
        # the epochs its detection floor needs do not fit the 2-hour budget beside the other tables.
        rows=(Row("base", label="training conditions (ours: default lighting, camera 0-25°)", train=Train("ssd_r50"),
                  quick=False),
              Row("dim", (MEAN_ROW, "450 lm bulb (%)"), "450 lm", train=Train("ssd_r50"), eval_on="dim", quick=False),
              Row("bright", (MEAN_ROW, "1600 lm bulb (%)"), "1600 lm", train=Train("ssd_r50"), eval_on="bright",
                  quick=False),
              Row("occ", (MEAN_ROW, "50% occlusion (450 lm) (%)"), "50 % occlusion (450 lm)", train=Train("ssd_r50"),
                  eval_on="occlusion50_dim", quick=False),
              Row("tilt", (MEAN_ROW, "45° pose (450 lm) (%)"), "45° pose (450 lm)", train=Train("ssd_r50"),
                  eval_on="tilt45_dim", quick=False),
              Row("grasps", (MEAN_ROW, "Successful grasps (450 lm)"), "successful grasps (450 lm)", pick=_SSD_GRASP,
                  metrics={"ap": "sorting_success_pick"}, quick=False)),
        cols=(Col("ap", None, "AP50", "AP50 (%)", **_PCT),),
        claims=(Claim("Detection is better under 1600 lm than under 450 lm", "bright", "dim", "ap"),
                Claim("50 % occlusion lowers detection", "dim", "occ", "ap"),
                Claim("A 45° camera lowers detection", "dim", "tilt", "ap")),
        plots=("bars:ap", "pr", "loss"),
        notes=("Paper: the mean over its 13 household objects of the per-object detection precision; ours: AP50 "
               "over parcels of the condition suites (synth/presets dim, bright, occlusion50, tilt45; occlusion and "
               "camera at 450 lm), each a test-only generated set.",
               "Our SSD trains on the base dataset (default lighting 800-1200 lm, camera tilt 0-25°) and meets the "
               "conditions at test time only.",
               "Successful grasps: the paper's is the mean over objects of the share of three tries that held "
               "(a fraction: 0.78 = 78 %); ours is the pick test's success per pick (%) with the SSD run and the "
               "box-centre grasp (the thesis's rule) on 450 lm pick scenes, the parcel under the grasp counted.",
               _SCRATCH)),
    TableSpec(
        "003-T4.2", "003", "Table 4.2", "SSD speed against input size",
        rows=tuple(Row(f"s{s}", f"{s} x {s}", train=Train("ssd_r50", config={"input_size": s}), untrained=True,
                       x=float(s)) for s in (300, 400, 500)),
        cols=(Col("fps", "Developed network speed (fps)", "fps", "FPS (CPU)", kind="timing", digits=1),
              Col("orig", "Original SSD speed (fps)", None, "", kind="timing", digits=1)),
        claims=(Claim("A 400 px input runs faster than a 500 px one", "s400", "s500", "fps"),),
        plots=("curve:fps",), x_label="input size (px)",
        notes=("Timed on freshly built networks of the profile's widths: their dense network (backbone and heads, "
               "what export-model writes) at each input size, without box decoding and NMS, whose cost depends on "
               "the trained scores.", _CPU)),
    TableSpec(
        "004-T1", "004", "Table 1", "ParcelNet backbones: parameter counts",
        rows=tuple(Row(b, f"ParcelNet({b.upper()})", train=_pn(b), untrained=True) for b in ("d169", "d121", "r101",
                                                                                               "r50")),
        cols=(Col("params", "Parameter amount", "params_paper", "parameters (paper config)", kind="count",
                  digits=0),),
        claims=(Claim("ParcelNet(D121) has fewer parameters than ParcelNet(R50)", "d121", "r50", "params"),
                Claim("ParcelNet(D169) has fewer parameters than ParcelNet(R101)", "d169", "r101", "params")),
        notes=("Counted on the paper profile's configuration (full width, the paper's input), so they are "
               "comparable with the paper's counts.",)),
    TableSpec(
        "004-T2", "004", "Table 2", "ParcelNet backbones: TOP1 precision",
        rows=tuple(Row(b, f"ParcelNet({b.upper()})", train=_pn(b), quick=b in ("d169", "r50"))
                   for b in ("d169", "d121", "r101", "r50")),
        cols=(Col("top1", "Top1 (%)", "TOP1", "TOP1 (%)", **_PCT),),
        claims=(Claim("D169 beats R101", "d169", "r101", "top1"), Claim("R101 beats D121", "r101", "d121", "top1"),
                Claim("D121 beats R50", "d121", "r50", "top1"), Claim("D169 beats R50", "d169", "r50", "top1")),
        plots=("loss",),
        notes=("TOP1 as parceldata evaluate --regions scores it (largest predicted graspable region's centre).",
               _SYNTH, _SCRATCH)),
    TableSpec(
        "004-T3", "004", "Table 3", "ParcelNet: parameters with and without CBAM",
        rows=(Row("cbam", "ParcelNet(D169)+CBAM", train=_pn("d169", True), untrained=True),
              Row("plain", "ParcelNet(D169)", train=_pn("d169"), untrained=True)),
        cols=(Col("params", "Parameter amount", "params_paper", "parameters (paper config)", kind="count", digits=0),),
        claims=(Claim("CBAM adds parameters", "cbam", "plain", "params"),),
        notes=("Counted on the paper profile's configuration.",)),
    TableSpec(
        "004-T4", "004", "Table 4", "ParcelNet: TOP1 with and without CBAM",
        rows=(Row("cbam", "ParcelNet(D169)+CBAM", train=_pn("d169", True), quick=False),
              Row("plain", "ParcelNet(D169)", train=_pn("d169"))),
        cols=(Col("top1", "Top1 (%)", "TOP1", "TOP1 (%)", **_PCT),),
        claims=(Claim("CBAM raises TOP1", "cbam", "plain", "top1"),),
        plots=("loss",),
        notes=(_SYNTH, _SCRATCH)),
)

TABLE_IDS: tuple[str, ...] = tuple(t.id for t in TABLES)
DEMO_TABLES: tuple[str, ...] = ("003-T4.1", "003-T4.2")  # make demo's and the test's 2-table smoke report


def get_table(tid: str) -> TableSpec:
    for t in TABLES:
        if t.id == tid:
            return t
    raise KeyError(tid)


# ---------------------------------------------------------------------------- paper values -----

@dataclass(frozen=True)
class PaperCell:
    value: float | None  # the number, or the mean of "a ± b"
    std: float | None = None  # b of "a ± b"
    text: str = ""  # as printed (bounds such as "> 0.90" have no value)


@dataclass(frozen=True)
class PaperTable:
    seed: str
    name: str
    caption: str
    header: tuple[str, ...]
    rows: dict[str, dict[str, PaperCell]] = field(hash=False)
    deltas: dict[str, dict[str, float]] = field(default_factory=dict, hash=False)
    source: str = ""

    def cell(self, row: str, col: str) -> PaperCell | None:
        return self.rows.get(row, {}).get(col)


_PM = re.compile(r"^\s*([-+]?[0-9.]+)\s*±\s*([0-9.]+)\s*$")


def _cell(v: Any) -> PaperCell:
    if v is None:
        return PaperCell(None, None, "")
    if isinstance(v, bool):
        raise ValueError(f"a paper cell cannot be a boolean: {v!r}")
    if isinstance(v, (int, float)):
        return PaperCell(float(v), None, f"{v:g}" if isinstance(v, float) else str(v))
    s = str(v)
    m = _PM.match(s)
    if m:
        return PaperCell(float(m.group(1)), float(m.group(2)), s)
    frac = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", s)
    if frac and int(frac.group(2)) > 0:  # "2/3" successful grasps
        return PaperCell(int(frac.group(1)) / int(frac.group(2)), None, s)
    return PaperCell(None, None, s)


@cache
def paper_tables(path: str | None = None) -> dict[tuple[str, str], PaperTable]:
    """(seed, table name) -> the transcribed table of ``paper_values.yaml``, with a derived row
    ``"mean over objects"`` (the mean of each numeric column) for seed 003's per-object Table 4.1."""
    import yaml

    from parceldata.errors import FormatError

    p = Path(path) if path else PAPER_VALUES
    data = yaml.safe_load(p.read_text(encoding="utf-8"))
    out: dict[tuple[str, str], PaperTable] = {}
    for seed, paper in data.items():
        for name, t in paper["tables"].items():
            header = tuple(str(h) for h in t["header"])
            key = int(t.get("key", 1))
            rows: dict[str, dict[str, PaperCell]] = {}
            for k, r in enumerate(t["rows"]):
                if len(r) != len(header):
                    raise FormatError(f"row {k} has {len(r)} cells for {len(header)} columns", file=p,
                                      field=f"{seed}.tables.{name}.rows[{k}]")
                label = " / ".join(str(x) for x in r[:key])
                rows[label] = {h: _cell(v) for h, v in zip(header[key:], r[key:])}
            if seed == "003" and name == "Table 4.1":
                mean_row = {}
                for h in header[key:]:
                    vals = [rows[lab][h].value for lab in rows]
                    if vals and all(v is not None for v in vals):
                        m = sum(vals) / len(vals)
                        mean_row[h] = PaperCell(m, None, f"{m:.2f}")
                rows[MEAN_ROW] = mean_row
            out[(str(seed), str(name))] = PaperTable(str(seed), str(name), t.get("caption", ""), header, rows,
                                                     {str(a): dict(b) for a, b in (t.get("deltas") or {}).items()},
                                                     t.get("source", ""))
    return out


def paper_titles() -> dict[str, str]:
    import yaml

    return {str(k): v["paper"] for k, v in yaml.safe_load(PAPER_VALUES.read_text(encoding="utf-8")).items()}
