"""The perception pipeline file (``parceldata pick-test --model PIPELINE.yaml``): which runs make the
pipeline and its settings. A YAML mapping::

    detector: runs/yolo          # a run folder of `parceldata train` / `prune` (a detection model)
    grasp: runs/msst             # a run folder of a grasp-region model (keypoints, regions or suction),
                                 # or box_centre: no model, the detection box's centre (seed 003's rule)
    order: vsmf                  # optional: rsdnn | vsmt | vsmf (default vsmf)
    score_threshold: 0.5         # optional: detections below it are dropped (default 0.5)
    max_detections: 20           # optional: at most this many detections per image (default: all)
    k: [2, 1, 1]                 # optional: the VS-MF weights k_OD, k_NV, k_H (seed 001 eq. 3)

and, optionally, any other field of :class:`parceldata.eval.pipeline.PipelineConfig`. Relative run
paths are taken from the file's folder. This module checks the two runs; the settings are checked by
``PipelineConfig`` (unknown keys are refused there).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from parceldata.errors import FormatError

RUN_KEYS = ("detector", "grasp")
BOX_CENTRE = "box_centre"  # the grasp without a model (parceldata.eval.pipeline.BOX_CENTRE)


def read_pipeline_file(path: str | Path) -> tuple[dict[str, Path | str], dict[str, Any]]:
    """(``{"detector": run folder, "grasp": run folder}``, the other settings as given) of a pipeline file."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FormatError("pipeline file does not exist", file=path,
                          hint="write a YAML with 'detector: RUN' and 'grasp: RUN' (see `parceldata pick-test --help`)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise FormatError(f"is not valid YAML ({e})", file=path) from None
    if not isinstance(data, dict):
        raise FormatError(f"must be a YAML mapping, got {type(data).__name__}", file=path,
                          hint="detector: RUN\ngrasp: RUN\norder: vsmf")
    runs = {}
    for key in RUN_KEYS:
        v = data.get(key)
        if not isinstance(v, str) or not v.strip():
            raise FormatError("must name a run folder (a path)", file=path, field=key,
                              hint=f"{key}: runs/NAME, the --out folder of `parceldata train`")
        if key == "grasp" and v.strip() == BOX_CENTRE:
            runs[key] = BOX_CENTRE
            continue
        run = Path(v).expanduser()
        runs[key] = run if run.is_absolute() else (path.resolve().parent / run)
    settings = {k: v for k, v in data.items() if k not in RUN_KEYS}
    if isinstance(settings.get("k"), list):
        settings["k"] = tuple(settings["k"])
    return runs, settings
