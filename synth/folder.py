"""The output folder of a generation run: identity checks, the lock and the resume check.

A folder is refused unless it is empty or holds a dataset (or an interrupted run) of this very
config; the run holds an exclusive ``flock`` on it while it writes; the finished scenes of an
interrupted run are kept only when their ``scene.json`` parses and carries the planned split and seed.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml
from parceldata.synth.plan import task_of
from parceldata.synth.shard import RunSpec, SceneSummary, resamples_of

from parceldata import io
from parceldata.errors import FormatError, ParcelDataError
from parceldata.schema import FORMAT_VERSION

STATE_FILE = ".generate.json"
CONFIG_FILE = "config.yaml"


def state_record(spec: RunSpec) -> dict[str, Any]:
    return {"what": "an interrupted `parceldata generate` run; run the same command again to finish it",
            "format_version": FORMAT_VERSION, "config_hash": spec.config_hash}


def refuse(out: Path, why: str) -> ParcelDataError:
    return ParcelDataError(f"{why}; refusing to mix two datasets in one folder", file=out,
                           hint="choose another --out, or delete the folder to start over")


def check_folder(out: Path, spec: RunSpec, n_scenes: int) -> None:
    """Refuse a folder that holds anything but a dataset or an interrupted run of this very config."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ParcelDataError("exists and is not a folder", file=out, hint="choose another --out")
    ours = spec.config_hash
    manifest_path = out / io.MANIFEST
    state_path = out / STATE_FILE
    known = False
    if manifest_path.exists():
        try:
            m = io.read_manifest(out)
        except FormatError as e:
            raise refuse(out, f"it holds a dataset.json that cannot be read ({e})") from None
        if m.source.kind != "synth":
            raise refuse(out, f"it holds a dataset made by '{m.source.kind}', not by generate")
        if m.source.config_hash != ours:
            raise refuse(out, f"it holds a dataset of another config ({m.source.config_hash[:19]}..., "
                               f"this run is {ours[:19]}...)")
        known = True
    if state_path.exists():
        try:
            st = io.read_json(state_path)
        except FormatError as e:
            raise refuse(out, f"its {STATE_FILE} cannot be read ({e})") from None
        h = st.get("config_hash") if isinstance(st, dict) else None
        if h != ours:
            raise refuse(out, f"it holds an interrupted run of another config ({str(h)[:19]}..., this run is "
                               f"{ours[:19]}...)")
        known = True
    config_path = out / CONFIG_FILE
    if config_path.exists():
        try:
            h = io.config_hash(yaml.safe_load(config_path.read_text(encoding="utf-8")))
        except (yaml.YAMLError, UnicodeDecodeError, ValueError, TypeError) as e:
            raise refuse(out, f"its {CONFIG_FILE} cannot be read ({e})") from None
        if h != ours:
            raise refuse(out, f"its {CONFIG_FILE} is of another config ({h[:19]}..., this run is {ours[:19]}...)")
        known = True
    if not known:
        others = sorted(p.name for p in out.iterdir() if not p.name.startswith(".tmp-"))
        if others:
            shown = ", ".join(others[:5]) + (", ..." if len(others) > 5 else "")
            raise refuse(out, f"it is not empty ({shown}) and holds no generate run")
    extra = [sid for sid in io.finished_scene_ids(out) if not (sid.isdigit() and int(sid) < n_scenes)]
    if extra:
        raise ParcelDataError(f"holds {len(extra)} scene(s) beyond --scenes {n_scenes} (e.g. {extra[0]})",
                              file=out / io.SCENES_DIR,
                              hint="pass a --scenes at least as large as the earlier run's, or use another --out")


def lock(out: Path) -> int:
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ParcelDataError("another `parceldata generate` is writing into this folder", file=out,
                              hint="wait for it to finish, or choose another --out") from None
    return fd


def config_yaml(spec: RunSpec) -> bytes:
    head = (f"# The resolved config of this dataset, as `parceldata generate` ran it.\n"
            f"# config_hash: {spec.config_hash}\n")
    return (head + yaml.safe_dump(spec.source_config, sort_keys=False, default_flow_style=False,
                                  allow_unicode=False, width=100)).encode()


def verify_finished(out: Path, n_scenes: int, splits: list[str], spec: RunSpec,
                     warn: Callable[[str], None]) -> tuple[bytearray, list[SceneSummary]]:
    """Check the finished scenes of an earlier run; returns done flags and their summaries."""
    done = bytearray(n_scenes)
    kept = []
    for sid in io.finished_scene_ids(out):
        i = int(sid)
        task = task_of(i, splits[i], spec)
        try:
            scene = io.load_scene_record(out, sid)
        except ParcelDataError as e:
            warn(f"scene {sid} from the earlier run is damaged and will be made again ({e})")
            continue
        if (scene.split, scene.seed) != (task.split, task.seed):
            raise refuse(out, f"scene {sid} has split {scene.split!r} and seed {scene.seed} but this run plans "
                               f"{task.split!r} and {task.seed}, so it belongs to another run")
        kept.append(SceneSummary.of(scene, resamples_of(scene)))
        done[i] = 1
    return done, kept
