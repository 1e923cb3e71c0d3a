"""`parceldata view`: a rerun recording of a dataset (file, web viewer or native viewer)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from parceldata.cli._common import add_command, progress


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "view", "show a dataset in rerun: RGB, depth, point cloud, masks, regions, boxes, "
                    "keypoints, grasps and 3-D boxes on a 'scene' timeline",
                    "parceldata view data/tiny --rrd data/tiny.rrd      # save a recording\n"
                    "parceldata view data/tiny --scene 000003 --web    # serve the web viewer on localhost\n"
                    "rerun data/tiny.rrd                               # open a saved recording")
    p.add_argument("dir", type=Path, help="ParcelData dataset folder")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--scene", action="append", default=None, metavar="ID", help="scene id (repeatable)")
    which.add_argument("--all", action="store_true", help="every scene (the default)")
    p.add_argument("--split", default=None, help="only this split's scenes")
    p.add_argument("--rrd", type=Path, default=None, help="save the recording to this .rrd file")
    p.add_argument("--web", action="store_true", help="serve the web viewer on localhost (Ctrl-C stops)")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port (default 9090)")
    p.add_argument("--point-stride", type=int, default=2, help="log every N-th depth pixel as a 3-D point")
    return p


def _has_display() -> bool:
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    from parceldata import io
    from parceldata.errors import ParcelDataError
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
    rec = rerun_log.new_recording(recording_id=f"parceldata-{ds.manifest.source.config_hash[-12:]}")
    bp = rerun_log.blueprint()
    if args.rrd:
        args.rrd.parent.mkdir(parents=True, exist_ok=True)
        rec.save(args.rrd, default_blueprint=bp)
    elif args.web:
        url = rec.serve_grpc(default_blueprint=bp)
        import rerun as rr

        rr.serve_web_viewer(web_port=args.web_port, open_browser=False, connect_to=url)
        print(f"web viewer: http://localhost:{args.web_port}/?url={url}  (Ctrl-C to stop)", flush=True)
    else:
        rec.spawn(default_blueprint=bp)
    n = 0
    rerun_log.log_static(rec)
    for step, sid in progress(list(enumerate(ids)), desc="view", unit="scene"):
        scene = ds.scene(sid)
        a = ds.arrays(scene)
        rerun_log.log_scene(rec, scene, a, step=step, point_stride=args.point_stride)
        n += 1
    rec.flush()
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
