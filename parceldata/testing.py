"""A pure-numpy toy dataset builder for tests and examples: no PyBullet.

Scenes are boxes (yawed about world z, some stacked on others) seen by a straight-down pinhole
camera. Images are ray-cast exactly (slab intersection per pixel and box), so every label is
analytic ground truth: depth, instance ids, amodal masks (the same ray cast against one box alone),
the top face (the sorting face of a box lying flat), keypoints and grasp. Tests can check
the validator, the exporters, the datasets and the metrics against it without the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from parceldata import camera, geometry, io, labels, masks
from parceldata.formats.manifest import write_manifest_for
from parceldata.schema import (
    FORMAT_VERSION,
    Camera,
    Conditions,
    Lighting,
    Parcel,
    Scene,
    SceneFiles,
    SortingFace,
)

_FILES = SceneFiles(rgb="rgb.png", depth="depth.png", depth_clean="depth_clean.png",
                    instances="instances.png", regions="regions.png")


@dataclass(frozen=True)
class ToyBox:
    centre: tuple[float, float, float]  # world, metres (z = centre height)
    size: tuple[float, float, float]  # full extents along the box's x, y, z
    yaw: float  # radians about world z

    def pose(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = self.centre
        return T


def _raycast(boxes: list[ToyBox], K: np.ndarray, T_world_cam: np.ndarray, w: int, h: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """Per box: (B, H, W) hit distance along z_cam (inf = miss) and (B, H, W) bool "hit its top face"."""
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    dirs_cam = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    origin_w = T_world_cam[:3, 3]
    dirs_w = dirs_cam.reshape(-1, 3) @ T_world_cam[:3, :3].T  # z_cam = 1 per unit of t
    depth = np.full((len(boxes), h * w), np.inf)
    top = np.zeros((len(boxes), h * w), dtype=bool)
    for b, box in enumerate(boxes):
        T = box.pose()
        R, t = T[:3, :3], T[:3, 3]
        o = R.T @ (origin_w - t)
        d = dirs_w @ R  # R^T d for each row
        half = np.asarray(box.size) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - o) / d
            t2 = (half - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmin > 0)
        depth[b, hit] = tmin[hit]
        # The entry face is the slab whose near intersection equals tmin; the top face is +z.
        entry_z = np.isclose(np.minimum(t1, t2)[:, 2], tmin) & (d[:, 2] < 0)
        top[b] = hit & entry_z
    return depth.reshape(len(boxes), h, w), top.reshape(len(boxes), h, w)


def make_toy_scene(scene_id: str, rng: np.random.Generator, *, size: tuple[int, int] = (160, 120),
                   n_boxes: int = 4, split: str = "train", seed: int | None = None,
                   rule: labels.PickRule = labels.PickRule()) -> tuple[Scene, io.SceneArrays]:
    """One analytic scene of ``n_boxes`` boxes, about half stacked on others."""
    w, h = size
    K = camera.intrinsics_from_fov(w, h, 50.0)
    T_world_cam = camera.look_at(np.array([0.0, 0.0, 0.8]), np.array([0.0, 0.0, 0.0]))
    boxes: list[ToyBox] = []
    for _ in range(n_boxes):
        sx, sy = rng.uniform(0.12, 0.24), rng.uniform(0.08, 0.16)
        sz = rng.uniform(0.04, 0.10)
        if boxes and rng.random() < 0.5:
            base = boxes[int(rng.integers(len(boxes)))]
            x = base.centre[0] + rng.uniform(-0.08, 0.08)
            y = base.centre[1] + rng.uniform(-0.06, 0.06)
            z0 = base.centre[2] + base.size[2] / 2
        else:
            x, y, z0 = rng.uniform(-0.25, 0.25), rng.uniform(-0.18, 0.18), 0.0
        boxes.append(ToyBox(centre=(float(x), float(y), float(z0 + sz / 2)), size=(sx, sy, sz),
                            yaw=float(rng.uniform(-np.pi, np.pi))))
    depth_b, top_b = _raycast(boxes, K, T_world_cam, w, h)
    # Ground plane z = 0 seen straight down from z = 0.8 m.
    nearest = np.argmin(depth_b, axis=0)
    dmin = np.min(depth_b, axis=0)
    hit_any = np.isfinite(dmin)
    instances = np.where(hit_any, nearest + 1, 0).astype(np.uint16)
    depth_m = np.where(hit_any, dmin, 0.8)
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:] = (60, 60, 70)
    palette = rng.integers(90, 230, size=(n_boxes, 3))
    for b in range(n_boxes):
        sel = instances == b + 1
        shade = np.where(top_b[b][sel], 1.0, 0.7)[:, None]
        rgb[sel] = (palette[b] * shade).astype(np.uint8)
    depth_png = camera.metres_to_depth_png(depth_m)
    noisy = depth_m + rng.normal(0, 0.002, depth_m.shape)
    noisy[rng.random(depth_m.shape) < 0.01] = 0.0
    sensor_png = camera.metres_to_depth_png(noisy)

    parcels, faces = [], {}
    for b, box in enumerate(boxes):
        iid = b + 1
        visible = instances == iid
        if not visible.any():
            continue
        amodal = np.isfinite(depth_b[b])
        face_complete = top_b[b]
        face_visible = face_complete & visible
        faces[iid] = face_visible
        T = box.pose()
        hx, hy, hz = np.asarray(box.size) / 2
        corners_w = camera.transform(T, np.array([[-hx, -hy, hz], [hx, -hy, hz], [hx, hy, hz], [-hx, hy, hz]]))
        T_cam_world = camera.invert(T_world_cam)
        corners_cam = camera.transform(T_cam_world, corners_w)
        rect_cam = labels.picking_rectangle_3d(corners_cam, rule.picking_rect_scale)
        normal_w = T[:3, 2]
        normal_cam = camera.rotate(T_cam_world, normal_w)[0]
        # The complete face over the whole image plane: the ray-cast top face inside the image plus
        # the projected top face's pixels outside it (the same pixel-centre rule).
        top_uv = camera.project(corners_cam, K)[[0, 1, 2, 0, 2, 3]].reshape(2, 3, 2)
        off_image = labels.projected_area_px(top_uv, h, w) - int(masks.rasterize_triangles(top_uv, h, w).sum())
        # The same label pipeline as the generator and the importers (parceldata.labels.face_labels).
        lab = labels.face_labels(labels.FaceGeometry(
            visible=face_visible, complete=face_complete, picking_rect_px=camera.project(rect_cam, K),
            normal_cam=normal_cam, plane=labels.plane_through(corners_cam.mean(axis=0), normal_cam),
            cup_depth_m=float(corners_cam[:, 2].mean()), depth_m=depth_m,
            complete_area_px=int(face_complete.sum()) + max(0, off_image)), K, T_world_cam, rule)
        # Support: a listed (visible) box whose top is this box's bottom and whose footprint overlaps it
        # (a straight-down camera, so overlapping amodal masks mean overlapping footprints).
        below = [j + 1 for j, o in enumerate(boxes[:b])
                 if (instances == j + 1).any()
                 and abs(o.centre[2] + o.size[2] / 2 - (box.centre[2] - box.size[2] / 2)) < 1e-9
                 and (amodal & np.isfinite(depth_b[j])).any()]
        vis_rle = masks.encode(visible)
        parcels.append(Parcel(
            instance_id=iid, category="box", bbox=masks.bbox_of_mask(visible), area=int(visible.sum()),
            visible_mask=vis_rle, amodal_mask=masks.encode(amodal),
            sorting_face=SortingFace(visible=masks.encode(face_visible), complete=masks.encode(face_complete),
                                     complete_area_px=lab.complete_area_px,
                                     normal_cam=tuple(float(x) for x in normal_cam),
                                     normal_world=tuple(float(x) for x in normal_w), source="simulation"),
            occlusion_degree=lab.occlusion_degree, pickable=lab.pickable, keypoints=lab.keypoints,
            sorting_position_px=lab.sorting_position_px, grasp=lab.grasp,
            size_m=tuple(float(s) for s in box.size), pose_world=tuple(tuple(float(x) for x in r) for r in T),
            support=tuple(below) if below else (0,)))
    regions = labels.regions_map(instances, faces)
    cam = Camera(K=tuple(tuple(float(x) for x in r) for r in K), width=w, height=h,
                 T_world_cam=tuple(tuple(float(x) for x in r) for r in T_world_cam), depth_scale=0.001,
                 model="toy")
    tilt_deg = geometry.angle_between_deg(T_world_cam[:3, 2], np.array([0.0, 0.0, -1.0]))
    scene = Scene(format_version=FORMAT_VERSION, scene_id=scene_id, split=split, seed=seed, files=_FILES,
                  camera=cam, conditions=Conditions(layout="pile", suite="toy", camera_tilt_deg=tilt_deg,
                                                    lighting=Lighting(level="normal")),
                  parcels=tuple(parcels))
    arrays = io.SceneArrays(rgb=rgb, depth=sensor_png, depth_clean=depth_png, instances=instances,
                            regions=regions)
    return scene, arrays


def make_toy_dataset(root: str | Path, n_scenes: int = 2, seed: int = 0, size: tuple[int, int] = (160, 120),
                     n_boxes: int = 4) -> Path:
    """Write a valid toy dataset of ``n_scenes`` scenes to ``root`` and return ``root``."""
    root = Path(root)
    ss = np.random.SeedSequence(seed)
    splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for i, child in enumerate(ss.spawn(n_scenes)):
        sid = f"{i:06d}"
        split = "train" if i < max(1, n_scenes - 1) else "val"
        scene, arrays = make_toy_scene(sid, np.random.default_rng(child), size=size, n_boxes=n_boxes,
                                       split=split, seed=int(child.generate_state(1)[0]))
        io.write_scene(root, scene, arrays)
        splits[split].append(sid)
    config = {"toy": True, "n_scenes": n_scenes, "seed": seed, "size": list(size), "n_boxes": n_boxes}
    write_manifest_for(root, name=root.name, kind="synth", config=config,
                       splits={k: v for k, v in splits.items() if v})
    return root


# ------------------------------------------------------------- predictions with planted errors ---

def results_from_coco(gt: dict) -> list[dict]:
    """A results file (predictions format) that repeats a COCO export's ground truth at score 0.9."""
    out = []
    for a in gt["annotations"]:
        e = {"image_id": a["image_id"], "category_id": a["category_id"], "score": 0.9, "bbox": list(a["bbox"]),
             "segmentation": a["segmentation"]}
        if a["num_keypoints"]:
            e["keypoints"] = list(a["keypoints"])
        if a.get("grasp"):
            e["grasp"] = {k: v for k, v in a["grasp"].items() if k != "euler_deg" and v is not None}
        out.append(e)
    return out


def planted_predictions(root, *, dx: float = 4.0, kp_du: float = 3.0, tilt_deg: float = 10.0):
    """Ground-truth predictions of a toy dataset with planted errors, for the viewer tests: one parcel of
    image 1 missed, one false detection on the empty floor, and one prediction moved by ``dx`` px
    (box), ``kp_du`` px (keypoints) and tilted by ``tilt_deg`` (grasp normal).

    Returns (results, missed (image id, instance id), the moved ground-truth annotation)."""
    from parceldata.exporters.coco import build_coco

    ds = io.Dataset(root)
    gt = build_coco(ds)
    res = results_from_coco(gt)
    anns = gt["annotations"]
    img1 = [k for k, a in enumerate(anns) if a["image_id"] == 1]
    miss, moved = img1[0], img1[1]
    a = anns[moved]
    r = res[moved]
    r["bbox"] = [a["bbox"][0] + dx, *a["bbox"][1:]]
    del r["segmentation"]  # matched on the box: the box IoU is the analytic one
    kp = np.reshape(r["keypoints"], (-1, 3)).astype(float)
    kp[:, 0] += kp_du
    r["keypoints"] = kp.reshape(-1).tolist()
    t = math.radians(tilt_deg)
    r["grasp"]["normal_cam"] = [0.0, math.sin(t), -math.cos(t)]
    assert a["grasp"]["normal_cam"] == [0.0, 0.0, -1.0]  # the toy parcels lie flat under the camera
    scene = ds.scene(ds.scene_ids[0])
    inst = ds.arrays(scene).instances
    h, w = inst.shape
    fp = next([float(x), float(y), 6.0, 6.0] for y in range(0, h - 6, 3) for x in range(0, w - 6, 3)
              if not inst[y:y + 6, x:x + 6].any() and all(
                  x + 6 <= b[0] or b[0] + b[2] <= x or y + 6 <= b[1] or b[1] + b[3] <= y
                  for b in (p.bbox for p in scene.parcels)))
    res.append({"image_id": 1, "category_id": 1, "score": 0.8, "bbox": fp})
    del res[miss]
    return res, (1, anns[miss]["instance_id"]), a
