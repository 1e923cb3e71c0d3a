"""Export ParcelNet's three-level label images (seed 004, section 2): black, gray and white.

Seed 004 labels every pixel as non-graspable area (black), graspable area (gray) or background
(white). From a ParcelData scene: background (region 0) is white (255); the visible sorting face
(region 1) of a parcel whose ``pickable`` flag is set is gray (128); every other parcel pixel
(unpickable surface, and the face of a parcel that fails the pickable rule) is black (0).

Layout: ``OUT/images/<split>/<scene_id>.png`` (the RGB), ``OUT/labels/<split>/<scene_id>.png``
(8-bit label image), ``OUT/depth/<split>/<scene_id>.png`` (if any) and ``OUT/legend.json``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from parceldata import io
from parceldata.exporters import common
from parceldata.schema import REGION_BACKGROUND, REGION_PICKABLE, Scene

BLACK_NON_GRASPABLE, GRAY_GRASPABLE, WHITE_BACKGROUND = 0, 128, 255


def grayscale_labels(scene: Scene, instances: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """(H, W) uint8 ParcelNet label image from the instance ids and the regions map."""
    out = np.full(regions.shape, BLACK_NON_GRASPABLE, np.uint8)
    out[regions == REGION_BACKGROUND] = WHITE_BACKGROUND
    pickable_ids = [p.instance_id for p in scene.parcels if p.pickable]
    out[(regions == REGION_PICKABLE) & np.isin(instances, pickable_ids)] = GRAY_GRASPABLE
    return out


def export(root: str | Path, out: str | Path, split: str | None = None, *, force: bool = False,
           **_: Any) -> dict[str, Any]:
    out = common.prepare_out(out, "grayscale", force=force)
    n = 0
    counts = np.zeros(3, np.int64)
    for ds, name, scene in common.scenes(root, split):
        a = ds.arrays(scene, need=("instances", "regions"))
        lab = grayscale_labels(scene, a.instances, a.regions)
        counts += [(lab == v).sum() for v in (BLACK_NON_GRASPABLE, GRAY_GRASPABLE, WHITE_BACKGROUND)]
        io.write_png(out / "labels" / name / f"{scene.scene_id}.png", lab)
        common.link_or_copy(common.scene_file(root, scene, scene.files.rgb), out / "images" / name /
                             f"{scene.scene_id}.png")
        if scene.files.depth is not None:
            common.link_or_copy(common.scene_file(root, scene, scene.files.depth), out / "depth" / name /
                                 f"{scene.scene_id}.png")
        n += 1
    legend = {"0": "non-graspable area (black)", "128": "graspable area (gray)", "255": "background (white)",
              "source": "seed 004, section 2; gray = visible sorting face of a pickable parcel"}
    io.atomic_write_json(out / "legend.json", legend)
    total = max(int(counts.sum()), 1)
    return {"folder": str(out), "images": n, "gray share": round(float(counts[1]) / total, 4),
            "black share": round(float(counts[0]) / total, 4)}
