"""Annotation labels -> ParcelData categories (with ``--label-map LABEL=CATEGORY``)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from parceldata.errors import AnnotationError, ParcelDataError
from parceldata.schema import CATEGORIES


def parse_label_map(text: str | None) -> dict[str, str]:
    """``"carton=box,bag=pouch"`` -> {"carton": "box", "bag": "pouch"} (keys lower-cased)."""
    out: dict[str, str] = {}
    if not text:
        return out
    for item in text.split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise ParcelDataError(f"--label-map item {item!r} must be LABEL=CATEGORY", field="--label-map")
        k, v = (s.strip() for s in item.split("=", 1))
        cat = normal_label(v)
        if cat not in CATEGORIES:
            raise ParcelDataError(f"--label-map maps {k!r} to {v!r}, not a category ({', '.join(CATEGORIES)})",
                                  field="--label-map")
        out[k.lower()] = cat
    return out


def normal_label(label: str) -> str:
    """A label lower-cased, with runs of spaces and dashes made ``_`` (``"Bubble Mailer"`` -> ``bubble_mailer``)."""
    return re.sub(r"[\s\-]+", "_", label.strip().lower())


def category_of(label: Any, label_map: dict[str, str], *, file: str | Path, field: str) -> str:
    if not isinstance(label, str):
        raise AnnotationError(f"expected a label string, got {label!r:.60}", file=file, field=field)
    if label.strip().lower() in label_map:
        return label_map[label.strip().lower()]
    cat = normal_label(label)
    if cat in CATEGORIES:
        return cat
    raise AnnotationError(f"label {label!r} is not a parcel category ({', '.join(CATEGORIES)})", file=file,
                          field=field, hint="map it with --label-map LABEL=CATEGORY, e.g. --label-map carton=box")
