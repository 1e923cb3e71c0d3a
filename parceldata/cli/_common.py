"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from parceldata.progress import progress  # noqa: F401 - re-exported for the commands


def add_command(sub: argparse._SubParsersAction, name: str, help: str, example: str,
                description: str | None = None) -> argparse.ArgumentParser:
    """A subparser whose help ends with a worked example."""
    return sub.add_parser(name, help=help, description=description or help,
                          epilog="example:\n" + "\n".join(f"  {line}" for line in example.strip().splitlines()),
                          formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)


def not_available(name: str, issue: str) -> int:
    print(f"parceldata {name}: not available yet in this version ({issue}).", file=sys.stderr)
    return 2


_VERSIONED = ("parceldata", "numpy", "opencv-python-headless", "pycocotools", "pybullet", "trimesh",
              "albumentations", "torch", "torchvision", "rerun-sdk", "pandas")


def package_versions() -> dict[str, str]:
    """Installed versions of the packages whose behaviour shapes our outputs."""
    from importlib import metadata

    out = {}
    for name in _VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def write_run_record(target: Path, args: argparse.Namespace, extra: dict | None = None) -> Path:
    """Record the resolved options and package versions next to an output (atomically).

    ``target`` a folder -> ``target/run.yaml``; a file -> ``<file>.run.yaml`` beside it. The record
    holds no timestamp, so re-running the same command rewrites the same bytes.
    """
    import platform

    import yaml

    from parceldata import io

    target = Path(target)
    path = target / "run.yaml" if target.is_dir() else target.with_name(target.name + ".run.yaml")
    options = {k: (str(v) if isinstance(v, Path) else [str(x) if isinstance(x, Path) else x for x in v]
                   if isinstance(v, list) else v)
               for k, v in sorted(vars(args).items()) if not k.startswith("_") and k not in ("debug",)}
    record = {"command": f"parceldata {getattr(args, 'command', '')}".strip(), "options": options,
              "python": platform.python_version(), "packages": package_versions()}
    if extra:
        record.update(extra)
    io.atomic_write_bytes(path, yaml.safe_dump(record, sort_keys=False, allow_unicode=False).encode())
    return path


def parse_overrides(items: list[str], *, form: str = "KEY=VALUE", example: str = "KEY=VALUE") -> dict:
    """``--set`` items, ``["a.b=1", "c=[1, 2]"]`` -> ``{"a.b": 1, "c": [1, 2]}``; values are YAML scalars
    or lists (``generate``'s generator keys, ``train``'s model config fields)."""
    import yaml

    from parceldata.errors import ConfigError

    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set expects {form}, got {item!r}", field="--set", hint=f"for example --set {example}")
        try:
            out[key] = yaml.safe_load(value)
        except yaml.YAMLError as e:
            raise ConfigError(f"--set {key}: the value {value!r} is not valid YAML ({e})", field=key) from None
    return out
