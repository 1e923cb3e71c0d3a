"""stats: the numbers against the scenes themselves, and the files written."""

from __future__ import annotations

import json

import numpy as np

from parceldata import io
from parceldata.cli import main


def test_stats_cli(toy_dataset, tmp_path, capsys):
    out = tmp_path / "st"
    assert main(["stats", str(toy_dataset), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| parcels |" in text and "pickable share" in text
    s = json.loads((out / "stats.json").read_text())
    ds = io.Dataset(toy_dataset)
    parcels = [p for sid in ds.scene_ids for p in ds.scene(sid).parcels]
    assert s["parcels"] == len(parcels) and s["scenes"] == len(ds.scene_ids)
    assert s["per_category"]["box"] == sum(p.category == "box" for p in parcels)
    assert abs(s["pickable_share"] - np.mean([p.pickable for p in parcels])) < 1e-12
    occ = [p.occlusion_degree for p in parcels if p.occlusion_degree is not None]
    assert s["occlusion_degree_hist"]["counts"] == np.histogram(occ, bins=np.linspace(0, 1, 11))[0].tolist()
    depths = [ds.arrays(ds.scene(sid), need=("depth",)).depth for sid in ds.scene_ids]
    assert s["depth_mm"]["min"] == min(float(d[d > 0].min()) for d in depths)
    assert s["depth_mm"]["max"] == max(float(d[d > 0].max()) for d in depths)
    for f in ("stats.md", "categories.png", "parcels_per_scene.png", "occlusion_degree.png", "depth_range.png"):
        assert (out / f).stat().st_size > 0
    assert (out / "categories.png").read_bytes().startswith(b"\x89PNG")
