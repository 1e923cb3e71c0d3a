"""Labels v2 audit (issue 9): checks a dataset's labels against independent projections of the parcels'
poses and sizes, not against the label code.

For every parcel with a pose, its sorting face (the face whose outward normal points most up in the
world) is rebuilt from ``pose_world`` and ``size_m`` (for soft parcels lying flat, the top face of
their box: the sheet's seam rectangle, a close bound) and projected through the scene's camera:
- **grasp frame** (boxes): the 3-D picking-rectangle corners nearest the labelled P1 and P2 give the direction
  P1->P2 on the face; the share of grasps whose frame x (from ``euler_deg``) runs along it (within
  ``--tol-deg``) is reported;
- **faces cut by the image border**: a face with a projected corner outside the image is cut; the
  share of those whose occlusion degree counts the cut (it is below visible face pixels / in-image
  face pixels, version 1's ratio) is reported, with how many would read as fully visible under
  version 1; for boxes, whose rebuilt face is exact, also how many have occlusion degree = visible
  face pixels / the projected face's whole (shoelace) area within 0.01;
- the largest |slope(P1->P2)| and |slope(P4->P3)|, and how far grasp points lie from the sorting position.

    .venv/bin/python benchmarks/labels_v2.py DATASET [--tol-deg 5] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from parceldata import io, masks  # noqa: E402


def _box_top_face(T: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 3) world corners of the box face whose outward normal points most up, and that normal."""
    R = T[:3, :3]
    best = max(((a, s) for a in range(3) for s in (1, -1)), key=lambda e: e[1] * R[2, e[0]])
    a, s = best
    b, c = [k for k in range(3) if k != a]
    half = size / 2
    corners = []
    for sb, sc in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        p = np.zeros(3)
        p[a], p[b], p[c] = s * half[a], sb * half[b], sc * half[c]
        corners.append(T[:3, :3] @ p + T[:3, 3])
    return np.array(corners), s * R[:, a]


def _sorting_face_is_top(p, T: np.ndarray) -> bool:
    """Boxes: always (the rebuilt face is the labelled one). Soft parcels: their sorting sheet is one
    of the parcel's +-z faces; the box approximation of it holds when the parcel's z axis is the one
    nearest world up (a pillow on its side has no +-z sheet facing up)."""
    if p.category == "box":
        return True
    return int(np.argmax(np.abs(T[2, :3]))) == 2


def _project(p_world: np.ndarray, T_world_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Tcw = np.linalg.inv(T_world_cam)
    pc = p_world @ Tcw[:3, :3].T + Tcw[:3, 3]
    uv = pc[:, :2] / pc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv, pc


def _slope(a: np.ndarray, b: np.ndarray) -> float:
    du, dv = b[0] - a[0], b[1] - a[1]
    return float("inf") if du == 0 else abs(dv / du)


def audit(root: Path, tol_deg: float = 5.0, scale: float = 0.5) -> dict:
    ds = io.Dataset(root)
    frames = along = 0
    cut = cut_counted = cut_v1_full = cut_box = cut_box_exact = 0
    slopes: list[float] = []
    grasp_off: list[float] = []
    for sid in ds.scene_ids:
        scene = ds.scene(sid)
        K = np.asarray(scene.camera.K)
        T_wc = np.asarray(scene.camera.T_world_cam)
        w, h = scene.camera.width, scene.camera.height
        for p in scene.parcels:
            if p.keypoints is not None:
                kp = np.array([[k.u, k.v] for k in p.keypoints])
                slopes += [_slope(kp[0], kp[1]), _slope(kp[3], kp[2])]
                if p.grasp is not None and p.sorting_position_px is not None:
                    grasp_off.append(float(np.hypot(*(np.asarray(p.grasp.point_px) - p.sorting_position_px))))
            if p.pose_world is None or p.size_m is None or p.keypoints is None:
                continue
            corners_w, _ = _box_top_face(np.asarray(p.pose_world), np.asarray(p.size_m))
            rect_w = corners_w.mean(axis=0) + scale * (corners_w - corners_w.mean(axis=0))
            rect_uv, rect_c = _project(rect_w, T_wc, K)
            if p.category == "box" and p.grasp is not None and p.grasp.euler_deg is not None:
                i1 = int(np.argmin(np.linalg.norm(rect_uv - kp[0], axis=1)))
                i2 = int(np.argmin(np.linalg.norm(rect_uv - kp[1], axis=1)))
                d = rect_c[i2] - rect_c[i1]
                x = Rotation.from_euler("xyz", p.grasp.euler_deg, degrees=True).as_matrix()[:, 0]
                cos = float(x @ d / np.linalg.norm(d))
                frames += 1
                along += int(cos >= np.cos(np.radians(tol_deg)))
            face_uv, _ = _project(corners_w, T_wc, K)
            outside = (face_uv[:, 0] < -0.5) | (face_uv[:, 0] > w - 0.5) | (face_uv[:, 1] < -0.5) | \
                (face_uv[:, 1] > h - 0.5)
            if outside.any() and p.occlusion_degree is not None and p.sorting_face is not None \
                    and _sorting_face_is_top(p, np.asarray(p.pose_world)):
                x_, y_ = face_uv[:, 0], face_uv[:, 1]
                whole = 0.5 * abs(float(x_ @ np.roll(y_, -1) - y_ @ np.roll(x_, -1)))
                vis = int(masks.decode(p.sorting_face.visible).sum())
                inside = int(masks.decode(p.sorting_face.complete).sum()) if p.sorting_face.complete else 0
                cut += 1
                # The cut counts when the denominator exceeds the in-image face: occ < visible / inside.
                counted = (p.occlusion_degree < vis / inside - 1e-9) if vis > 0 and inside > 0 else \
                    (p.sorting_face.complete_area_px or 0) > inside
                cut_counted += int(counted)
                cut_v1_full += int(inside > 0 and vis / inside >= 0.999)
                if p.category == "box":  # the rebuilt face is exact: occ must equal visible / whole area
                    cut_box += 1
                    cut_box_exact += int(abs(p.occlusion_degree - vis / max(whole, 1e-9)) <= 0.01)
    return {
        "dataset": str(root), "scenes": len(ds.scene_ids),
        "grasp_frames_checked": frames, "grasp_x_along_p1p2": along,
        "grasp_x_along_p1p2_share": along / frames if frames else None, "tol_deg": tol_deg,
        "cut_faces": cut, "cut_faces_counting_the_cut": cut_counted,
        "cut_faces_counting_the_cut_share": cut_counted / cut if cut else None,
        "cut_faces_fully_visible_by_v1_rule": cut_v1_full,
        "cut_box_faces": cut_box, "cut_box_faces_occlusion_equal_visible_over_whole_area": cut_box_exact,
        "max_abs_slope_p1p2_p4p3": max(slopes) if slopes else None,
        "edges_with_abs_slope_over_1": int(sum(x > 1.0 for x in slopes)), "edges": len(slopes),
        "grasp_points_over_5px_from_sorting_position": int(sum(g > 5 for g in grasp_off)),
        "grasps": len(grasp_off),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--tol-deg", type=float, default=5.0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    res = audit(args.dataset, args.tol_deg)
    text = json.dumps(res, indent=2)
    print(text)
    if args.out:
        io.atomic_write_json(args.out, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
