"""The latency record (``evaluate --latency LAT.json``): the JSON of
``parceldata.eval.latency.measure_latency(...).to_dict()`` (``datasets/README.md``, "Latency record")."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from parceldata import io
from parceldata.errors import FormatError

REQUIRED = ("median_ms", "fps", "runs", "warmup", "batch_size", "threads", "device", "input_size")
SETUP_KEYS = ("runs", "warmup", "batch_size", "threads", "device", "input_size")


def parse_latency_record(data: Any, *, file: str | Path) -> dict[str, Any]:
    """Check a parsed latency record and return it (``median_ms`` and ``fps`` as floats)."""
    if not isinstance(data, dict) or any(k not in data for k in REQUIRED):
        missing = [k for k in REQUIRED if not isinstance(data, dict) or k not in data]
        raise FormatError(f"a latency record needs {', '.join(REQUIRED)}", file=file,
                          field=missing[0] if missing else None,
                          hint="write parceldata.eval.latency.measure_latency(...).to_dict()")
    for k in ("median_ms", "fps"):
        v = data[k]
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
            raise FormatError("must be a finite number >= 0", file=file, field=k)
    return {**data, "median_ms": float(data["median_ms"]), "fps": float(data["fps"])}


def read_latency_record(path: str | Path) -> dict[str, Any]:
    """Read and check a latency record file."""
    return parse_latency_record(io.read_json(path), file=path)
