import os
import warnings
from pathlib import Path

import pytest

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")
warnings.filterwarnings("ignore", message=".*Pydantic.*")

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def toy_dataset(tmp_path_factory):
    """A small valid analytic dataset (3 scenes of 160x120), shared read-only by tests."""
    from parceldata.testing import make_toy_dataset

    return make_toy_dataset(tmp_path_factory.mktemp("toy") / "toy", n_scenes=3, seed=0)


@pytest.fixture
def one_torch_thread():
    """Torch on one thread for the test (then as it was): the 2-core machine runs tests in parallel with
    other work, and one thread makes CPU results and timings repeatable. Modules opt in with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def toy_copy(toy_dataset, tmp_path):
    """A private copy of the toy dataset that a test may damage."""
    import shutil

    dst = tmp_path / "toy"
    shutil.copytree(toy_dataset, dst)
    return dst


@pytest.fixture
def rerun_cli():
    """Run the rerun CLI (`rerun rrd verify`, `rerun rrd print`): a function of its arguments that returns
    the CompletedProcess; the test skips where the CLI is not installed. Analytics stay off."""
    import importlib.util
    import shutil
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("rerun")
    if exe.exists():
        cmd = [str(exe)]
    elif importlib.util.find_spec("rerun_cli") is not None:  # the CLI's wheel, when its script is elsewhere
        cmd = [sys.executable, "-m", "rerun_cli"]
    elif shutil.which("rerun"):
        cmd = [shutil.which("rerun")]
    else:
        pytest.skip("the rerun CLI is not installed")

    def run(*args):
        env = {**os.environ, "RERUN_ANALYTICS": "0"}
        return subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, env=env, timeout=120)

    return run
