"""Benchmark of the evaluation metrics (issue 4, "Performance").

Times, on synthetic in-memory data made from one seeded generator:
- the region metrics (dataset confusion matrix for PA / MIoU, plus TOP1) over N scenes of 640x480;
- the stability metric over P picks (seed 001 section 3.3), batched and per pick;
against a naive per-pixel (per-box) Python loop as the reference point. The naive region loop is
timed on a few scenes only and extrapolated to N, and is labelled so. Making the data is not timed.

    .venv/bin/python benchmarks/evaluate.py [--scenes 1000] [--naive-scenes 2] [--picks 100000] [--out F]

Target: 1,000 scenes' regions in <= 10 s on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from parceldata.eval import regions, stability, top1  # noqa: E402

H, W = 480, 640


def make_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A ground-truth regions map of 6-10 parcels (unpickable body, pickable face) and a noisy prediction."""
    gt = np.zeros((H, W), np.uint8)
    pred = np.zeros((H, W), np.uint8)
    for _ in range(int(rng.integers(6, 11))):
        h, w = int(rng.integers(60, 200)), int(rng.integers(80, 260))
        y, x = int(rng.integers(0, H - h)), int(rng.integers(0, W - w))
        dy, dx = (int(v) for v in rng.integers(-4, 5, 2))  # the prediction is off by a few pixels
        for m, oy, ox in ((gt, 0, 0), (pred, dy, dx)):
            y0, x0 = max(0, y + oy), max(0, x + ox)
            m[y0 : y + oy + h, x0 : x + ox + w] = 2
            m[y0 + h // 6 : y + oy + h - h // 6, x0 + w // 6 : x + ox + w - w // 6] = 1
    flip = rng.random((H, W)) < 0.02
    pred[flip] = rng.integers(0, 3, int(flip.sum())).astype(np.uint8)
    return gt, pred


def bench_regions(n: int, n_naive: int, rng: np.random.Generator) -> dict[str, float]:
    cm = np.zeros((3, 3), np.int64)
    t_cm = t_top1 = 0.0
    hits = []
    naive_s = 0.0
    naive_checked = 0
    for i in range(n):
        gt, pred = make_scene(rng)
        t0 = time.perf_counter()
        c = regions.confusion_matrix(gt, pred)
        t1 = time.perf_counter()
        hits.append(top1.top1_hit(pred == 1, gt == 1))
        t2 = time.perf_counter()
        cm += c
        t_cm += t1 - t0
        t_top1 += t2 - t1
        if i < n_naive:
            t3 = time.perf_counter()
            ref = regions.confusion_matrix_naive(gt, pred)
            naive_s += time.perf_counter() - t3
            assert np.array_equal(ref, c), "fast and naive confusion matrices differ"
            naive_checked += 1
    t0 = time.perf_counter()
    m = regions.region_metrics(cm)
    t_final = time.perf_counter() - t0
    return {
        "scenes": n,
        "confusion_s": t_cm,
        "top1_s": t_top1,
        "final_s": t_final,
        "regions_total_s": t_cm + t_top1 + t_final,
        "per_scene_ms": 1000 * (t_cm + t_top1 + t_final) / n,
        "naive_scenes_timed": naive_checked,
        "naive_per_scene_s": naive_s / max(1, naive_checked),
        "naive_extrapolated_s": naive_s / max(1, naive_checked) * n,
        "MIoU": m["MIoU"],
        "PA": m["PA"],
        "TOP1": top1.top1_precision(hits),
    }


def bench_stability(p: int, rng: np.random.Generator, m: int = 8) -> dict[str, float]:
    before = np.c_[rng.uniform(0, W - 150, (p * m, 2)), rng.uniform(20, 150, (p * m, 2))].reshape(p, m, 4)
    moved = rng.random((p, m, 1)) < 0.2
    after = before + rng.normal(0, 8, before.shape) * moved
    others = np.ones((p, m), bool)
    others[:, 0] = False  # slot 0 is the picked parcel
    present = rng.random((p, m)) < 0.97
    dicts = [
        (
            {j: before[i, j].tolist() for j in range(m)},
            {j: after[i, j].tolist() for j in range(m) if present[i, j] or j == 0},
        )
        for i in range(p)
    ]
    t0 = time.perf_counter()
    batch = stability.pick_stability_batch(before, after, others, present)
    t_batch = time.perf_counter() - t0
    t0 = time.perf_counter()
    per_pick = [stability.pick_stability(b, a, picked=0) for b, a in dicts]
    t_pick = time.perf_counter() - t0
    t0 = time.perf_counter()
    naive = [stability.pick_stability_naive(b, a, picked=0) for b, a in dicts]
    t_naive = time.perf_counter() - t0
    assert np.allclose(batch, per_pick) and np.allclose(batch, naive)
    return {
        "picks": p,
        "parcels_per_pick": m,
        "batched_s": t_batch,
        "per_pick_numpy_s": t_pick,
        "naive_python_s": t_naive,
        "stability_map": float(np.nanmean(batch)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=1000)
    ap.add_argument("--naive-scenes", type=int, default=2, help="scenes the per-pixel loop is timed on")
    ap.add_argument("--picks", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="write the figures as JSON")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    r = bench_regions(args.scenes, args.naive_scenes, rng)
    s = bench_stability(args.picks, rng)
    env = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
    }
    print(f"environment: {env}")
    print(
        f"regions, {r['scenes']} scenes of {W}x{H}: {r['regions_total_s']:.2f} s "
        f"({r['per_scene_ms']:.2f} ms/scene: confusion matrix {r['confusion_s']:.2f} s, "
        f"TOP1 {r['top1_s']:.2f} s)"
        f"  target <= 10 s: {'met' if r['regions_total_s'] <= 10 else 'MISSED'}"
    )
    print(
        f"  naive per-pixel loop: {r['naive_per_scene_s']:.2f} s/scene on {r['naive_scenes_timed']} scenes, "
        f"EXTRAPOLATED to {r['scenes']} scenes: {r['naive_extrapolated_s']:.0f} s "
        f"(x{r['naive_extrapolated_s'] / max(r['confusion_s'], 1e-9):.0f} slower than the confusion matrix)"
    )
    print(f"  sanity: PA {r['PA']:.4f}, MIoU {r['MIoU']:.4f}, TOP1 {r['TOP1']:.4f}")
    print(
        f"stability, {s['picks']} picks x {s['parcels_per_pick']} parcels: batched {s['batched_s']:.3f} s, "
        f"per pick (numpy) {s['per_pick_numpy_s']:.2f} s, naive Python loop {s['naive_python_s']:.2f} s; "
        f"stability_map {s['stability_map']:.4f}"
    )
    if args.out:
        args.out.write_text(json.dumps({"environment": env, "regions": r, "stability": s}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
