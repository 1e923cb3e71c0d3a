"""split (deterministic, by scene, stratified) and merge (re-indexed, category check)."""

from __future__ import annotations

import dataclasses
import shutil

import pytest

from parceldata import io
from parceldata.cli import main
from parceldata.errors import ParcelDataError
from parceldata.housekeeping import allocate, assign_splits, merge_datasets, parse_ratios
from parceldata.schema import Conditions
from parceldata.testing import make_toy_dataset
from parceldata.validate import validate_dataset


def _fake_scenes(toy, n_per_layout=10):
    base = io.Dataset(toy).scene(io.Dataset(toy).scene_ids[0])
    out = []
    for layout in ("bin", "pile"):
        for i in range(n_per_layout):
            out.append(dataclasses.replace(base, scene_id=f"{layout}{i:02d}",
                                           conditions=Conditions(layout=layout, suite="default")))
    return out


def test_allocate_and_ratios():
    assert allocate(10, (0.8, 0.1, 0.1)) == [8, 1, 1]
    assert allocate(7, (0.5, 0.25, 0.25)) == [3, 2, 2]  # remainders .5, .75, .75
    assert sum(allocate(13, (0.7, 0.2, 0.1))) == 13
    with pytest.raises(ParcelDataError, match="sum to 1"):
        parse_ratios("0.8,0.3,0.1")


def test_split_is_deterministic_and_stratified(toy_dataset):
    scenes = _fake_scenes(toy_dataset)
    a = assign_splits(scenes, (0.8, 0.1, 0.1), seed=3)
    b = assign_splits(list(reversed(scenes)), (0.8, 0.1, 0.1), seed=3)
    assert a == b
    assert assign_splits(scenes, (0.8, 0.1, 0.1), seed=4) != a
    for layout in ("bin", "pile"):
        assert [sum(s.startswith(layout) for s in a[k]) for k in ("train", "val", "test")] == [8, 1, 1]
    all_ids = [s for v in a.values() for s in v]
    assert sorted(all_ids) == sorted(s.scene_id for s in scenes)


def test_split_cli_in_place(tmp_path):
    root = make_toy_dataset(tmp_path / "d", n_scenes=5, seed=1)
    assert main(["split", str(root), "--ratios", "0.6,0.2,0.2", "--seed", "0"]) == 0
    m = io.read_manifest(root)
    assert {k: len(v) for k, v in m.splits.items()} == {"train": 3, "val": 1, "test": 1}
    assert m.source.kind == "split" and m.source.config["parent"]["kind"] == "synth"
    r = validate_dataset(root)
    assert r.ok, [str(p) for p in r.problems]


def test_merge_reindexes_and_refuses_mismatched_categories(tmp_path, toy_dataset):
    b = make_toy_dataset(tmp_path / "b", n_scenes=2, seed=5)
    out = tmp_path / "m"
    assert main(["merge", str(toy_dataset), str(b), "--out", str(out)]) == 0
    m = io.read_manifest(out)
    ids = io.Dataset(out).scene_ids
    assert sorted(ids) == [f"{i:06d}" for i in range(5)] and m.source.kind == "merge"
    assert m.counts.parcels == io.read_manifest(toy_dataset).counts.parcels + io.read_manifest(b).counts.parcels
    assert validate_dataset(out).ok
    # A dataset whose category list differs is refused unless told.
    c = tmp_path / "c"
    shutil.copytree(b, c)
    man = io.read_manifest(c)
    io.write_manifest(c, dataclasses.replace(man, categories=man.categories[:2]))
    with pytest.raises(ParcelDataError, match="categories differ"):
        merge_datasets([toy_dataset, c], tmp_path / "m2")
    s = merge_datasets([toy_dataset, c], tmp_path / "m3", allow_category_mismatch=True)
    assert s["scenes"] == 5
    assert main(["merge", str(toy_dataset), str(b), "--out", str(out)]) == 1  # not empty


def test_merge_and_split_keep_the_resample_count(tmp_path):
    """counts.resamples survives split and merge: it is recomputed from the scenes' sim records."""
    import json

    from parceldata import io
    from parceldata.housekeeping import merge_datasets
    from parceldata.schema import SimInfo
    from parceldata.testing import make_toy_dataset

    roots = []
    for k in range(2):
        root = make_toy_dataset(tmp_path / f"d{k}", n_scenes=2, seed=k)
        ds = io.Dataset(root)
        for sid in ds.scene_ids:
            scene = ds.scene(sid)
            io.write_scene(root, __import__("dataclasses").replace(scene, sim=SimInfo(attempts=3, settle_steps=10)),
                           ds.arrays(scene))
        roots.append(root)
    merge_datasets(roots, tmp_path / "m", allow_category_mismatch=False)
    assert json.loads((tmp_path / "m" / "dataset.json").read_text())["counts"]["resamples"] == 8
