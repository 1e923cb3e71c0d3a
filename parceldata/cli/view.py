"""`parceldata view`: a rerun recording of a dataset (file, web viewer or native viewer), optionally
with a model's predictions matched against the ground truth."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from parceldata.cli._common import add_command, progress

EXAMPLE = """\
parceldata view data/tiny --rrd data/tiny.rrd      # save a recording
parceldata view data/tiny --scene 000003 --web    # serve the web viewer on localhost
parceldata view data/tiny --pred runs/pred.json --regions runs/regions --rrd pred.rrd
rerun data/tiny.rrd                               # open a saved recording"""


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "view", "show a dataset in rerun: RGB, depth, point cloud, masks, regions, boxes, "
                    "keypoints, grasps and 3-D boxes on a 'scene' timeline; with --pred, a model's "
                    "predictions beside the ground truth", EXAMPLE)
    p.add_argument("dir", type=Path, help="ParcelData dataset folder")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--scene", action="append", default=None, metavar="ID", help="scene id (repeatable)")
    which.add_argument("--all", action="store_true", help="every scene (the default)")
    p.add_argument("--split", default=None, help="only this split's scenes")
    p.add_argument("--pred", type=Path, default=None, metavar="PRED.json",
                   help="COCO results file (image ids of `parceldata export coco`): predicted boxes, masks, "
                   "keypoints and grasps under pred/, matched to the ground truth at IoU 0.5")
    p.add_argument("--regions", type=Path, default=None, metavar="DIR",
                   help="folder of predicted region maps <image_id>.png (0/1/2), shown under pred/regions")
    p.add_argument("--score-threshold", type=float, default=0.5,
                   help="show and match predictions with at least this score (default 0.5, as evaluate)")
    p.add_argument("--match-iou", choices=("bbox", "segm"), default="bbox",
                   help="IoU the matching uses: boxes (default, as evaluate's P/R/F1) or masks")
    p.add_argument("--long-labels", action="store_true",
                   help="write category, occlusion, pickability and errors into the labels (default: "
                   "instance ids only; the details show on hover)")
    p.add_argument("--rrd", type=Path, default=None, help="save the recording to this .rrd file")
    p.add_argument("--web", action="store_true", help="serve the web viewer on localhost (Ctrl-C stops)")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port (default 9090)")
    p.add_argument("--grpc-port", type=int, default=9876, help="port of the data server --web starts "
                   "(default 9876)")
    p.add_argument("--point-stride", type=int, default=2, help="log every N-th depth pixel as a 3-D point")
    return p


def _has_display() -> bool:
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def read_predictions(ds: Any, pred: Path | None, regions: Path | None, image_ids: dict[str, int],
                     shown: list[str]) -> tuple[dict[int, list[dict[str, Any]]], Callable[[int], Any] | None]:
    """The one place that reads prediction files: results by image id, and a region-map reader.

    Uses the strict predictions reader, so a bad file fails with its entry and field named.
    """
    from parceldata.formats import predictions as reader
    from parceldata.schema import CATEGORIES

    sizes = {image_ids[sid]: (s.camera.width, s.camera.height) for sid in ds.scene_ids for s in [ds.scene(sid)]}
    by_image: dict[int, list[dict[str, Any]]] = {}
    if pred is not None:
        for e in reader.read_predictions(pred, images=sizes, category_ids=set(range(1, len(CATEGORIES) + 1))):
            by_image.setdefault(e["image_id"], []).append(e)
    if regions is None:
        return by_image, None
    paths = reader.region_prediction_paths(regions, {image_ids[s]: sizes[image_ids[s]] for s in shown},
                                           known_ids=set(sizes))
    return by_image, lambda image_id: reader.read_region_prediction(paths[image_id], *sizes[image_id])


def match_scene(scene: Any, preds: list[dict[str, Any]], depth_m: np.ndarray | None, *, iou_type: str = "bbox"
                ) -> tuple[list[dict[str, Any]], list[Any], list[int]]:
    """Match one scene's predictions to its parcels with evaluate's greedy rule at IoU 0.5.

    Returns the predictions (a grasp without ``point_cam`` lifted with the depth, as evaluate does),
    one ``PredMatch`` or ``None`` (a false detection) per prediction, and the missed instance ids.
    """
    from pycocotools import mask as mask_utils

    from parceldata import masks
    from parceldata.errors import FormatError
    from parceldata.eval import detection, grasp, keypoints
    from parceldata.schema import CATEGORIES
    from parceldata.viz.rerun_log import PredMatch

    def rle(seg: Any) -> dict[str, Any]:
        return {"size": list(seg["size"]), "counts": seg["counts"].encode("ascii")}

    K = np.asarray(scene.camera.K, np.float64)
    gts = [p for p in scene.parcels if p.area > 0]
    out_preds = []
    for e in preds:
        g = e.get("grasp")
        if g and g.get("point_cam") is None and depth_m is not None:
            p3 = grasp.lift_pixel(np.asarray(g["point_px"]), depth_m, K, window=0)
            if p3 is not None:
                e = {**e, "grasp": {**g, "point_cam": [float(x) for x in p3]}}
        out_preds.append(e)
    if iou_type == "segm" and any("segmentation" not in e for e in out_preds):
        raise FormatError("--match-iou segm needs a 'segmentation' in every prediction", field="segmentation",
                          hint="use --match-iou bbox")
    matches: list[Any] = [None] * len(out_preds)
    taken: set[int] = set()
    for cid in range(1, len(CATEGORIES) + 1):
        d_idx = [k for k, e in enumerate(out_preds) if e["category_id"] == cid]
        g_idx = [j for j, p in enumerate(gts) if p.category == CATEGORIES[cid - 1]]
        if not d_idx or not g_idx:
            continue
        d_box = np.array([out_preds[k]["bbox"] for k in d_idx], np.float64)
        g_box = np.array([gts[j].bbox for j in g_idx], np.float64)
        box_iou = detection.box_iou_xywh(d_box, g_box)
        g_rle = [rle(masks.to_json(gts[j].visible_mask)) for j in g_idx]
        mask_iou = np.full(box_iou.shape, np.nan)
        for a, k in enumerate(d_idx):
            if out_preds[k].get("segmentation") is not None:
                mask_iou[a] = np.asarray(mask_utils.iou([rle(out_preds[k]["segmentation"])], g_rle,
                                                        [0] * len(g_rle)), np.float64).reshape(-1)
        iou = mask_iou if iou_type == "segm" else box_iou
        scores = np.array([out_preds[k]["score"] for k in d_idx], np.float64)
        to_gt, _ = detection.greedy_match(iou, scores, 0.5)
        for a, b in enumerate(to_gt):
            if b < 0:
                continue
            e, p = out_preds[d_idx[a]], gts[g_idx[b]]
            taken.add(p.instance_id)
            kp_px = kp_nme = g_px = g_deg = None
            if e.get("keypoints") and p.keypoints is not None:
                pk = np.reshape(e["keypoints"], (1, -1, 3))[:, :, :2]
                gk = np.array([[[k.u, k.v] for k in p.keypoints]])
                vis = np.array([[k.visibility for k in p.keypoints]])
                px = keypoints.keypoint_errors(pk, gk, vis, np.ones(1))
                kp_px = float(px.mean()) if px.size else None
                face = p.sorting_face
                frm = None if face is None else (face.complete or face.visible)
                diag = keypoints.face_diagonal_px(masks.bbox(frm)) if frm is not None else 0.0
                if kp_px is not None and diag > 0:
                    kp_nme = float(keypoints.keypoint_errors(pk, gk, vis, np.array([diag])).mean())
            pg = e.get("grasp")
            if pg and p.grasp is not None:
                g_px = float(grasp.position_errors_px(np.array(pg["point_px"]), np.array(p.grasp.point_px))[0])
                if pg.get("normal_cam") is not None and p.grasp.normal_cam is not None:
                    g_deg = float(np.degrees(grasp.normal_angle_errors_rad(np.array(pg["normal_cam"]),
                                                                          np.array(p.grasp.normal_cam))[0]))
            mi = mask_iou[a, b]
            matches[d_idx[a]] = PredMatch(instance_id=p.instance_id, iou=float(iou[a, b]),
                                          box_iou=float(box_iou[a, b]),
                                          mask_iou=None if np.isnan(mi) else float(mi),
                                          keypoint_error_px=kp_px, keypoint_nme=kp_nme,
                                          grasp_error_px=g_px, grasp_angle_deg=g_deg)
    missed = [p.instance_id for p in gts if p.instance_id not in taken]
    return out_preds, matches, missed


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    from parceldata import camera, io
    from parceldata.errors import ParcelDataError
    from parceldata.exporters.coco import image_id_map
    from parceldata.viz import rerun_log

    ds = io.Dataset(args.dir)
    ids = ds.split(args.split) if args.split else ds.scene_ids
    if args.scene:
        missing = [s for s in args.scene if s not in ds.scene_ids]
        if missing:
            raise ParcelDataError(f"no scene {missing[0]!r} in the dataset", file=args.dir / io.MANIFEST,
                                  field="splits", hint=f"scene ids look like {ds.scene_ids[:3]}")
        ids = list(args.scene)
    if not args.rrd and not args.web and not _has_display():
        raise ParcelDataError("no display for the native viewer", hint="use --rrd FILE to save a recording "
                              "(open it with `rerun FILE`) or --web to serve the web viewer")
    if args.point_stride < 1:
        raise ParcelDataError("--point-stride must be >= 1", field="--point-stride")
    with_pred = args.pred is not None or args.regions is not None
    if with_pred:
        image_ids = image_id_map(ds)
        preds_by_image, region_of = read_predictions(ds, args.pred, args.regions, image_ids, list(ids))
    rec = rerun_log.new_recording(recording_id=f"parceldata-{ds.manifest.source.config_hash[-12:]}")
    bp = rerun_log.blueprint(predictions=args.pred is not None, pred_regions=args.regions is not None)
    if args.rrd:
        args.rrd.parent.mkdir(parents=True, exist_ok=True)
        rec.save(args.rrd, default_blueprint=bp)
    elif args.web:
        url = rec.serve_grpc(grpc_port=args.grpc_port, default_blueprint=bp)
        import rerun as rr

        rr.serve_web_viewer(web_port=args.web_port, open_browser=False, connect_to=url)
        print(f"web viewer: http://localhost:{args.web_port}/?url={url}  (Ctrl-C to stop)", flush=True)
    else:
        rec.spawn(default_blueprint=bp)
    n = 0
    tally = {"shown": 0, "below_threshold": 0, "matched": 0, "false": 0, "missed": 0}
    rerun_log.log_static(rec)
    for step, sid in progress(list(enumerate(ids)), desc="view", unit="scene"):
        scene = ds.scene(sid)
        a = ds.arrays(scene)
        rerun_log.log_scene(rec, scene, a, step=step, point_stride=args.point_stride, long_labels=args.long_labels)
        if with_pred:
            image_id = image_ids[sid]
            all_p = preds_by_image.get(image_id, [])
            preds = [e for e in all_p if e["score"] >= args.score_threshold]
            depth_m = None if a.depth is None else camera.depth_png_to_metres(a.depth, scene.camera.depth_scale)
            matches, missed = None, []
            if args.pred is not None:
                preds, matches, missed = match_scene(scene, preds, depth_m, iou_type=args.match_iou)
                tally["shown"] += len(preds)
                tally["below_threshold"] += len(all_p) - len(preds)
                tally["matched"] += sum(m is not None for m in matches)
                tally["false"] += sum(m is None for m in matches)
                tally["missed"] += len(missed)
            rerun_log.log_predictions(rec, scene, preds, matches=matches, missed=missed,
                                      regions=None if region_of is None else region_of(image_id),
                                      long_labels=args.long_labels)
        n += 1
    rec.flush()
    if args.pred is not None:
        print(f"predictions: {tally['shown']} shown ({tally['below_threshold']} below score "
              f"{args.score_threshold}), {tally['matched']} matched at IoU 0.5 ({args.match_iou}), "
              f"{tally['false']} false detections, {tally['missed']} missed parcels", flush=True)
    if args.rrd:
        rec.disconnect()
        print(f"wrote {n} scenes to {args.rrd}; open it with: rerun {args.rrd}")
    elif args.web:
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    else:
        print(f"sent {n} scenes to the rerun viewer")
    return 0
