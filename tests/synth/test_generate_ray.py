"""The Ray backend gives the same bytes as the local one (on a local ``ray.init(num_cpus=2)``)."""

from __future__ import annotations

import shutil

import pytest
from parceldata.synth.testing import FakeCfg, gen, spec, tree_bytes

from parceldata import io
from parceldata.errors import ConfigError

ray = pytest.importorskip("ray")

@pytest.fixture(scope="module")
def local_ray():
    if ray.is_initialized():
        ray.shutdown()
    # The fake scene function is in the installed package (parceldata.synth.testing).
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    yield ray
    ray.shutdown()


def test_ray_backend_matches_the_local_backend_byte_for_byte(local_ray, tmp_path):
    local, remote = tmp_path / "local", tmp_path / "ray"
    gen(local, 6, workers=2, shard_size=2)
    res = gen(remote, 6, workers=2, backend="ray", shard_size=2)
    assert (res.generated, res.kept) == (6, 0)
    assert tree_bytes(remote) == tree_bytes(local)
    assert ray.is_initialized()  # the runner leaves a Ray instance it did not start alone
    # Resume through Ray too: drop two scenes and the manifest, run again.
    (remote / io.MANIFEST).unlink()
    shutil.rmtree(remote / io.SCENES_DIR / "000001")
    shutil.rmtree(remote / io.SCENES_DIR / "000004")
    res = gen(remote, 6, workers=2, backend="ray")
    assert (res.generated, res.kept) == (2, 4)
    assert tree_bytes(remote) == tree_bytes(local)


def test_an_error_in_a_ray_task_reaches_the_caller(local_ray, tmp_path):
    with pytest.raises(ConfigError, match="planted failure"):
        gen(tmp_path / "fail", 3, spec(FakeCfg(fail_on=1)), workers=2, backend="ray", shard_size=1)


@pytest.mark.slow
def test_ray_and_local_agree_with_the_pybullet_generator(local_ray, tmp_path):
    from parceldata.cli import main

    base = ["generate", "--scenes", "3", "--seed", "2", "--preset", "tiny", "--workers", "2", "--shard-size", "1"]
    assert main([*base, "--out", str(tmp_path / "local")]) == 0
    assert main([*base, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    assert tree_bytes(tmp_path / "ray") == tree_bytes(tmp_path / "local")
