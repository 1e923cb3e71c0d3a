"""Every check of the format and of label consistency (``parceldata validate``).

``validate_dataset`` returns a report listing every problem with its scene and field instead of
stopping at the first one. Absent (null) fields are skipped and counted, so that imported data
without depth validates and the report says what was not checked.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from parceldata import camera, io, labels, masks
from parceldata.errors import ParcelDataError
from parceldata.schema import (
    CATEGORIES,
    REGION_BACKGROUND,
    REGION_PICKABLE,
    REGION_UNPICKABLE,
    Manifest,
    Parcel,
    Scene,
)

POINT_CAM_TOL_M = 0.002  # grasp point_cam vs back-projected clean depth (issue 3: within 2 mm)
RATIO_TOL = 1e-6
SORTING_POSITION_TOL_PX = 1.0  # sorting_position_px vs the crossing of the keypoints' diagonals


@dataclass(frozen=True)
class Problem:
    scene: str  # scene id, or "dataset"
    field: str
    message: str

    def __str__(self) -> str:
        return f"{self.scene}: {self.field}: {self.message}"


@dataclass
class Report:
    problems: list[Problem] = field(default_factory=list)
    skipped: Counter = field(default_factory=Counter)  # absent field -> how many times not checked
    scenes_checked: int = 0
    parcels_checked: int = 0
    not_a_dataset: ParcelDataError | None = None  # the folder holds no dataset at all

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, scene: str, fld: str, message: str) -> None:
        self.problems.append(Problem(scene, fld, message))


def validate_dataset(root: str | Path, *, progress: Callable | None = None) -> Report:
    """Check a dataset folder; never raises for problems in the data, only lists them."""
    root = Path(root)
    report = Report()
    try:
        manifest = io.read_manifest(root)
    except io.NotADatasetError as e:
        report.not_a_dataset = e  # the CLI prints the one message every command uses
        report.add("dataset", "dataset.json", e.reason)
        return report
    except ParcelDataError as e:
        report.add("dataset", e.field or "dataset.json", e.reason if e.field else str(e))
        return report
    listed = _check_manifest(root, manifest, report)
    items = progress(listed, desc="validate", unit="scene") if progress else listed
    per_cat: Counter = Counter()
    n_parcels = 0
    for sid, split in items:
        try:
            scene = io.load_scene_record(root, sid)
        except ParcelDataError as e:
            report.add(sid, e.field or "scene.json", e.reason)
            continue
        if scene.split != split:
            report.add(sid, "scene.split", f"is {scene.split!r} but dataset.json lists the scene under {split!r}")
        try:
            arrays = io.load_scene_arrays(root, scene)
        except ParcelDataError as e:
            report.add(sid, e.field or "files", f"{e.file}: {e.reason}" if e.file else e.reason)
            continue
        _check_scene(root, scene, arrays, report)
        report.scenes_checked += 1
        n_parcels += len(scene.parcels)
        per_cat.update(p.category for p in scene.parcels)
    if report.scenes_checked == len(listed):
        if manifest.counts.parcels != n_parcels:
            report.add("dataset", "counts.parcels", f"says {manifest.counts.parcels}, the scenes hold {n_parcels}")
        for cat in sorted(set(per_cat) | set(manifest.counts.per_category)):
            if manifest.counts.per_category.get(cat, 0) != per_cat.get(cat, 0):
                report.add("dataset", f"counts.per_category.{cat}",
                           f"says {manifest.counts.per_category.get(cat, 0)}, the scenes hold {per_cat.get(cat, 0)}")
    return report


def _check_manifest(root: Path, m: Manifest, report: Report) -> list[tuple[str, str]]:
    names = [c.name for c in m.categories]
    if tuple(names) != CATEGORIES or [c.id for c in m.categories] != list(range(1, len(CATEGORIES) + 1)):
        report.add("dataset", "categories", f"must be {list(CATEGORIES)} with ids 1..{len(CATEGORIES)}, got {names}")
    try:
        expect_hash = io.config_hash(m.source.config)
    except ValueError as e:  # a NaN or infinity in the config
        report.add("dataset", "source.config", f"cannot be hashed: {e}")
    else:
        if m.source.config_hash != expect_hash:
            report.add("dataset", "source.config_hash", f"is {m.source.config_hash!r:.30}, but the SHA-256 of "
                                                        f"source.config is {expect_hash!r:.30}")
    seen: dict[str, str] = {}
    listed: list[tuple[str, str]] = []
    for split, ids in sorted(m.splits.items()):
        for sid in ids:
            if sid in seen:
                report.add(sid, f"splits.{split}", f"scene is also in split {seen[sid]!r}: splits must be disjoint")
                continue
            seen[sid] = split
            try:
                io.check_scene_id(sid)
            except ParcelDataError as e:
                report.add("dataset", f"splits.{split}", e.reason)
                continue
            listed.append((sid, split))
    on_disk = set(io.finished_scene_ids(root))
    for sid in sorted(set(seen) - on_disk):
        report.add(sid, "scenes/", "listed in dataset.json but the scene folder or its scene.json is missing")
    for sid in sorted(on_disk - set(seen)):
        report.add(sid, "splits", "scene folder exists but dataset.json lists it in no split")
    if m.counts.scenes != len(seen):
        report.add("dataset", "counts.scenes", f"says {m.counts.scenes}, the splits list {len(seen)}")
    return [(s, sp) for s, sp in listed if s in on_disk]


def _count_absent(obj: object, report: Report, prefix: str = "") -> None:
    """Count every null field of a scene record, by dotted name (parcel fields without the
    ``parcels[i].`` prefix), so that ``validate`` lists each one it could not check."""
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        if value is None:
            report.skipped[name] += 1
        elif dataclasses.is_dataclass(value):
            _count_absent(value, report, f"{name}.")
        elif f.name == "parcels":
            for parcel in value:
                _count_absent(parcel, report, "")


def _check_scene(root: Path, scene: Scene, a: io.SceneArrays, report: Report) -> None:
    sid = scene.scene_id
    _count_absent(scene, report)
    h, w = scene.camera.height, scene.camera.width
    sdir = io.scene_dir(root, sid)
    for name in ("depth", "depth_clean"):
        arr = getattr(a, name)
        if arr is None:  # absent fields are counted by _count_absent
            continue
        try:
            io.check_depth_units(arr, path=sdir / getattr(scene.files, name), field=f"files.{name}")
        except ParcelDataError as e:
            report.add(sid, f"files.{name}", e.reason)
    regions_vals = set(np.unique(a.regions).tolist()) - {REGION_BACKGROUND, REGION_PICKABLE, REGION_UNPICKABLE}
    if regions_vals:
        report.add(sid, "files.regions", f"holds values {sorted(regions_vals)}; only 0, 1 and 2 are allowed")
    ids_img = set(np.unique(a.instances).tolist()) - {0}
    ids_ann = {p.instance_id for p in scene.parcels}
    for iid in sorted(ids_img - ids_ann):
        report.add(sid, "files.instances", f"pixels of instance id {iid} have no parcel in scene.json")
    faces_visible: dict[int, np.ndarray] = {}
    for i, p in enumerate(scene.parcels):
        fv = _check_parcel(scene, a, p, f"parcels[{i}]", (h, w), report)
        if fv is not None:
            faces_visible[p.instance_id] = fv
        report.parcels_checked += 1
    # Regions: background exactly where there is no parcel; pickable only on visible sorting faces.
    bg_mismatch = int(((a.regions == REGION_BACKGROUND) != (a.instances == 0)).sum())
    if bg_mismatch:
        report.add(sid, "files.regions", f"{bg_mismatch} pixels disagree with instances.png on background")
    if len(faces_visible) == len(scene.parcels):
        expected = labels.regions_map(a.instances, faces_visible)
        bad = int((expected != a.regions).sum())
        if bad:
            report.add(sid, "files.regions", f"{bad} pixels differ from the map the sorting faces imply "
                                             "(1 = visible sorting face, 2 = other visible parcel surface)")
    if scene.pick_order is not None:
        unknown = [i for i in scene.pick_order if i not in ids_ann]
        if unknown:
            report.add(sid, "pick_order", f"names unknown instance ids {unknown}")
        if len(set(scene.pick_order)) != len(scene.pick_order):
            report.add(sid, "pick_order", "repeats an instance id")


def _check_parcel(scene: Scene, a: io.SceneArrays, p: Parcel, f: str, shape: tuple[int, int],
                  report: Report) -> np.ndarray | None:
    sid = scene.scene_id
    h, w = shape

    def rle(name: str, r) -> np.ndarray | None:
        if tuple(r.size) != shape:
            report.add(sid, f"{f}.{name}", f"RLE size {list(r.size)} differs from the image {h}x{w}")
            return None
        try:
            return masks.decode(r)
        except Exception as e:  # pycocotools raises bare exceptions on corrupt counts
            report.add(sid, f"{f}.{name}", f"corrupt RLE: {e}")
            return None

    vis = rle("visible_mask", p.visible_mask)
    if vis is None:
        return None
    from_ids = a.instances == p.instance_id
    diff = int((vis != from_ids).sum())
    if diff:
        report.add(sid, f"{f}.visible_mask", f"differs from instances.png id {p.instance_id} in {diff} pixels")
    if int(vis.sum()) != p.area:
        report.add(sid, f"{f}.area", f"is {p.area} but the visible mask has {int(vis.sum())} pixels")
    bb = masks.bbox_of_mask(vis)
    if any(abs(x - y) > 1e-6 for x, y in zip(bb, p.bbox)):
        report.add(sid, f"{f}.bbox", f"{list(p.bbox)} is not tight on the visible mask {list(bb)}")
    amodal = None
    if p.amodal_mask is not None:
        amodal = rle("amodal_mask", p.amodal_mask)
        if amodal is not None and (vis & ~amodal).any():
            report.add(sid, f"{f}.amodal_mask", f"{int((vis & ~amodal).sum())} visible pixels lie outside it "
                                                "(visible must be a subset of amodal)")
    face_vis = None
    if p.sorting_face is not None:
        face_vis = rle("sorting_face.visible", p.sorting_face.visible)
        if face_vis is not None and (face_vis & ~vis).any():
            report.add(sid, f"{f}.sorting_face.visible", f"{int((face_vis & ~vis).sum())} pixels lie outside "
                                                         "the parcel's visible mask")
        complete = None
        if p.sorting_face.complete is not None:
            complete = rle("sorting_face.complete", p.sorting_face.complete)
            if complete is not None and amodal is not None and (complete & ~amodal).any():
                report.add(sid, f"{f}.sorting_face.complete", f"{int((complete & ~amodal).sum())} pixels lie "
                                                              "outside the amodal mask")
            if complete is not None and face_vis is not None and (face_vis & ~complete).any():
                report.add(sid, f"{f}.sorting_face.visible", f"{int((face_vis & ~complete).sum())} pixels lie "
                                                             "outside the complete face")
        area = p.sorting_face.complete_area_px
        if complete is not None and area is not None:
            inside = int(complete.sum())
            if area < inside:
                report.add(sid, f"{f}.sorting_face.complete_area_px", f"is {area} but the complete face has "
                                                                     f"{inside} pixels inside the image alone")
            elif area != inside and inside > 0 and not labels.touches_border(complete):
                report.add(sid, f"{f}.sorting_face.complete_area_px",
                           f"is {area} but the complete face ({inside} pixels) does not reach the image border, "
                           "so nothing of it lies outside (a face wholly outside the image has 0 pixels inside)")
        if p.occlusion_degree is not None and complete is not None and face_vis is not None:
            if area is None and labels.touches_border(complete):
                report.add(sid, f"{f}.occlusion_degree", "is set but the complete face touches the image border "
                                                         "and complete_area_px is null: its extent is unknown")
            expect = labels.occlusion_degree(face_vis, complete, area)
            if abs(expect - p.occlusion_degree) > RATIO_TOL:
                report.add(sid, f"{f}.occlusion_degree", f"is {p.occlusion_degree:.6f} but visible face pixels / "
                                                         f"complete face pixels (off-image part included) give "
                                                         f"{expect:.6f}")
    if p.keypoints is not None:
        for k, kp in enumerate(p.keypoints):
            if kp.visibility and not (-0.5 <= kp.u <= w - 0.5 and -0.5 <= kp.v <= h - 0.5):
                report.add(sid, f"{f}.keypoints[{k}]", f"({kp.u:.1f}, {kp.v:.1f}) lies outside the {w}x{h} image")
        kp_uv = np.array([[kp.u, kp.v] for kp in p.keypoints])
        if p.sorting_position_px is None:
            report.add(sid, f"{f}.sorting_position_px", "is null but the parcel has keypoints")
        else:
            cross = labels.diagonal_intersection(kp_uv)
            off = float(np.hypot(*(np.asarray(p.sorting_position_px) - cross)))
            if off > SORTING_POSITION_TOL_PX:
                report.add(sid, f"{f}.sorting_position_px", f"{list(p.sorting_position_px)} is {off:.2f} px from "
                                                            f"the crossing of the keypoints' diagonals "
                                                            f"[{cross[0]:.2f}, {cross[1]:.2f}]")
        order = labels.corner_order(kp_uv)
        x, y = kp_uv[:, 0], kp_uv[:, 1]
        quad_area = 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))
        if quad_area > 1e-6 and order.tolist() != [0, 1, 2, 3]:
            report.add(sid, f"{f}.keypoints", f"are not in the P1..P4 order of datasets/README.md "
                                              f"(\"Keypoint order\"): that order is {order.tolist()}")
    if p.grasp is not None:
        u, v = p.grasp.point_px
        r, c = int(round(v)), int(round(u))
        inside = 0 <= r < h and 0 <= c < w
        if not inside:
            report.add(sid, f"{f}.grasp.point_px", f"({u:.1f}, {v:.1f}) lies outside the image")
        elif p.pickable and face_vis is not None and not face_vis[r, c]:
            report.add(sid, f"{f}.grasp.point_px", "the parcel is pickable but its grasp pixel is not on the "
                                                   "visible sorting face")
        if p.grasp.point_cam is not None and inside and a.depth_clean is not None:
            z = float(a.depth_clean[r, c]) * scene.camera.depth_scale
            if z > 0:
                K = np.asarray(scene.camera.K)
                expect = camera.backproject(np.array([[u, v]]), np.array([z]), K)[0]
                err = float(np.linalg.norm(expect - np.asarray(p.grasp.point_cam)))
                if err > POINT_CAM_TOL_M + scene.camera.depth_scale:
                    report.add(sid, f"{f}.grasp.point_cam", f"is {err * 1000:.1f} mm from the clean depth "
                                                            "back-projected at point_px")
    if p.support is not None:
        ids = {q.instance_id for q in scene.parcels} | {0}
        bad = [s for s in p.support if s not in ids or s == p.instance_id]
        if bad:
            report.add(sid, f"{f}.support", f"names unknown or self instance ids {bad}")
    return face_vis
