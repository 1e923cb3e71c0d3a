"""Strict conversion between frozen dataclasses and JSON-like dicts.

``to_dict`` and ``from_dict`` are the only way records cross the file boundary. ``from_dict``
refuses missing and unknown keys and values of the wrong type, and names the file and the dotted
field path (``parcels[3].grasp.point_px``) in its error. We write this small converter ourselves
instead of pulling in pydantic because the records must stay plain frozen dataclasses (hashable,
no runtime magic, importable with no side effects) and the error must name the dataset file.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from functools import cache
from typing import Any, TypeVar, Union, get_args, get_origin

from parceldata.errors import FormatError, ParcelDataError

T = TypeVar("T")

_NoneType = type(None)


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def to_dict(obj: Any) -> Any:
    """Convert a dataclass record (recursively) to plain JSON types; tuples become lists."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    if isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"refusing to serialise non-finite float {obj!r}")
    if hasattr(obj, "item") and hasattr(obj, "dtype"):  # numpy scalar
        return to_dict(obj.item())
    return obj


def from_dict(cls: type[T], data: Any, *, file: str | None = None, path: str = "",
              error: type[ParcelDataError] = FormatError) -> T:
    """Build ``cls`` from ``data``, refusing missing/unknown keys and wrong types.

    Errors are raised as ``error`` (FormatError for data files, ConfigError for configs), naming
    ``file`` and the dotted field path below ``path``.
    """
    return _convert(cls, data, file, path, error)


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _fail(file: str | None, path: str, msg: str, error: type[ParcelDataError]) -> ParcelDataError:
    return error(msg, file=file, field=path or None)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(tp: Any, value: Any, file: str | None, path: str, error: type[ParcelDataError]) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None:
            if _NoneType in args:
                return None
            raise _fail(file, path, "is null but is required", error)
        non_none = [a for a in args if a is not _NoneType]
        errors = []
        for a in non_none:
            try:
                return _convert(a, value, file, path, error)
            except ParcelDataError as e:
                errors.append(e)
        if len(errors) == 1:
            raise errors[0]
        raise _fail(file, path, f"expected one of {[_type_name(a) for a in non_none]}, got {value!r:.60}", error)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise _fail(file, path, f"expected an object, got {type(value).__name__}", error)
        hints = _hints(tp)
        fields = {f.name: f for f in dataclasses.fields(tp)}
        unknown = sorted(set(value) - set(fields))
        if unknown:
            raise _fail(file, _join(path, unknown[0]), f"unknown field (known: {', '.join(fields)})", error)
        kwargs = {}
        for name, f in fields.items():
            if name not in value:
                has_default = (f.default is not dataclasses.MISSING
                               or f.default_factory is not dataclasses.MISSING)
                if has_default:
                    continue
                raise _fail(file, _join(path, name), "is missing", error)
            kwargs[name] = _convert(hints[name], value[name], file, _join(path, name), error)
        obj = tp(**kwargs)
        check = getattr(obj, "_check", None)
        if check is not None:
            msg = check()
            if msg:
                raise _fail(file, path, msg, error)
        return obj
    if origin in (tuple, list):
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise _fail(file, path, f"expected a list, got {type(value).__name__}", error)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise _fail(file, path, f"expected {len(args)} items, got {len(value)}", error)
            return tuple(_convert(a, v, file, f"{path}[{i}]", error) for i, (a, v) in enumerate(zip(args, value)))
        inner = args[0] if args else Any
        out = [_convert(inner, v, file, f"{path}[{i}]", error) for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise _fail(file, path, f"expected an object, got {type(value).__name__}", error)
        kt, vt = get_args(tp) or (Any, Any)
        return {str(k): _convert(vt, v, file, _join(path, str(k)), error) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(file, path, f"expected true/false, got {value!r:.60}", error)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(file, path, f"expected an integer, got {value!r:.60}", error)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(file, path, f"expected a number, got {value!r:.60}", error)
        if not math.isfinite(value):
            raise _fail(file, path, f"expected a finite number, got {value!r}", error)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise _fail(file, path, f"expected a string, got {value!r:.60}", error)
        return value
    raise TypeError(f"unsupported annotation {tp!r} at {path}")
