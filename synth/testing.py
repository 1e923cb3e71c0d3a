"""Test doubles and small scene builders for the generator, shared by the test suite and by users'
own tests (importable as ``parceldata.synth.testing``).

* :func:`fake_scene`, an analytic scene function with the signature of
  :func:`parceldata.synth.scene.generate_scene` (exact ray casting through
  :func:`parceldata.testing.make_toy_scene`, no PyBullet), so that the runner can be driven fast and
  independently of the simulator. Its ``MODULE:FUNCTION`` path is :data:`FAKE`; it is importable in
  the runner's fork server because it lives in the installed package.
* :func:`box_parcel` and :func:`camera_scene`, hand-placed scene specs for the simulator tests.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from parceldata.synth import runner
from parceldata.synth.config import load_config
from parceldata.synth.spec import CameraSpec, ParcelSpec, SceneSpec, ShapeSpec, SupportSpec, TextureSpec, sample_light

from parceldata import camera as cam
from parceldata import io, testing
from parceldata.errors import ConfigError
from parceldata.schema import SimInfo

FRACTIONS = {"train": 0.6, "val": 0.2, "test": 0.2}


# ---------------------------------------------------------------------- the fake generator ---

@dataclass(frozen=True)
class FakeCfg:
    n_boxes: int = 3
    size: tuple[int, int] = (160, 120)
    fail_on: int = -1  # index whose scene raises ConfigError
    crash_on: int = -1  # index whose worker dies hard


@dataclass(frozen=True)
class FakeGenerated:
    scene: object
    arrays: io.SceneArrays
    resamples: int


def fake_scene(cfg: Any, *, scene_id: str, split: str, seed: int) -> FakeGenerated:
    """A pure function of (cfg, seed), like parceldata.synth.scene.generate_scene; resamples = seed % 3.

    ``PARCELDATA_FAKE_DELAY`` (seconds) slows each scene down, for the interruption tests."""
    delay = float(os.environ.get("PARCELDATA_FAKE_DELAY", "0"))
    if delay:
        time.sleep(delay)
    if hasattr(cfg, "image"):  # a real GeneratorConfig, when driven through the CLI
        size, n = (cfg.image.width, cfg.image.height), cfg.parcels.count[0]
        fail_on = crash_on = -1
    else:
        size, n, fail_on, crash_on = cfg.size, cfg.n_boxes, cfg.fail_on, cfg.crash_on
    if int(scene_id) == fail_on:
        raise ConfigError("planted failure", field="fake.fail_on")
    if int(scene_id) == crash_on:
        os._exit(3)
    scene, arrays = testing.make_toy_scene(scene_id, np.random.default_rng(seed), size=size, n_boxes=n,
                                           split=split, seed=seed)
    # make_toy_scene may list a hidden (unlabelled) box as support; keep the ids that exist.
    ids = {p.instance_id for p in scene.parcels}
    parcels = tuple(dataclasses.replace(p, support=tuple(i for i in p.support if i == 0 or i in ids) or (0,))
                    for p in scene.parcels)
    r = seed % 3
    scene = dataclasses.replace(scene, parcels=parcels, sim=SimInfo(attempts=1 + r, settle_steps=100))
    return FakeGenerated(scene, arrays, r)


FAKE = f"{__name__}:fake_scene"


def spec(cfg: FakeCfg | None = None, seed: int = 5, **config: Any) -> runner.RunSpec:
    """The run spec of a fake run of ``cfg``."""
    cfg = cfg or FakeCfg()
    return runner.RunSpec(cfg=cfg, config={"n_boxes": cfg.n_boxes, **config}, base_seed=seed,
                          split_fractions=FRACTIONS, name="fake")


def gen(out: Path, n: int, sp: runner.RunSpec | None = None, **kw: Any) -> runner.RunResult:
    """Run the fake generator quietly (one worker unless told)."""
    kw.setdefault("workers", 1)
    return runner.generate_dataset(out, sp or spec(), n, scene_fn=FAKE, progress=False, log=lambda m: None, **kw)


def tree_bytes(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones included) -> its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


# ------------------------------------------------------------------- hand-placed scene specs ---

TEX = TextureSpec(seed=1, material="cardboard", base_rgb=(0.7, 0.5, 0.3), tape=False, tape_rgb=(1, 1, 1),
                  label=True, logo=False, logo_rgb=(1, 0, 0))


def box_parcel(iid: int, size: tuple[float, float, float], pos: tuple[float, float, float],
               quat: tuple[float, float, float, float] = (0, 0, 0, 1), mass_kg: float = 1.0) -> ParcelSpec:
    """A plain cardboard box of ``size`` (m) at ``pos`` (m, world) with orientation ``quat`` (xyzw)."""
    return ParcelSpec(instance_id=iid, category="box", shape=ShapeSpec("box", size), texture=TEX, mass_kg=mass_kg,
                      friction=0.6, restitution=0.0, position=pos, quaternion_xyzw=quat)


def camera_scene(parcels: list[ParcelSpec], width: int = 160, height: int = 120, tilt: float = 0.0) -> SceneSpec:
    """A platform scene of ``parcels`` seen from 0.9 m by a 45-degree camera tilted by ``tilt`` degrees."""
    K = cam.intrinsics_from_fov(width, height, 45.0)
    T = cam.look_at(np.array([0.3 * np.sin(np.radians(tilt)), 0.0, 0.3 * np.cos(np.radians(tilt))]) * 3,
                    np.zeros(3), up=(1.0, 0.0, 0.0))
    c = CameraSpec(model="custom", K=tuple(map(tuple, K)), width=width, height=height,
                   T_world_cam=tuple(map(tuple, T)), tilt_deg=tilt, near_m=0.05, far_m=5.0)
    support = SupportSpec("platform", (), 0.0, (-1.0, -1.0), (1.0, 1.0), 0.0)
    light = sample_light(load_config("tiny"), np.random.default_rng(0))
    return SceneSpec("pile", "default", support, tuple(parcels), c, light, 0.0)
