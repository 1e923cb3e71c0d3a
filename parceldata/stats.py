"""Dataset statistics: counts per category, parcels per scene, the occlusion-degree histogram, the
pickable share and the depth range, as a Markdown table, a JSON file and PNG plots (matplotlib Agg)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from parceldata import io
from parceldata.progress import progress
from parceldata.schema import CATEGORIES

OCC_BINS = np.linspace(0.0, 1.0, 11)


def collect(root: str | Path, split: str | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(parcels table, scenes table) of a dataset: one row per parcel / per scene.

    Depth columns are in millimetres over the pixels with a reading (NaN where a scene has no depth).
    """
    ds = io.Dataset(root)
    prow, srow = [], []
    for sid in progress(ds.split(split) if split else ds.scene_ids, desc="stats", unit="scene"):
        s = ds.scene(sid)
        for p in s.parcels:
            prow.append({"scene_id": sid, "split": s.split, "category": p.category, "area": p.area,
                         "occlusion_degree": p.occlusion_degree, "pickable": p.pickable})
        d = None
        if s.files.depth is not None:
            d = ds.arrays(s, need=("depth",)).depth
        valid = d[d > 0] if d is not None else np.zeros(0)
        srow.append({"scene_id": sid, "split": s.split, "layout": s.conditions.layout, "suite": s.conditions.suite,
                     "parcels": len(s.parcels),
                     "depth_min_mm": float(valid.min()) if valid.size else np.nan,
                     "depth_p01_mm": float(np.percentile(valid, 1)) if valid.size else np.nan,
                     "depth_p99_mm": float(np.percentile(valid, 99)) if valid.size else np.nan,
                     "depth_max_mm": float(valid.max()) if valid.size else np.nan,
                     "depth_valid_share": float(valid.size / d.size) if d is not None and d.size else np.nan})
    cols = ["scene_id", "split", "category", "area", "occlusion_degree", "pickable"]
    return pd.DataFrame(prow, columns=cols), pd.DataFrame(srow)


def summarise(parcels: pd.DataFrame, scenes: pd.DataFrame) -> dict[str, Any]:
    occ = parcels["occlusion_degree"].dropna().to_numpy(dtype=float)
    hist, _ = np.histogram(occ, bins=OCC_BINS)
    per_scene = scenes["parcels"].to_numpy(dtype=int) if len(scenes) else np.zeros(0, int)
    has_depth = scenes["depth_min_mm"].notna() if len(scenes) else pd.Series([], dtype=bool)

    def _num(x: Any) -> float | None:
        return None if x is None or not np.isfinite(x) else float(x)

    return {
        "scenes": int(len(scenes)), "parcels": int(len(parcels)),
        "per_split": {k: int(v) for k, v in scenes["split"].value_counts().sort_index().items()} if len(scenes) else {},
        "per_category": {c: int((parcels["category"] == c).sum()) for c in CATEGORIES},
        "parcels_per_scene": {"min": int(per_scene.min()) if per_scene.size else 0,
                              "mean": float(per_scene.mean()) if per_scene.size else 0.0,
                              "max": int(per_scene.max()) if per_scene.size else 0},
        "occlusion_degree_hist": {"bins": OCC_BINS.round(2).tolist(), "counts": hist.tolist(),
                                  "absent": int(parcels["occlusion_degree"].isna().sum())},
        "pickable_share": float(parcels["pickable"].mean()) if len(parcels) else 0.0,
        "depth_mm": {"scenes_with_depth": int(has_depth.sum()),
                     "min": _num(scenes["depth_min_mm"].min()) if has_depth.any() else None,
                     "p01": _num(scenes["depth_p01_mm"].median()) if has_depth.any() else None,
                     "p99": _num(scenes["depth_p99_mm"].median()) if has_depth.any() else None,
                     "max": _num(scenes["depth_max_mm"].max()) if has_depth.any() else None,
                     "valid_share": _num(scenes["depth_valid_share"].mean()) if has_depth.any() else None},
    }


def markdown(summary: dict[str, Any], name: str) -> str:
    s = summary
    lines = [f"# Statistics of `{name}`", "", "| quantity | value |", "| --- | --- |",
             f"| scenes | {s['scenes']} |", f"| parcels | {s['parcels']} |"]
    for k, v in s["per_split"].items():
        lines.append(f"| scenes in {k} | {v} |")
    for c, v in s["per_category"].items():
        lines.append(f"| parcels: {c} | {v} |")
    pps = s["parcels_per_scene"]
    lines.append(f"| parcels per scene (min / mean / max) | {pps['min']} / {pps['mean']:.2f} / {pps['max']} |")
    lines.append(f"| pickable share | {s['pickable_share']:.3f} |")
    d = s["depth_mm"]
    if d["scenes_with_depth"]:
        lines.append(f"| depth range, mm (min / median p1 / median p99 / max) | {d['min']:.0f} / {d['p01']:.0f} / "
                     f"{d['p99']:.0f} / {d['max']:.0f} |")
        lines.append(f"| depth pixels with a reading | {d['valid_share']:.3f} |")
    else:
        lines.append("| depth | absent (no scene has depth) |")
    h = s["occlusion_degree_hist"]
    lines += ["", "Occlusion degree (visible / complete sorting-face pixels):", "", "| bin | parcels |",
              "| --- | --- |"]
    for lo, hi, c in zip(h["bins"][:-1], h["bins"][1:], h["counts"]):
        lines.append(f"| [{lo:.1f}, {hi:.1f}{']' if hi == 1.0 else ')'} | {c} |")
    if h["absent"]:
        lines.append(f"| absent | {h['absent']} |")
    return "\n".join(lines) + "\n"


def plots(parcels: pd.DataFrame, scenes: pd.DataFrame, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    files = []

    def counts_axis(axis: Any) -> None:
        axis.set_major_locator(MaxNLocator(integer=True))  # counts of things: no 2.5-parcel ticks

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=100, metadata={"Software": None})
        plt.close(fig)
        files.append(out / name)

    fig, ax = plt.subplots(figsize=(5, 3))
    counts = [int((parcels["category"] == c).sum()) for c in CATEGORIES]
    ax.bar(list(CATEGORIES), counts, color="tab:blue", width=0.7)
    counts_axis(ax.yaxis)
    ax.set_ylabel("parcels")
    ax.set_title("parcels per category")
    save(fig, "categories.png")

    fig, ax = plt.subplots(figsize=(5, 3))
    n = scenes["parcels"].to_numpy(dtype=int) if len(scenes) else np.zeros(0, int)
    ax.hist(n, bins=np.arange(-0.5, (n.max() if n.size else 0) + 1.5, 1.0), color="tab:green", rwidth=0.8)
    counts_axis(ax.xaxis)
    counts_axis(ax.yaxis)
    ax.set_xlabel("parcels in the scene")
    ax.set_ylabel("scenes")
    ax.set_title("parcels per scene")
    save(fig, "parcels_per_scene.png")

    fig, ax = plt.subplots(figsize=(5, 3))
    ax.hist(parcels["occlusion_degree"].dropna().to_numpy(dtype=float), bins=OCC_BINS, color="tab:orange",
            rwidth=0.85)
    counts_axis(ax.yaxis)
    ax.set_xlabel("occlusion degree: visible / complete face (1 = fully visible)")
    ax.set_ylabel("parcels")
    ax.set_title("occlusion degree")
    save(fig, "occlusion_degree.png")

    fig, ax = plt.subplots(figsize=(5, 3))
    has = scenes.dropna(subset=["depth_min_mm"]) if len(scenes) else scenes
    if len(has):
        x = np.arange(len(has))
        ax.vlines(x, has["depth_min_mm"], has["depth_max_mm"], color="lightgray", label="min-max")
        ax.vlines(x, has["depth_p01_mm"], has["depth_p99_mm"], color="tab:purple", lw=3, label="p1-p99")
        ax.legend()
        ids = has["scene_id"].astype(str).tolist()
        step = max(1, int(np.ceil(len(ids) / 12)))  # at most ~12 readable labels
        ax.set_xticks(x[::step], ids[::step], rotation=45, ha="right", fontsize=7)
    else:
        ax.text(0.5, 0.5, "no depth", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("scene id")
    ax.set_ylabel("depth (mm)")
    ax.set_title("depth range per scene")
    save(fig, "depth_range.png")
    return files


def write_stats(root: str | Path, out: str | Path | None = None, split: str | None = None) -> dict[str, Any]:
    """Compute and write ``stats.md``, ``stats.json`` and the PNG plots to ``out`` (default ROOT/stats)."""
    root = Path(root)
    name = io.read_manifest(root).name  # first: a wrong path must not leave a stats/ folder behind
    out = Path(out) if out is not None else root / "stats"
    out.mkdir(parents=True, exist_ok=True)
    parcels, scenes = collect(root, split)
    summary = summarise(parcels, scenes)
    io.atomic_write_bytes(out / "stats.md", markdown(summary, name).encode())
    io.atomic_write_bytes(out / "stats.json", (json.dumps(summary, indent=1) + "\n").encode())
    files = plots(parcels, scenes, out)
    return {"summary": summary, "files": [out / "stats.md", out / "stats.json", *files]}
