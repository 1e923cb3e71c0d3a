"""`parceldata generate` from the command line: arguments, errors, and the real generator end to end."""

from __future__ import annotations

import pytest
import yaml
from parceldata.synth import runner
from parceldata.synth.testing import FAKE, tree_bytes

from parceldata import io
from parceldata.cli import main
from parceldata.validate import validate_dataset


def cli(*argv: str) -> int:
    return main(["generate", *argv])


def test_an_unknown_config_key_is_named_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / "bad"
    assert cli("--out", str(out), "--scenes", "2", "--set", "image.widht=320") == 1
    err = capsys.readouterr().err
    assert "image.widht" in err and "Traceback" not in err
    assert not out.exists()


def test_bad_arguments_get_one_clear_message(tmp_path, capsys):
    out = str(tmp_path / "x")
    cases = [
        (["--set", "image.width"], "KEY=VALUE"),
        (["--set", "image.width=[1,"], "not valid YAML"),
        (["--set", "image.width=abc"], "image.width"),
        (["--preset", "foggy"], "unknown preset 'foggy'"),
        (["--address", "auto"], "--address only applies to --backend ray"),
        (["--seed", "-3"], "--seed must be >= 0"),
        (["--config", str(tmp_path / "missing.yaml")], "missing.yaml"),
    ]
    for extra, needle in cases:
        assert cli("--out", out, "--scenes", "2", *extra) == 1, extra
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err, (extra, err)
    with pytest.raises(SystemExit) as e:  # argparse: --preset and --config exclude each other
        cli("--out", out, "--scenes", "2", "--preset", "tiny", "--config", "x.yaml")
    assert e.value.code == 2


def test_a_config_file_and_overrides_reach_the_manifest(tmp_path, capsys):
    cfg = tmp_path / "small.yaml"
    cfg.write_text("image: {width: 96, height: 64}\nparcels: {count: [2, 3]}\n")
    out = tmp_path / "ds"
    assert cli("--out", str(out), "--scenes", "3", "--config", str(cfg), "--set", "splits={train: 1.0}",
               "--no-pick-labels", "--scene-fn", FAKE) == 0
    printed = capsys.readouterr().out
    assert f"dataset: {out.resolve()}" in printed and "scenes: 3 (train 3)" in printed
    m = io.read_manifest(out)
    assert m.name == "synth-small"
    assert m.source.config["image"] == {"width": 96, "height": 64}
    assert m.source.config["pick"]["enabled"] is False
    assert m.source.config["splits"] == {"train": 1.0} and m.source.config["base_seed"] == 0
    assert io.Dataset(out).scene("000000").camera.width == 96
    assert yaml.safe_load((out / runner.CONFIG_FILE).read_text()) == m.source.config  # every float round-trips
    # Same command, other overrides: refused, naming the folder, exit 1.
    assert cli("--out", str(out), "--scenes", "3", "--config", str(cfg), "--scene-fn", FAKE) == 1
    assert "another config" in capsys.readouterr().err


def test_the_tiny_preset_generates_a_valid_dataset_identically_on_1_and_2_workers(tmp_path, capsys):
    one, two = tmp_path / "w1", tmp_path / "w2"
    assert cli("--out", str(one), "--scenes", "3", "--seed", "1", "--preset", "tiny", "--workers", "1") == 0
    assert cli("--out", str(two), "--scenes", "3", "--seed", "1", "--preset", "tiny", "--workers", "2",
               "--shard-size", "1") == 0
    assert tree_bytes(one) == tree_bytes(two)
    report = validate_dataset(one)
    assert report.ok, [str(p) for p in report.problems]
    m = io.read_manifest(one)
    assert m.counts.scenes == 3 and m.source.config["image"] == {"width": 160, "height": 120}
    scenes = [io.load_scene_record(one, sid) for sid in io.finished_scene_ids(one)]
    assert m.counts.resamples == sum(s.sim.attempts - 1 for s in scenes)
    assert all(3 <= len(s.parcels) <= 5 for s in scenes)
    assert not (one / runner.STATE_FILE).exists()


def test_the_ray_backend_without_ray_installed_says_how_to_get_it(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    out = tmp_path / "r"
    assert cli("--out", str(out), "--scenes", "2", "--backend", "ray", "--scene-fn", FAKE) == 1
    err = capsys.readouterr().err
    assert "pip install 'parceldata[ray]'" in err and "Traceback" not in err
    assert not out.exists()


def test_a_custom_scene_function_is_part_of_the_runs_identity(tmp_path):
    """A folder made with one --scene-fn is refused by a run with the default scene function."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    base = [sys.executable, "-m", "parceldata", "generate", "--out", str(tmp_path / "d"), "--scenes", "2",
            "--preset", "tiny"]
    r = subprocess.run(base + ["--scene-fn", "parceldata.synth.testing:fake_scene"], env=env, capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    config = json.loads((tmp_path / "d" / "dataset.json").read_text())["source"]["config"]
    assert config["scene_fn"] == "parceldata.synth.testing:fake_scene"
    r = subprocess.run(base, env=env, capture_output=True, text=True)
    assert r.returncode == 1 and "another config" in r.stderr
