"""export --format grayscale: ParcelNet's black/gray/white label images (seed 004, section 2)."""

from __future__ import annotations

import json

import numpy as np

from parceldata import io
from parceldata.exporters import grayscale


def test_grayscale_values_by_construction(toy_dataset, tmp_path):
    s = grayscale.export(toy_dataset, tmp_path / "g")
    assert s["images"] == 3
    ds = io.Dataset(toy_dataset)
    legend = json.loads((tmp_path / "g" / "legend.json").read_text())
    assert set(legend) >= {"0", "128", "255"}
    for sid in ds.scene_ids:
        scene = ds.scene(sid)
        a = ds.arrays(scene)
        lab = io.read_image(tmp_path / "g" / "labels" / scene.split / f"{sid}.png", field="label", kind="regions")
        assert set(np.unique(lab)) <= {0, 128, 255}
        assert ((lab == 255) == (a.regions == 0)).all()
        for p in scene.parcels:
            face = (a.regions == 1) & (a.instances == p.instance_id)
            expect = 128 if p.pickable else 0
            assert (lab[face] == expect).all()
            assert (lab[(a.instances == p.instance_id) & (a.regions == 2)] == 0).all()
        assert (tmp_path / "g" / "images" / scene.split / f"{sid}.png").is_file()
