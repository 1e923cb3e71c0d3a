"""The ``parceldata`` command line: one entry point, one module per subcommand.

Each module in ``parceldata.cli`` named in ``COMMANDS`` exposes ``register(subparsers)`` (builds
its parser, with an example in the help) and ``run(args) -> int``. Commands import the heavy
packages (synth, models, eval, torch, pybullet, rerun) inside ``run`` so that ``--help`` is fast
and ``parceldata`` itself imports none of the other top-level packages.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from parceldata import __version__
from parceldata.errors import ParcelDataError

# (subcommand, module) in the order --help lists them.
COMMANDS: tuple[tuple[str, str], ...] = (
    ("generate", "generate"),
    ("validate", "validate"),
    ("stats", "stats"),
    ("export", "export"),
    ("import", "importer"),
    ("prelabel", "prelabel"),
    ("split", "split"),
    ("merge", "merge"),
    ("view", "view"),
    ("models", "models_cmd"),
    ("train", "train"),
    ("predict", "predict"),
    ("prune", "prune"),
    ("export-model", "export_model"),
    ("evaluate", "evaluate"),
    ("pick-test", "pick_test"),
    ("report", "report"),
    ("demo", "demo"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="parceldata",
        description="Labelled RGB-D data, reference models and benchmarks for suction picking of stacked "
                    "express parcels.",
        epilog="example:\n  parceldata generate --out data/tiny --scenes 8 --seed 0\n"
               "  parceldata validate data/tiny\n\nRun `parceldata COMMAND --help` for each command.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"parceldata {__version__}")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for _name, module in COMMANDS:
        mod = importlib.import_module(f"parceldata.cli.{module}")
        p = mod.register(sub)
        p.set_defaults(_run=mod.run)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show full tracebacks on errors")
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("RERUN_ANALYTICS", "0")  # the network is closed; never phone home
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except ParcelDataError as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output went away (`parceldata ... | head`): not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
