"""The generation runner: seeds and splits, determinism across workers, resume, refusals, manifest.

These tests drive the runner with an analytic scene function (``parceldata.synth.testing.fake_scene``:
exact ray casting, no PyBullet), so they are fast and independent of the simulator; the tests in
``test_generate_cli.py`` run the real generator end to end.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
from parceldata.synth import folder, runner
from parceldata.synth.seeds import SPLIT_CODES, assign_splits, check_fractions, scene_seed, split_of_seed
from parceldata.synth.testing import FAKE, FRACTIONS, FakeCfg, gen, spec, tree_bytes

from parceldata import io, testing
from parceldata.errors import ConfigError, ParcelDataError
from parceldata.schema import SPLITS
from parceldata.validate import validate_dataset

ROOT = Path(__file__).resolve().parents[2]  # the repository


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted run of 10 scenes with 1 worker."""
    out = tmp_path_factory.mktemp("ref") / "ds"
    gen(out, 10)
    return out


# ------------------------------------------------------------------------ seeds and splits ---

def test_scene_seeds_are_deterministic_distinct_and_disjoint_across_splits():
    seeds = {s: [scene_seed(7, s, i) for i in range(2000)] for s in SPLITS}
    assert seeds["train"][:5] == [scene_seed(7, "train", i) for i in range(5)]
    for s in SPLITS:
        assert len(set(seeds[s])) == 2000
        assert all(0 <= x < 2 ** 63 for x in seeds[s])
        assert {split_of_seed(x) for x in seeds[s]} == {s}
        assert {x & 3 for x in seeds[s]} == {SPLIT_CODES[s]}  # disjoint by construction
    assert not set(seeds["train"]) & set(seeds["test"])
    assert scene_seed(7, "train", 3) != scene_seed(8, "train", 3)
    with pytest.raises(ConfigError, match="unknown split"):
        scene_seed(7, "holdout", 0)
    with pytest.raises(ConfigError, match="non-negative"):
        scene_seed(-1, "train", 0)


def test_split_assignment_is_prefix_stable_and_tracks_the_fractions():
    full = assign_splits(1000, FRACTIONS)
    for k in (1, 7, 10, 333, 1000):
        assert assign_splits(k, FRACTIONS) == full[:k]
        counts = Counter(full[:k])
        for s, f in FRACTIONS.items():
            assert abs(counts[s] - k * f) <= 1.0 + 1e-9, (k, s, counts)
    assert assign_splits(5, {"train": 1.0}) == ["train"] * 5
    assert set(assign_splits(50, {"train": 0.5, "val": 0.0, "test": 0.5})) == {"train", "test"}
    with pytest.raises(ConfigError, match="splits.holdout"):
        check_fractions({"train": 0.5, "holdout": 0.5})
    with pytest.raises(ConfigError, match="sum to 0"):
        check_fractions({"train": 0.0})
    with pytest.raises(ConfigError, match="splits.val"):
        check_fractions({"train": 0.5, "val": -0.1})


# ----------------------------------------------------------------------------- determinism ---

def test_one_and_two_workers_give_byte_identical_files(reference, tmp_path):
    out = tmp_path / "w2"
    res = gen(out, 10, workers=2, shard_size=2)
    assert res.generated == 10 and res.kept == 0
    assert tree_bytes(out) == tree_bytes(reference)
    assert not (out / runner.STATE_FILE).exists()
    report = validate_dataset(out)
    assert report.ok, [str(p) for p in report.problems]
    assert report.scenes_checked == 10


def test_manifest_agrees_with_the_scenes_on_disk(reference):
    ds = io.Dataset(reference)
    m = ds.manifest
    scenes = [ds.scene(sid) for sid in ds.scene_ids]
    assert sorted(s.scene_id for s in scenes) == [f"{i:06d}" for i in range(10)]
    assert m.splits == {s: [f"{i:06d}" for i, x in enumerate(assign_splits(10, FRACTIONS)) if x == s]
                        for s in SPLITS}
    for s in scenes:
        i = int(s.scene_id)
        assert s.seed == scene_seed(5, s.split, i)
        assert s.scene_id in m.splits[s.split]
    cats = Counter(p.category for s in scenes for p in s.parcels)
    assert m.counts.scenes == 10
    assert m.counts.parcels == sum(len(s.parcels) for s in scenes)
    assert {k: v for k, v in m.counts.per_category.items() if v} == dict(cats)
    assert m.counts.resamples == sum(s.seed % 3 for s in scenes) == sum(s.sim.attempts - 1 for s in scenes)
    assert m.source.kind == "synth"
    assert m.source.config == {"n_boxes": 3, "base_seed": 5}
    assert m.source.config_hash == io.config_hash(m.source.config)
    # The toy scenes carry no physics-checked labels: the manifest says so.
    assert m.absent_fields == ("disturbance_if_removed", "safe_to_pick")
    text = (reference / runner.CONFIG_FILE).read_text()
    assert yaml.safe_load(text) == m.source.config
    assert m.source.config_hash in text


def test_extending_a_run_keeps_its_scenes_and_equals_a_direct_run(reference, tmp_path):
    out = tmp_path / "grow"
    gen(out, 4)
    first = tree_bytes(out / io.SCENES_DIR)
    res = gen(out, 10)
    assert (res.kept, res.generated) == (4, 6)
    assert tree_bytes(out) == tree_bytes(reference)
    assert {k: v for k, v in tree_bytes(out / io.SCENES_DIR).items() if k in first} == first


# -------------------------------------------------------------------------------- resume ---

def test_resume_cleans_leftovers_remakes_damaged_scenes_and_matches(reference, tmp_path):
    out = tmp_path / "resume"
    shutil.copytree(reference, out)
    # What a kill -9 can leave: no manifest yet, the state file, half-written temporaries, and
    # scenes that were never made.
    (out / io.MANIFEST).unlink()
    io.atomic_write_json(out / runner.STATE_FILE, folder.state_record(spec()))
    for sid in ("000003", "000007"):
        shutil.rmtree(out / io.SCENES_DIR / sid)
    half = out / io.SCENES_DIR / ".tmp-000003-abcd"
    half.mkdir()
    (half / "rgb.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (out / ".tmp-xyz").write_bytes(b"{")
    # A finished scene whose scene.json a disk error damaged is made again, not trusted.
    (out / io.SCENES_DIR / "000005" / io.SCENE_JSON).write_text('{"format_version": 1')
    logs: list[str] = []
    res = runner.generate_dataset(out, spec(), 10, workers=2, scene_fn=FAKE, progress=False, log=logs.append)
    assert (res.kept, res.generated) == (7, 3)
    assert any("half-written" in m for m in logs) and any("000005" in m for m in logs)
    assert tree_bytes(out) == tree_bytes(reference)


def _scenes_done(out: Path) -> int:
    return len(io.finished_scene_ids(out))


def kill_and_resume(tmp_path: Path, n: int, kill_after: int, extra: list[str], delay: str = "0") -> None:
    """Spawn the CLI, SIGKILL it once ``kill_after`` scenes are done, start it again with the same
    command: the result must equal an uninterrupted run, byte for byte."""
    cmd = [str(ROOT / ".venv" / "bin" / "parceldata"), "generate", "--scenes", str(n), "--seed", "3",
           "--preset", "tiny", "--workers", "2", *extra]
    if not Path(cmd[0]).exists():
        cmd[:1] = [sys.executable, "-m", "parceldata"]
    env = dict(os.environ)  # the fake scene function is in the installed package
    ref, out = tmp_path / "ref", tmp_path / "killed"
    done = subprocess.run(cmd + ["--out", str(ref)], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"scenes: {n}" in done.stdout
    proc = subprocess.Popen(cmd + ["--out", str(out)], env={**env, "PARCELDATA_FAKE_DELAY": delay},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while _scenes_done(out) < kill_after and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(1.0)  # a write that had begun may finish; none may begin after the kill
    killed_at = _scenes_done(out)
    assert kill_after <= killed_at < n
    assert not (out / io.MANIFEST).exists() and (out / runner.STATE_FILE).exists()
    time.sleep(0.5)
    assert _scenes_done(out) == killed_at, "a worker of the killed run kept writing"
    again = subprocess.run(cmd + ["--out", str(out)], env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"kept from an earlier run: {killed_at}" in again.stdout
    assert tree_bytes(out) == tree_bytes(ref)


def test_kill_minus_9_then_the_same_command_gives_the_same_bytes(tmp_path):
    kill_and_resume(tmp_path, 16, 5, ["--shard-size", "2", "--scene-fn", FAKE], delay="0.15")


@pytest.mark.slow
def test_kill_minus_9_resume_with_the_pybullet_generator(tmp_path):
    kill_and_resume(tmp_path, 6, 2, ["--shard-size", "1"])


# ------------------------------------------------------------------------------ refusals ---

def test_a_dataset_of_another_config_is_refused(reference, tmp_path):
    out = tmp_path / "other"
    shutil.copytree(reference, out)
    before = tree_bytes(out)
    with pytest.raises(ParcelDataError, match="another config") as e:
        gen(out, 10, spec(seed=6))
    assert str(out) in str(e.value) and "another --out" in str(e.value)
    with pytest.raises(ParcelDataError, match="another config"):
        gen(out, 10, spec(FakeCfg(n_boxes=4)))
    assert tree_bytes(out) == before  # nothing was touched


def test_an_interrupted_run_of_another_config_is_refused(tmp_path):
    out = tmp_path / "interrupted"
    out.mkdir()
    io.atomic_write_json(out / runner.STATE_FILE, folder.state_record(spec(seed=99)))
    with pytest.raises(ParcelDataError, match="interrupted run of another config"):
        gen(out, 3)


def test_a_foreign_folder_and_scenes_beyond_the_count_are_refused(reference, tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ParcelDataError, match="not empty .*notes.txt"):
        gen(foreign, 3)
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    imported = tmp_path / "imported"
    testing.make_toy_dataset(imported, n_scenes=1)
    with pytest.raises(ParcelDataError, match="another config"):
        gen(imported, 3)
    with pytest.raises(ParcelDataError, match="beyond --scenes 6"):
        gen(reference, 6)


def test_a_scene_of_another_run_is_refused(reference, tmp_path):
    out = tmp_path / "mixed"
    shutil.copytree(reference, out)
    src = out / io.SCENES_DIR / "000002"
    scene = io.load_scene_record(out, "000002")
    io.atomic_write_json(src / io.SCENE_JSON, dataclasses.replace(scene, seed=scene.seed + 4))
    with pytest.raises(ParcelDataError, match="000002 .*belongs to another run"):
        gen(out, 10)


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ParcelDataError, match="--scenes must be at least 1"):
        gen(tmp_path / "a", 0)
    with pytest.raises(ParcelDataError, match="--workers must be at least 1"):
        gen(tmp_path / "a", 2, workers=0)
    with pytest.raises(ParcelDataError, match="unknown backend"):
        gen(tmp_path / "a", 2, backend="slurm")


# ---------------------------------------------------------------------------- failures ---

def test_an_error_in_a_worker_reaches_the_caller_and_resume_finishes(reference, tmp_path):
    out = tmp_path / "fail"
    with pytest.raises(ConfigError, match="planted failure"):
        gen(out, 10, spec(FakeCfg(fail_on=6)), workers=2, shard_size=1)
    assert not (out / io.MANIFEST).exists()
    res = gen(out, 10)  # same config dict (fail_on is not part of it), so the run resumes
    assert res.generated + res.kept == 10
    assert tree_bytes(out) == tree_bytes(reference)


def test_a_worker_that_dies_is_reported(tmp_path):
    with pytest.raises(RuntimeError, match="died with exit code 3"):
        gen(tmp_path / "crash", 4, spec(FakeCfg(crash_on=2)), workers=2, shard_size=1)


_PEAK_RSS = """
import resource, sys
from pathlib import Path
from parceldata.synth.testing import FAKE, FRACTIONS, FakeCfg
from parceldata.synth.runner import RunSpec, generate_dataset

if __name__ == "__main__":
    n, out = int(sys.argv[1]), Path(sys.argv[2])
    spec = RunSpec(cfg=FakeCfg(n_boxes=1, size=(32, 24)), config={"micro": True}, base_seed=0,
                   split_fractions=FRACTIONS)
    generate_dataset(out, spec, n, workers=2, scene_fn=FAKE, progress=False)
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux
"""


@pytest.mark.slow
def test_the_parent_does_not_grow_with_the_number_of_scenes(tmp_path):
    """Peak memory of the runner's process for 150 vs 3000 scenes (workers are fresh per shard)."""
    script = tmp_path / "peak.py"
    script.write_text(_PEAK_RSS)
    env = dict(os.environ)  # the fake scene function is in the installed package
    peaks = {}
    for n in (150, 3000):
        r = subprocess.run([sys.executable, str(script), str(n), str(tmp_path / f"n{n}")], env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        peaks[n] = int(r.stdout.split()[-1])
        assert len(io.finished_scene_ids(tmp_path / f"n{n}")) == n
    assert peaks[3000] - peaks[150] < 16 * 1024, peaks  # < 16 MiB for 20x the scenes


def test_a_folder_another_run_is_writing_is_refused(tmp_path):
    import fcntl

    out = tmp_path / "busy"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what a running generate holds
        with pytest.raises(ParcelDataError, match="another `parceldata generate` is writing"):
            gen(out, 2)
    finally:
        os.close(fd)
    assert gen(out, 2).generated == 2


def test_an_interrupted_extension_leaves_no_stale_manifest(tmp_path):
    """Extending a finished run removes its old dataset.json first: a folder that holds more scenes than
    its manifest lists never looks finished."""
    out = tmp_path / "extend"
    gen(out, 4)
    assert (out / io.MANIFEST).exists()
    with pytest.raises(ConfigError, match="planted failure"):
        gen(out, 8, spec(FakeCfg(fail_on=6)), workers=1, shard_size=1)
    assert not (out / io.MANIFEST).exists() and (out / runner.STATE_FILE).exists()
    res = gen(out, 8)
    assert res.kept >= 4 and validate_dataset(out).ok
