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
def toy_copy(toy_dataset, tmp_path):
    """A private copy of the toy dataset that a test may damage."""
    import shutil

    dst = tmp_path / "toy"
    shutil.copytree(toy_dataset, dst)
    return dst
