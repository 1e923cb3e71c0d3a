"""Depth noise per camera model on a rendered flat box face, beside each model's formula (issue 9, §5).

For each camera model (``kinect_v1``, ``kinect_v2``, ``realsense_d435``) and each distance, one
box (500 x 500 mm face, plain paper texture) is rendered top-down with PyBullet through
``parceldata.synth.sim.Simulator`` at 640x480 with the model's field of view; the clean depth goes
through ``parceldata.synth.sensor.sensor_depth`` with the default config and the scene's camera model.
The std of (sensor - clean) over the face's pixels, 10 px away from its edges, is printed beside:

- ``formula``: the model's axial sigma_z at normal incidence (kinect_v1: Nguyen et al. 2012;
  kinect_v2: Fankhauser et al. 2015; realsense_d435: z^2 * subpixel / (f * baseline), Intel);
- ``expected``: the formula plus the output's quantisation (Kinect v1's 1/8-pixel disparity grid,
  integrated over its levels; 1 mm rounding, +1/12 mm^2, for the other two).

Usage::

    .venv/bin/python benchmarks/sensor_noise.py
    .venv/bin/python benchmarks/sensor_noise.py --distances 0.6 1.2 1.8 --json noise.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example:\n  python benchmarks/sensor_noise.py --distances 0.6 0.9 1.2 1.5 1.8")
    p.add_argument("--distances", type=float, nargs="+", default=[0.6, 0.9, 1.2, 1.5, 1.8],
                   help="camera-to-face distances in metres (default 0.6 0.9 1.2 1.5 1.8)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="also write the table to this JSON file")
    return p


def _quantised_std(z: float, sigma: float, fb: float, step: float) -> float:
    """Std of fb / (round(fb / Z / step) * step) for Z ~ N(z, sigma), summed over the disparity levels."""
    from scipy.special import ndtr

    k = np.arange(max(1, int(fb / (z + 8 * sigma) / step) - 2), int(fb / max(z - 8 * sigma, 0.05) / step) + 3)
    level = fb / (k * step)
    p = ndtr((fb / ((k - 0.5) * step) - z) / sigma) - ndtr((fb / ((k + 0.5) * step) - z) / sigma)
    mean = (p * level).sum() / p.sum()
    return float(np.sqrt((p * (level - mean) ** 2).sum() / p.sum()))


def _face_scene(model: str, z: float, width: int, height: int):
    from parceldata.synth.config import load_config
    from parceldata.synth.spec import (
        CameraSpec,
        ParcelSpec,
        SceneSpec,
        ShapeSpec,
        SupportSpec,
        TextureSpec,
        sample_light,
    )

    from parceldata import camera as cam

    top = 0.10
    tex = TextureSpec(seed=1, material="paper", base_rgb=(0.8, 0.78, 0.74), tape=False, tape_rgb=(0, 0, 0),
                      label=False, logo=False, logo_rgb=(0, 0, 0))
    box = ParcelSpec(instance_id=1, category="box", shape=ShapeSpec("box", (0.5, 0.5, top)), texture=tex,
                     mass_kg=1.0, friction=0.6, restitution=0.0, position=(0.0, 0.0, top / 2),
                     quaternion_xyzw=(0.0, 0.0, 0.0, 1.0))
    f = 0.5 * width / np.tan(np.deg2rad(cam.CAMERA_HFOV_DEG[model]) / 2)
    K = cam.intrinsics(f, f, (width - 1) / 2, (height - 1) / 2)
    T = cam.look_at(np.array([0.0, 0.0, top + z]), np.array([0.0, 0.0, 0.0]), up=(1.0, 0.0, 0.0))
    c = CameraSpec(model=model, K=tuple(map(tuple, K)), width=width, height=height,
                   T_world_cam=tuple(map(tuple, T)), tilt_deg=0.0, near_m=0.05, far_m=6.0)
    support = SupportSpec("platform", (), 0.0, (-1.0, -1.0), (1.0, 1.0), 0.0)
    light = sample_light(load_config(), np.random.default_rng(0))
    return SceneSpec("pile", "default", support, (box,), c, light, 0.0), K


def measure(distances: list[float], width: int, height: int, seed: int) -> list[dict]:
    import cv2
    from parceldata.synth.config import load_config
    from parceldata.synth.sensor import axial_sigma, sensor_depth
    from parceldata.synth.sim import Simulator

    from parceldata.camera import CAMERA_MODELS

    cfg = load_config()
    rows = []
    for m, model in enumerate(CAMERA_MODELS):
        for i, z in enumerate(distances):
            spec, K = _face_scene(model, z, width, height)
            with Simulator(cfg.physics, renderer=cfg.renderer) as sim:
                sim.build(spec, texture_px=cfg.parcels.texture_px, poses=None)
                render = sim.render(spec.camera, spec.light)
            face = cv2.erode((render.instances == 1).astype(np.uint8), np.ones((21, 21), np.uint8)) > 0
            rng = np.random.default_rng([seed, m, i])
            d = sensor_depth(render.depth_m, render.rgb, K, cfg.sensor, rng, model=model)
            ok = face & (d > 0)
            resid = (d - render.depth_m)[ok]
            sigma = float(axial_sigma(np.array(z), np.array(0.0), cfg.sensor, model=model, f_px=float(K[0, 0])))
            sec = cfg.sensor.model(model)
            if model == "kinect_v1" and sec.quantization == "disparity":
                expected = _quantised_std(z, sigma, sec.focal_baseline_px_m, sec.disparity_step_px)
            else:
                expected = float(np.sqrt(sigma ** 2 + 1e-6 / 12))
            rows.append({"model": model, "distance_m": z, "pixels": int(ok.sum()),
                         "measured_mm": float(resid.std() * 1000), "formula_mm": sigma * 1000,
                         "expected_mm": expected * 1000, "f_px": float(K[0, 0])})
    return rows


def main(args: argparse.Namespace) -> list[dict]:
    rows = measure(args.distances, args.width, args.height, args.seed)
    print(f"depth noise on a rendered flat box face, {args.width}x{args.height}, default sensor config "
          f"(std of sensor - clean depth over the face, mm)")
    print(f"{'model':15s} {'z [m]':>6s} {'f [px]':>7s} {'pixels':>7s} {'measured':>9s} {'formula':>8s} "
          f"{'expected':>9s} {'meas/exp':>9s}")
    for r in rows:
        print(f"{r['model']:15s} {r['distance_m']:6.2f} {r['f_px']:7.1f} {r['pixels']:7d} {r['measured_mm']:9.3f} "
              f"{r['formula_mm']:8.3f} {r['expected_mm']:9.3f} {r['measured_mm'] / r['expected_mm']:9.3f}")
    print("formula: kinect_v1 1.2 + 1.9 (z - 0.4)^2 mm (Nguyen et al. 2012); kinect_v2 1.5 - 0.5 z + 0.3 z^2 mm "
          "(Fankhauser et al. 2015); realsense_d435 z^2 * 0.08 / (f * 0.05 m) (Intel D400 tuning guide); "
          "expected adds the output quantisation")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return rows


if __name__ == "__main__":
    main(build_parser().parse_args())
