"""One installed import name: the wheel holds only `parceldata`, and the CLI ignores a user's own
`synth.py`, `eval.py` and `models/` in the working folder."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]  # the repository


def test_wheel_has_one_top_level_name(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("parceldata", "synth", "eval", "models"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path / "dist"),
                        str(src)], capture_output=True, text=True, timeout=280)
    if r.returncode != 0:
        pytest.fail(f"pip wheel failed:\n{r.stdout}\n{r.stderr}")
    assert "deprecated" not in r.stdout + r.stderr, r.stdout + r.stderr  # e.g. a TOML-table licence
    (wheel,) = (tmp_path / "dist").glob("parceldata-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    meta = next(zipfile.ZipFile(wheel).read(n).decode() for n in names if n.endswith(".dist-info/METADATA"))
    assert "License-Expression: Apache-2.0" in meta  # an SPDX string
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"parceldata"}, tops
    # the subpackages and their data travel inside parceldata/
    assert "parceldata/synth/runner.py" in names
    assert "parceldata/eval/evaluate.py" in names
    assert "parceldata/models/__init__.py" in names
    assert "parceldata/synth/presets/tiny.yaml" in names
    top_level = [n for n in names if n.endswith("top_level.txt")]
    if top_level:
        assert zipfile.ZipFile(wheel).read(top_level[0]).decode().split() == ["parceldata"]


def test_cli_ignores_a_users_synth_eval_and_models(tmp_path):
    (tmp_path / "synth.py").write_text("raise SystemExit('SHADOWED: synth.py')\n")
    (tmp_path / "eval.py").write_text("raise SystemExit('SHADOWED: eval.py')\n")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "__init__.py").write_text("raise SystemExit('SHADOWED: models/')\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["RERUN_ANALYTICS"] = "0"
    r = subprocess.run([sys.executable, "-m", "parceldata", "generate", "--out", "d", "--scenes", "1",
                        "--preset", "tiny", "--workers", "1"], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=280)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SHADOWED" not in r.stdout + r.stderr
    assert "pybullet build time" not in r.stdout + r.stderr  # the banner would split the progress bar
    r = subprocess.run([sys.executable, "-m", "parceldata", "validate", "d"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
