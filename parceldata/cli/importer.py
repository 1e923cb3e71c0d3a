"""`parceldata import labelme|voc|coco|masks`: real captures in, ParcelData labels derived."""

from __future__ import annotations

import argparse
from pathlib import Path

from parceldata.cli._common import add_command, write_run_record
from parceldata.schema import CATEGORIES, SPLITS

EXAMPLE = """parceldata import masks --rgb cap/rgb.png --depth cap/depth.png --masks 'cap/masks/*.png' \\
    --intrinsics cap/K.json --category box --out data/real
parceldata import labelme labelme_dir --intrinsics K.json --out data/real_lm
parceldata import voc voc_dir --out data/real_voc
parceldata import coco instances.json --images images_dir --out data/real_coco"""


def _common(p: argparse.ArgumentParser, *, depth_dir: bool = True) -> None:
    p.add_argument("--out", required=True, type=Path, help="output ParcelData dataset folder (new or empty)")
    p.add_argument("--append", action="store_true",
                   help="add the scenes to the existing imported dataset in --out (a generated one: use merge)")
    p.add_argument("--label-map", default=None, metavar="L=CAT,...",
                   help=f"map annotation labels to categories ({', '.join(CATEGORIES)}), e.g. carton=box,bag=pouch")
    p.add_argument("--intrinsics", type=Path, default=None,
                   help="camera intrinsics JSON {width, height, fx, fy, cx, cy}; needed when there is depth")
    if depth_dir:
        p.add_argument("--depth-dir", type=Path, default=None,
                       help="folder of depth PNGs named like the images (default: DIR/depth/<stem>.png "
                            "or <stem>_depth.png next to each image)")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="metres per depth-PNG unit (default 0.001: millimetres)")
    p.add_argument("--T-world-cam", dest="T_world_cam", type=Path, default=None,
                   help="JSON 4x4 camera pose T_world_cam (metres, OpenCV camera axes)")
    p.add_argument("--split", default=None, choices=list(SPLITS),
                   help="split the scenes go to (default train; Labelme: the split ticked in the image flags, "
                        "else train)")
    p.add_argument("--allow-duplicates", action="store_true",
                   help="import a capture even when one with the same content hash is already in --out")
    p.add_argument("--seed", type=int, default=0, help="seed of the RANSAC draws (default 0)")


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_command(sub, "import", "import Labelme, Pascal VOC, COCO or per-instance masks and derive labels",
                    EXAMPLE)
    fmt = p.add_subparsers(dest="format", metavar="FORMAT", required=True)
    lm = add_command(fmt, "labelme", "Labelme JSON files (polygons, rectangles)",
                     "parceldata import labelme labelme_dir --intrinsics K.json --out data/real_lm")
    lm.add_argument("src", type=Path, help="folder of Labelme *.json files (searched recursively)")
    _common(lm)
    voc = add_command(fmt, "voc", "Pascal VOC XML boxes (LabelImg)",
                      "parceldata import voc voc_dir --out data/real_voc")
    voc.add_argument("src", type=Path, help="folder of VOC *.xml files (searched recursively)")
    voc.add_argument("--images", type=Path, default=None,
                     help="folder the <filename>s are in (default: beside the XML)")
    _common(voc)
    co = add_command(fmt, "coco", "COCO instances JSON",
                     "parceldata import coco instances.json --images images_dir --out data/real_coco")
    co.add_argument("src", type=Path, help="COCO instances JSON file")
    co.add_argument("--images", type=Path, required=True, help="folder that images[].file_name is relative to")
    _common(co)
    mk = add_command(fmt, "masks", "one non-zero PNG per parcel instance (CVAT, SAM, ...)",
                     "parceldata import masks --rgb cap/rgb.png --depth cap/depth.png --masks 'cap/masks/*.png' \\\n"
                     "    --intrinsics cap/K.json --category box --out data/real\n"
                     "parceldata import masks --rgb 'caps/rgb/*.png' --depth 'caps/depth/{stem}.png' \\\n"
                     "    --masks 'caps/masks/{stem}_*.png' --intrinsics caps/K.json --out data/real")
    mk.add_argument("--rgb", required=True, help="RGB image, or a folder/glob of them (then use {stem} below)")
    mk.add_argument("--masks", required=True, help="glob of the instance mask PNGs, e.g. 'masks/{stem}_*.png'")
    mk.add_argument("--depth", default=None, help="depth PNG (uint16), e.g. 'depth/{stem}.png'")
    mk.add_argument("--category", default=None, choices=list(CATEGORIES),
                    help="category of masks whose file name names none")
    _common(mk, depth_dir=False)
    return p


def run(args: argparse.Namespace) -> int:
    from parceldata.errors import ParcelDataError
    from parceldata.importers import categories

    label_map = categories.parse_label_map(args.label_map)
    scale = args.depth_scale
    if scale is not None and not scale > 0:
        raise ParcelDataError("--depth-scale must be positive", field="--depth-scale")
    kw = dict(label_map=label_map, intrinsics=args.intrinsics, T_world_cam=args.T_world_cam, seed=args.seed,
              split=args.split, append=args.append, allow_duplicates=args.allow_duplicates)
    if args.format == "labelme":
        from parceldata.importers import labelme
        summary = labelme.import_dir(args.src, args.out, depth_dir=args.depth_dir, depth_scale=scale or 0.001, **kw)
    elif args.format == "voc":
        from parceldata.importers import voc
        summary = voc.import_dir(args.src, args.out, images=args.images, depth_dir=args.depth_dir,
                                 depth_scale=scale or 0.001, **kw)
    elif args.format == "coco":
        from parceldata.importers import coco
        summary = coco.import_file(args.src, args.out, images=args.images, depth_dir=args.depth_dir,
                                   depth_scale=scale, **kw)
    else:
        from parceldata.importers import masks
        if args.intrinsics is None:
            raise ParcelDataError("import masks needs --intrinsics K.json ({width, height, fx, fy, cx, cy})",
                                  field="--intrinsics")
        summary = masks.import_masks(args.out, rgb=args.rgb, masks=args.masks, depth=args.depth,
                                     depth_scale=scale or 0.001, category=args.category, **kw)
    print(summary_line(args.format, args.out, summary))
    write_run_record(args.out, args)
    print(f"next: parceldata validate {args.out}")
    return 0


def summary_line(fmt: str, out: Path, summary: dict) -> str:
    """``imported masks into DIR: scenes 4, parcels 36, ...``; after ``--append`` it adds what the
    dataset now holds: ``... (the dataset now has 5 scenes, 44 parcels)``."""
    items = dict(summary)
    total = (items.pop("total scenes", None), items.pop("total parcels", None))
    line = f"imported {fmt} into {out}: " + ", ".join(f"{k} {v}" for k, v in items.items())
    if total[0] is not None:
        line = line.replace(": scenes", ": added scenes", 1)
        line += f" (the dataset now has {total[0]} scenes, {total[1]} parcels)"
    return line
