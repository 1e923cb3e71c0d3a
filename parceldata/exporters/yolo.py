"""Export to the ultralytics YOLO layouts: ``detect``, ``segment`` and ``pose``, each with ``data.yaml``.

Layout of one task (``OUT/<task>/`` when all three are written, ``OUT/`` with ``--task``)::

    data.yaml                      # path, train/val/test image folders, names, (pose) kpt_shape, flip_idx
    images/<split>/<scene_id>.png  # the RGB (hard link or copy)
    labels/<split>/<scene_id>.txt  # one line per parcel with a visible mask

Lines, all coordinates normalised by the image width/height (pixel edges, as COCO):

* detect: ``cls cx cy w h`` from the parcel's COCO box;
* segment: ``cls x1 y1 x2 y2 ...``: the largest outer contour of the visible mask (ultralytics
  takes one polygon per object; contour points are pixel centres, so +0.5 px);
* pose: ``cls cx cy w h u1 v1 s1 ... u4 v4 s4``: the box and P1..P4 (pixel centre + 0.5),
  ``s`` the COCO visibility; a parcel without keypoints gets zeros with s = 0.

``cls`` is the 0-based index of the category. ``flip_idx`` is [1, 0, 3, 2]: a horizontal flip swaps
P1 with P2 and P3 with P4 under the keypoint order rule. ultralytics needs a ``val`` entry: when the
dataset has no val split, ``val`` points at the train images and the summary says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from parceldata import masks
from parceldata.exporters import common
from parceldata.io import atomic_write_bytes
from parceldata.schema import CATEGORIES, KEYPOINT_NAMES, Parcel, Scene

TASKS = ("detect", "segment", "pose")
FLIP_IDX = [1, 0, 3, 2]


def _f(x: float) -> str:
    return f"{min(max(x, 0.0), 1.0):.6f}"


def label_lines(scene: Scene, task: str) -> list[str]:
    w, h = scene.camera.width, scene.camera.height
    lines = []
    for p in scene.parcels:
        if p.area == 0:
            continue
        cls = CATEGORIES.index(p.category)
        x, y, bw, bh = p.bbox
        box = [_f((x + bw / 2) / w), _f((y + bh / 2) / h), _f(bw / w), _f(bh / h)]
        if task == "detect":
            lines.append(" ".join([str(cls), *box]))
        elif task == "segment":
            polys = common.contours(masks.decode(p.visible_mask))
            if not polys:
                continue
            coords = [c for u, v in polys[0] for c in (_f((u + 0.5) / w), _f((v + 0.5) / h))]
            lines.append(" ".join([str(cls), *coords]))
        else:
            lines.append(" ".join([str(cls), *box, *_keypoints(p, w, h)]))
    return lines


def _keypoints(p: Parcel, w: int, h: int) -> list[str]:
    if p.keypoints is None:
        return ["0.000000", "0.000000", "0"] * len(KEYPOINT_NAMES)
    out = []
    for k in p.keypoints:
        inside = 0 <= k.u + 0.5 <= w and 0 <= k.v + 0.5 <= h
        if k.visibility == 0 or not inside:
            out += ["0.000000", "0.000000", "0"]
        else:
            out += [_f((k.u + 0.5) / w), _f((k.v + 0.5) / h), str(k.visibility)]
    return out


def export(root: str | Path, out: str | Path, split: str | None = None, task: str | None = None, *,
           force: bool = False, **_: Any) -> dict[str, Any]:
    if task is not None and task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}")
    out = common.prepare_out(out, "yolo", force=force)
    tasks = [task] if task else list(TASKS)
    items = list(common.scenes(root, split))
    n_lines = {t: 0 for t in tasks}
    splits_seen: list[str] = []
    for _ds, name, scene in items:
        if name not in splits_seen:
            splits_seen.append(name)
        rgb = common.scene_file(root, scene, scene.files.rgb)
        for t in tasks:
            base = out / t if task is None else out
            common.link_or_copy(rgb, base / "images" / name / f"{scene.scene_id}.png")
            lines = label_lines(scene, t)
            n_lines[t] += len(lines)
            atomic_write_bytes(base / "labels" / name / f"{scene.scene_id}.txt",
                               ("\n".join(lines) + ("\n" if lines else "")).encode())
    note = ""
    for t in tasks:
        base = out / t if task is None else out
        data: dict[str, Any] = {"path": str(base.resolve())}
        for s in ("train", "val", "test"):
            if s in splits_seen:
                data[s] = f"images/{s}"
        for s in splits_seen:
            if s not in data:
                data[s] = f"images/{s}"
        if "train" not in data and splits_seen:
            data["train"] = f"images/{splits_seen[0]}"
        if "val" not in data and "train" in data:
            data["val"] = data["train"]
            note = "no val split: val = train"
        data["names"] = {i: c for i, c in enumerate(CATEGORIES)}
        if t == "pose":
            data["kpt_shape"] = [len(KEYPOINT_NAMES), 3]
            data["flip_idx"] = FLIP_IDX
        atomic_write_bytes(base / "data.yaml", yaml.safe_dump(data, sort_keys=False).encode())
    summary: dict[str, Any] = {"folder": str(out), "images": len(items)}
    summary.update({f"{t} labels": n for t, n in n_lines.items()})
    if note:
        summary["note"] = note
    return summary
